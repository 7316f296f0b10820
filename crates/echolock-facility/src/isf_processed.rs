//! A processed ISF file (the facility users' `data` struct, data README `isf/grni/`):
//! `data.xdata` (spin-echo times, ps), `data.ydata` (polarisation), `data.cutoff` (ps:
//! points at or below it were not fitted), `data.dK` (Å⁻¹, signed). The stored fit
//! (`alpha`, `delalpha`, `fitresult`) is not read: in these files `alpha` holds the whole
//! series' values, not this file's.
//!
//! Temperature: these files store none, so the scan's temperature is `None` (`null` in
//! results) unless `data` has a numeric `temperature_k`, `T` or `tSample` field; such scans
//! join no temperature group (and no jump-model fit) unless the user assigns one.

use crate::export::FacilityError;
use crate::mat::{self, MatValue};
use echolock_analysis::isf::{IsfData, IsfSource};
use std::path::Path;

fn numbers<'a>(
    path: &Path,
    data: &'a MatValue,
    field: &str,
    what: &str,
) -> Result<&'a [f64], FacilityError> {
    let at = format!("data.{field}");
    let v = data.field(field).ok_or_else(|| {
        FacilityError::new(path, format!("is missing: {what} are needed")).in_field(&at)
    })?;
    v.numbers().ok_or_else(|| {
        FacilityError::new(path, format!("is a {}, expected numbers", v.describe())).in_field(&at)
    })
}

fn scalar(path: &Path, data: &MatValue, field: &str, what: &str) -> Result<f64, FacilityError> {
    match numbers(path, data, field, what)? {
        [v] if v.is_finite() => Ok(*v),
        other => Err(FacilityError::new(
            path,
            format!(
                "holds {} values{}: expected one finite number ({what})",
                other.len(),
                other.first().map(|v| format!(" ({v})")).unwrap_or_default()
            ),
        )
        .in_field(format!("data.{field}"))),
    }
}

/// The ISF of a parsed processed file (`path` for messages).
pub fn isf_from_processed_mat(path: &Path, file: &mat::MatFile) -> Result<IsfData, FacilityError> {
    let data = file.get("data").ok_or_else(|| {
        FacilityError::new(path, "no variable `data` (a processed ISF file holds one)")
    })?;
    if !matches!(data, MatValue::Struct(_)) {
        return Err(FacilityError::new(
            path,
            format!("is a {}, expected a struct", data.describe()),
        )
        .in_field("data"));
    }
    let x = numbers(path, data, "xdata", "the spin-echo times (ps)")?;
    let y = numbers(path, data, "ydata", "the polarisations")?;
    if x.len() != y.len() {
        return Err(FacilityError::new(
            path,
            format!("holds {} values but data.xdata holds {}", y.len(), x.len()),
        )
        .in_field("data.ydata"));
    }
    if x.is_empty() {
        return Err(
            FacilityError::new(path, "is empty: the file holds no points").in_field("data.xdata"),
        );
    }
    let dk = scalar(path, data, "dK", "the momentum transfer in Å⁻¹")?;
    let cutoff = match data.field("cutoff") {
        None => None,
        Some(_) => Some(scalar(path, data, "cutoff", "the cutoff time in ps")?),
    };
    let temperature_k = ["temperature_k", "T", "tSample"]
        .iter()
        .find_map(|f| data.field(f).map(|v| (*f, v)))
        .map(|(f, v)| match (v, v.numbers()) {
            (_, Some([t])) if t.is_finite() && *t > 0.0 => Ok(*t),
            (MatValue::Char { text, .. }, _) => {
                crate::isf_raw::parse_temperature(path, &format!("data.{f}"), text)
            }
            _ => Err(FacilityError::new(
                path,
                format!("is a {}, expected a temperature (K)", v.describe()),
            )
            .in_field(format!("data.{f}"))),
        })
        .transpose()?;
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string());
    Ok(IsfData {
        name,
        source: IsfSource::Processed,
        dk_per_angstrom: dk,
        temperature_k,
        times_ps: x.to_vec(),
        polarisation: y.to_vec(),
        sigma_counts: None,
        sigma_scatter: None,
        cutoff_ps: cutoff,
    })
}
