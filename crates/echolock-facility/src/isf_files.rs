//! Which reader an ISF file needs, from the file itself: a `.mat` file holding `meas` is a
//! raw dy measurement ([`crate::isf_raw`]), one holding `data` a processed ISF file
//! ([`crate::isf_processed`]); `<name>_raw.csv` (or its sidecar `<name>.json`) is the CSV
//! export of a raw measurement, read with the other file of the pair from the same folder.

use crate::export::FacilityError;
use crate::isf_processed::isf_from_processed_mat;
use crate::isf_raw::{isf_from_dy_mat, isf_from_export};
use crate::mat;
use echolock_analysis::isf::IsfData;
use std::path::{Path, PathBuf};

/// The two files of a CSV export given one of them: `(raw, sidecar)`.
pub fn export_pair(path: &Path) -> Option<(PathBuf, PathBuf)> {
    let name = path.file_name()?.to_string_lossy().into_owned();
    if let Some(stem) = name.strip_suffix("_raw.csv") {
        Some((
            path.to_path_buf(),
            path.with_file_name(format!("{stem}.json")),
        ))
    } else {
        name.strip_suffix(".json").map(|stem| {
            (
                path.with_file_name(format!("{stem}_raw.csv")),
                path.to_path_buf(),
            )
        })
    }
}

/// Read one ISF scan from `path` (raw dy `.mat`, processed `.mat`, or a CSV export).
pub fn read_isf(path: &Path) -> Result<IsfData, FacilityError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "mat" => {
            let bytes =
                crate::limits::read_file(path, 1).map_err(|e| FacilityError::new(path, e))?;
            let file = mat::parse(&bytes).map_err(|e| {
                let err = FacilityError::new(path, format!("byte {}: {}", e.offset, e.message));
                if e.path.is_empty() {
                    err
                } else {
                    err.in_field(e.path)
                }
            })?;
            if file.get("meas").is_some() {
                isf_from_dy_mat(path, &file)
            } else if file.get("data").is_some() {
                isf_from_processed_mat(path, &file)
            } else {
                let names: Vec<&str> = file.variables.iter().map(|(n, _)| n.as_str()).collect();
                Err(FacilityError::new(
                    path,
                    format!(
                        "no variable `meas` (a raw dy file) or `data` (a processed ISF file); variables: {}",
                        if names.is_empty() {
                            "none".to_string()
                        } else {
                            names.join(", ")
                        }
                    ),
                ))
            }
        }
        "csv" | "json" => {
            let Some((raw, meta)) = export_pair(path) else {
                return Err(FacilityError::new(
                    path,
                    "a CSV export is named <name>_raw.csv, with its sidecar <name>.json beside it",
                ));
            };
            for p in [&raw, &meta] {
                if !p.is_file() {
                    return Err(FacilityError::new(
                        path,
                        format!(
                            "the export's other file {} is missing (raw readings <name>_raw.csv and sidecar <name>.json go together)",
                            p.display()
                        ),
                    ));
                }
            }
            isf_from_export(&raw, &meta)
        }
        _ => Err(FacilityError::new(
            path,
            "not an ISF file: expected a MATLAB .mat file (raw dy or processed) or a CSV export <name>_raw.csv with <name>.json",
        )),
    }
}
