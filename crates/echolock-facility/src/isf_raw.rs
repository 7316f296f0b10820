//! An ISF scan from a raw dy measurement (issue 15): the four-point readings reduced the
//! facility's way ([`crate::reduction::reduce`]), then P(t) per point as the facility forms
//! `meas.mean`:
//!
//! `P_j = |⟨Re P⟩_loops + i ⟨Im P⟩_loops|`
//!
//! (the modulus of the loop-averaged complex value, not the mean of the loops' moduli),
//! against `meas.setime` (ps), with ΔK from `meas.dK` (Å⁻¹, signed) and the sample
//! temperature from `meas.endStatus.tSample` (text, e.g. `'125.\n'`, in K).
//!
//! Two uncertainties of P per point:
//!
//! * **from the counts** (`sigma_counts`, what `--weights sigma` uses): white noise per
//!   reading pooled over the whole file from the four-point fits' residuals,
//!   `σn² = ΣRSS/Σ(N − 3)`, propagated through each set's least squares to (Re P, Im P), the
//!   loop mean's covariance `Σ cov/K²`, and to |P| along P/|P| (first order);
//! * **from the loop scatter** (`sigma_scatter`): each loop's P projected on the mean
//!   direction, `x_k = Re(P_k · conj(u))`, `u = ⟨P⟩/|⟨P⟩|`; the standard error of their
//!   mean `√(Σ(x_k − x̄)²/((K − 1) K))`, K − 1 degrees of freedom (one for the usual two
//!   loops: a very rough estimate, reported but not used for weights). NaN at points
//!   measured in one loop only; absent when no point has two loops.
//!
//! The same from the CSV export (`dy/<name>_raw.csv` has `setime_ps`; ΔK is the sidecar's
//! `dK_invA`, the temperature its `sample.tSample`).

use crate::dy_mat::dy_from_mat;
use crate::export::{FacilityError, read_dy_meta, read_raw_csv};
use crate::mat::{self, MatValue};
use crate::reduction::{DyMeasurement, NoiseChoice, Reduction, reduce};
use echolock_analysis::isf::{IsfData, IsfSource};
use std::path::Path;

/// What a raw dy file holds beyond the four-point readings: the ISF's axes.
#[derive(Clone, Debug, PartialEq)]
pub struct IsfAxes {
    /// Spin-echo time per point (ps).
    pub setime_ps: Vec<f64>,
    /// ΔK (Å⁻¹), signed.
    pub dk_per_angstrom: f64,
    /// Sample temperature (K), if stored.
    pub temperature_k: Option<f64>,
}

/// Parse a stored sample temperature (`'125.\n'`): trimmed, a number in K; `field` names
/// it in messages.
pub fn parse_temperature(path: &Path, field: &str, text: &str) -> Result<f64, FacilityError> {
    let t = text.trim();
    match t.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(FacilityError::new(
            path,
            format!("= {t:?}: not a sample temperature (a number > 0, in K)"),
        )
        .in_field(field)),
    }
}

/// The ISF axes of a parsed dy `.mat` file (`meas.setime`, `meas.dK`,
/// `meas.endStatus.tSample`), checked against its `points`.
pub fn axes_from_mat(
    path: &Path,
    file: &mat::MatFile,
    points: usize,
) -> Result<IsfAxes, FacilityError> {
    let err = |field: &str, m: String| FacilityError::new(path, m).in_field(field);
    let meas = file
        .get("meas")
        .ok_or_else(|| FacilityError::new(path, "no variable `meas`"))?;
    let setime = meas.field("setime").ok_or_else(|| {
        err(
            "meas.setime",
            "is missing: the spin-echo times are needed".into(),
        )
    })?;
    let setime_ps = setime
        .numbers()
        .ok_or_else(|| {
            err(
                "meas.setime",
                format!("is a {}, expected numbers", setime.describe()),
            )
        })?
        .to_vec();
    if setime_ps.len() != points {
        return Err(err(
            "meas.setime",
            format!(
                "holds {} times but meas.ibase has {points} points",
                setime_ps.len()
            ),
        ));
    }
    if let Some((k, v)) = setime_ps.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(err(
            "meas.setime",
            format!(
                "element {} = {v}: spin-echo times must be finite (ps)",
                k + 1
            ),
        ));
    }
    let dk = meas.field("dK").ok_or_else(|| {
        err(
            "meas.dK",
            "is missing: the momentum transfer is needed".into(),
        )
    })?;
    let dk_per_angstrom = match dk.numbers() {
        Some([v]) if v.is_finite() => *v,
        _ => {
            return Err(err(
                "meas.dK",
                format!("is a {}, expected one finite number (Å⁻¹)", dk.describe()),
            ));
        }
    };
    let temperature_k = match meas.field("endStatus").and_then(|s| s.field("tSample")) {
        None => None,
        Some(MatValue::Char { text, .. }) => {
            Some(parse_temperature(path, "meas.endStatus.tSample", text)?)
        }
        Some(v) => match v.numbers() {
            Some([t]) if t.is_finite() && *t > 0.0 => Some(*t),
            _ => {
                return Err(err(
                    "meas.endStatus.tSample",
                    format!("is a {}, expected a temperature (K)", v.describe()),
                ));
            }
        },
    };
    Ok(IsfAxes {
        setime_ps,
        dk_per_angstrom,
        temperature_k,
    })
}

