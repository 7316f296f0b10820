//! Every input the `mat` and `facility_text` fuzzers ever crashed on
//! (`fuzz/regressions/{mat,facility_text}/`), replayed as the fuzz targets run them: a value
//! or an error, never a panic.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

fn inputs(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/regressions")
        .join(target);
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    !p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with('.'))
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn mat_regressions() {
    for p in inputs("mat") {
        let data = std::fs::read(&p).unwrap();
        if let Ok(file) = echolock_facility::mat::parse_with_limit(&data, 64 << 20) {
            let path = Path::new("fuzz.mat");
            if let Ok(m) = echolock_facility::dy_mat::dy_from_mat(path, &file) {
                let _ = echolock_facility::reduce(&m, echolock_facility::NoiseChoice::Pooled);
            }
            let _ = echolock_facility::isf_raw::isf_from_dy_mat(path, &file);
            let _ = echolock_facility::isf_processed::isf_from_processed_mat(path, &file);
        }
        eprintln!("{}: ok", p.display());
    }
}

#[test]
fn facility_text_regressions() {
    use echolock_facility::export;
    let dir = std::env::temp_dir().join(format!("echolock-fuzzreg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for p in inputs("facility_text") {
        let data = std::fs::read(&p).unwrap();
        let Some((&which, body)) = data.split_first() else {
            continue;
        };
        let f = dir.join("in");
        std::fs::write(&f, body).unwrap();
        match which % 6 {
            0 => drop(export::read_raw_csv(&f)),
            1 => drop(export::read_facility_csv(&f)),
            2 => drop(export::read_facility_mean_csv(&f)),
            3 => drop(export::read_scan_csv(&f)),
            4 => drop(export::read_dy_meta(&f)),
            _ => {
                let cut = body.iter().position(|&b| b == 0xff).unwrap_or(body.len());
                let (raw, meta) = body.split_at(cut);
                let (pr, pm) = (dir.join("raw"), dir.join("meta"));
                std::fs::write(&pr, raw).unwrap();
                std::fs::write(&pm, meta.get(1..).unwrap_or(&[])).unwrap();
                if let Ok(m) = export::read_dy_export(&pr, &pm) {
                    let _ = echolock_facility::reduce(&m, echolock_facility::NoiseChoice::Pooled);
                }
            }
        }
        eprintln!("{}: ok", p.display());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