/// P(t) with both uncertainties from a reduced measurement (module documentation).
pub fn isf_from_reduction(name: &str, m: &DyMeasurement, r: &Reduction, axes: &IsfAxes) -> IsfData {
    let points = m.ibase_a.len();
    let mut polarisation = vec![f64::NAN; points];
    let mut sigma_counts = vec![f64::NAN; points];
    let mut direction = vec![(0.0, 0.0); points];
    for mean in &r.means {
        if let Some(j) = mean.point.checked_sub(1).filter(|&j| j < points) {
            polarisation[j] = mean.pmag;
            sigma_counts[j] = mean.err[5];
            direction[j] = if mean.pmag > 0.0 {
                (mean.preal / mean.pmag, mean.pimag / mean.pmag)
            } else {
                (1.0, 0.0)
            };
        }
    }
    // Loop scatter of the projection on the mean direction.
    let mut sums = vec![(0usize, 0.0f64, 0.0f64); points];
    for s in &r.sets {
        if let Some(j) = s.point.checked_sub(1).filter(|&j| j < points) {
            let (ur, ui) = direction[j];
            let x = s.estimate.p_re * ur + s.estimate.p_im * ui;
            let e = &mut sums[j];
            e.0 += 1;
            e.1 += x;
            e.2 += x * x;
        }
    }
    let scatter: Vec<f64> = sums
        .iter()
        .map(|&(k, sx, sxx)| {
            if k < 2 {
                return f64::NAN;
            }
            let kf = k as f64;
            let mean = sx / kf;
            ((sxx - kf * mean * mean).max(0.0) / ((kf - 1.0) * kf)).sqrt()
        })
        .collect();
    let any_scatter = scatter.iter().any(|v| v.is_finite());
    IsfData {
        name: name.to_string(),
        source: IsfSource::Raw,
        dk_per_angstrom: axes.dk_per_angstrom,
        temperature_k: axes.temperature_k,
        times_ps: axes.setime_ps.clone(),
        polarisation,
        sigma_counts: Some(sigma_counts),
        sigma_scatter: any_scatter.then_some(scatter),
        cutoff_ps: None,
    }
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

/// Reduce a measurement and form its ISF; reduction problems name the file.
fn reduce_to_isf(path: &Path, m: &DyMeasurement, axes: &IsfAxes) -> Result<IsfData, FacilityError> {
    let r = reduce(m, NoiseChoice::Pooled).map_err(|e| FacilityError::new(path, e))?;
    Ok(isf_from_reduction(&file_name(path), m, &r, axes))
}

/// The ISF of a parsed raw dy `.mat` file.
pub fn isf_from_dy_mat(path: &Path, file: &mat::MatFile) -> Result<IsfData, FacilityError> {
    let m = dy_from_mat(path, file)?;
    let axes = axes_from_mat(path, file, m.ibase_a.len())?;
    reduce_to_isf(path, &m, &axes)
}

/// The ISF of a raw dy measurement's CSV export (`_raw.csv` and its JSON sidecar).
pub fn isf_from_export(raw: &Path, meta: &Path) -> Result<IsfData, FacilityError> {
    let dy_meta = read_dy_meta(meta)?;
    let raw_file = read_raw_csv(raw)?;
    let setime_ps = raw_file.setime_ps.clone();
    let m = crate::export::combine(meta, &dy_meta, raw, raw_file)?;
    if let Some(k) = setime_ps.iter().position(|v| !v.is_finite()) {
        return Err(FacilityError::new(
            raw,
            format!(
                "point {}: setime_ps = {}: the ISF needs the spin-echo time of every point",
                k + 1,
                setime_ps[k]
            ),
        )
        .in_field("setime_ps"));
    }
    let text = crate::limits::read_text(meta, crate::export::TEXT_EXPANSION)
        .map_err(|e| FacilityError::new(meta, e))?;
    let root: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| FacilityError::new(meta, format!("not valid JSON: {e}")))?;
    let dk_per_angstrom = match root.get("dK_invA").and_then(serde_json::Value::as_f64) {
        Some(v) if v.is_finite() => v,
        _ => {
            return Err(FacilityError::new(
                meta,
                "is missing or not a number: the momentum transfer (Å⁻¹) is needed",
            )
            .in_field("dK_invA"));
        }
    };
    let temperature_k = match root.get("sample").and_then(|s| s.get("tSample")) {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::String(s)) => Some(parse_temperature(meta, "sample.tSample", s)?),
        Some(v) => match v.as_f64() {
            Some(t) if t.is_finite() && t > 0.0 => Some(t),
            _ => {
                return Err(FacilityError::new(
                    meta,
                    format!("= {v}: not a sample temperature (K)"),
                )
                .in_field("sample.tSample"));
            }
        },
    };
    let axes = IsfAxes {
        setime_ps,
        dk_per_angstrom,
        temperature_k,
    };
    reduce_to_isf(raw, &m, &axes)
}
