//! The response file: the JSON that `echolock response fit --out DIR` writes
//! (`DIR/response.json`) and that `echolock simulate --response FILE` and the four-point
//! sequencer read.
//!
//! ```json
//! {
//!   "format": "echolock-response/1",
//!   "method": "joint",
//!   "dc_gain": -11.66, "dc_gain_err": 0.03, "dc_gain_unit": "V/A",
//!   "f1_hz": 14.61, "f1_hz_err": 0.03,
//!   "f2_hz": 84.6, "f2_hz_err": 0.6,
//!   "tau_s": 0.006328, "tau_s_err": 5e-6,
//!   "chi2": 30.2, "dof": 32, "chi2_per_dof": 0.94, "p_value": 0.56,
//!   "covariance": { "order": ["dc_gain", "f1_hz", "f2_hz", "tau_s"], "matrix": [[…], …] },
//!   "start": { "dc_gain": …, "f1_hz": …, "f2_hz": …, "tau_s": … },
//!   "other_method": { "method": "paper", "dc_gain": …, …, "chi2_per_dof": … },
//!   "measurement": { "frequency_hz": 10, "harmonics_used": 18, … },
//!   "linearity": { "chi2": …, "dof": …, "p_value": …, "consistent": true, … },
//!   "four_point_settling": { "settle_s": 0.079, "dwell_s": 1, "bias_rel": 1e-5, … },
//!   "source": "trace.csv"
//! }
//! ```
//!
//! Readers need only `tau_s`, `f1_hz` and `f2_hz` (and use `dc_gain` and the `_err` fields
//! when present); other keys are information for people and may grow. Non-finite numbers are
//! written as `null`.

use super::bode::BodeData;
use super::error::ResponseError;
use super::fit::ResponseFit;
use super::settling::{
    DEFAULT_BIAS_REL, conservative_settling_s, four_point_settling_s, rule_of_thumb_settling_s,
};
use echolock_physics::ApparatusResponse;
use serde_json::{Value, json};

/// Format tag of the response file.
pub const FORMAT: &str = "echolock-response/1";

/// A response read from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct ResponseFileContents {
    /// The response (`dc_gain` is NaN if the file does not give it).
    pub response: ApparatusResponse,
    /// `tau_s_err`, `f1_hz_err`, `f2_hz_err` if given.
    pub errors: Option<(f64, f64, f64)>,
    /// `method`, if given.
    pub method: Option<String>,
}

impl ResponseFileContents {
    /// The four-point settling time (s) for a dwell of `dwell_s` and a bias of `bias_rel`
    /// (see [`super::settling::settling_time_s`]), with the file's uncertainties, if it gives
    /// them, moved `k_sigma` standard deviations towards a slower response.
    pub fn four_point_settling_s(
        &self,
        dwell_s: f64,
        bias_rel: f64,
        k_sigma: f64,
    ) -> Result<f64, ResponseError> {
        conservative_settling_s(&self.response, self.errors, dwell_s, bias_rel, k_sigma)
    }
}

fn params(r: &ApparatusResponse) -> Value {
    json!({
        "dc_gain": r.dc_gain,
        "f1_hz": r.f1_hz,
        "f2_hz": r.f2_hz,
        "tau_s": r.tau_s,
    })
}

/// The response file for `fit`, measured as `bode`; `other` is the other method's fit (for
/// comparison), `unit` the detector unit (`V`, `A`, … or empty), `source` the trace's name.
pub fn to_json(
    fit: &ResponseFit,
    other: Option<&ResponseFit>,
    bode: &BodeData,
    unit: &str,
    source: &str,
) -> Value {
    let r = &fit.response;
    let gain_unit = if unit.is_empty() {
        "detector unit per A".to_string()
    } else {
        format!("{unit}/A")
    };
    let dwell_s = 1.0;
    let settle = four_point_settling_s(fit, dwell_s, DEFAULT_BIAS_REL, 2.0).ok();
    let l = &bode.linearity;
    json!({
        "format": FORMAT,
        "method": fit.method.name(),
        "dc_gain": r.dc_gain,
        "dc_gain_err": fit.dc_gain_err,
        "dc_gain_unit": gain_unit,
        "f1_hz": r.f1_hz,
        "f1_hz_err": fit.f1_hz_err,
        "f2_hz": r.f2_hz,
        "f2_hz_err": fit.f2_hz_err,
        "tau_s": r.tau_s,
        "tau_s_err": fit.tau_s_err,
        "chi2": fit.chi2,
        "dof": fit.dof,
        "chi2_per_dof": fit.chi2_per_dof(),
        "p_value": fit.p_value,
        "covariance": {
            "order": ["dc_gain", "f1_hz", "f2_hz", "tau_s"],
            "matrix": fit.covariance.iter().map(|row| row.to_vec()).collect::<Vec<_>>(),
        },
        "start": params(&fit.start),
        "other_method": other.map(|o| json!({
            "method": o.method.name(),
            "dc_gain": o.response.dc_gain,
            "dc_gain_err": o.dc_gain_err,
            "f1_hz": o.response.f1_hz,
            "f1_hz_err": o.f1_hz_err,
            "f2_hz": o.response.f2_hz,
            "f2_hz_err": o.f2_hz_err,
            "tau_s": o.response.tau_s,
            "tau_s_err": o.tau_s_err,
            "chi2_per_dof": o.chi2_per_dof(),
            "p_value": o.p_value,
        })),
        "measurement": {
            "frequency_hz": bode.frequency_hz,
            "edge_frequency_hz": bode.edge_frequency_hz,
            "sample_interval_s": bode.sample_interval_s,
            "samples_per_cycle": bode.samples_per_cycle,
            "segments": bode.segments,
            "cycles_per_segment": bode.cycles_per_segment,
            "harmonics_used": bode.used_count(),
            "highest_frequency_used_hz": bode.used().last().map(|p| p.frequency_hz),
            "max_frequency_hz": bode.max_frequency_hz,
            "min_snr": bode.min_snr,
            "operating_point_a": bode.operating_point_a,
            "coil_step_a": bode.coil_step_a,
            "duty_cycle": bode.duty_cycle,
            "segment_correlation": bode.segment_correlation,
        },
        "linearity": {
            "t2": l.t2,
            "chi2": l.chi2,
            "dof": l.dof,
            "p_value": l.p_value,
            "max_gain_difference_rel": l.max_gain_difference_rel,
            "max_phase_difference_rad": l.max_phase_difference_rad,
            "consistent": l.consistent,
        },
        "four_point_settling": {
            "settle_s": settle,
            "dwell_s": dwell_s,
            "bias_rel": DEFAULT_BIAS_REL,
            "k_sigma": 2.0,
            "rule_of_thumb_s": rule_of_thumb_settling_s(r),
        },
        "source": source,
    })
}

fn bad(field: &str, detail: String) -> ResponseError {
    ResponseError::BadFile {
        field: Some(field.to_string()),
        detail,
    }
}

fn number(v: &Value, field: &str) -> Result<Option<f64>, ResponseError> {
    match v.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => n
            .as_f64()
            .map(Some)
            .ok_or_else(|| bad(field, format!("= {n}: not representable as a number"))),
        Some(other) => Err(bad(field, format!("= {other}: must be a number"))),
    }
}

fn required(v: &Value, field: &str, unit: &str) -> Result<f64, ResponseError> {
    number(v, field)?.ok_or_else(|| {
        bad(
            field,
            format!(
                "missing: a response file must give tau_s, f1_hz and f2_hz ({field} in {unit})"
            ),
        )
    })
}

/// Read and parse the response file at `path`.
pub fn read(path: &std::path::Path) -> Result<ResponseFileContents, ResponseError> {
    let text = std::fs::read_to_string(path).map_err(|e| ResponseError::BadFile {
        field: None,
        detail: format!("cannot read: {e}"),
    })?;
    parse(&text)
}

/// Parse a response file's text.
pub fn parse(text: &str) -> Result<ResponseFileContents, ResponseError> {
    let v: Value = serde_json::from_str(text).map_err(|e| ResponseError::BadFile {
        field: None,
        detail: format!("not valid JSON: {e}"),
    })?;
    if !v.is_object() {
        return Err(ResponseError::BadFile {
            field: None,
            detail: "must be a JSON object with tau_s, f1_hz and f2_hz".into(),
        });
    }
    match v.get("format") {
        None => {}
        Some(Value::String(s)) if s == FORMAT => {}
        Some(other) => {
            return Err(bad(
                "format",
                format!("= {other}: this version reads \"{FORMAT}\""),
            ));
        }
    }
    let tau = required(&v, "tau_s", "s")?;
    if !(tau.is_finite() && (0.0..=1.0).contains(&tau)) {
        return Err(bad("tau_s", format!("= {tau}: must be in [0, 1] (s)")));
    }
    let mut poles = [0.0; 2];
    for (slot, key) in poles.iter_mut().zip(["f1_hz", "f2_hz"]) {
        let f = required(&v, key, "Hz")?;
        if !(f.is_finite() && f > 0.0) {
            return Err(bad(key, format!("= {f}: must be > 0 (Hz)")));
        }
        *slot = f;
    }
    let g = number(&v, "dc_gain")?.unwrap_or(f64::NAN);
    let errors = match (
        number(&v, "tau_s_err")?,
        number(&v, "f1_hz_err")?,
        number(&v, "f2_hz_err")?,
    ) {
        (Some(a), Some(b), Some(c)) => Some((a, b, c)),
        _ => None,
    };
    let method = v.get("method").and_then(Value::as_str).map(str::to_string);
    Ok(ResponseFileContents {
        response: ApparatusResponse {
            dc_gain: g,
            f1_hz: poles[0].min(poles[1]),
            f2_hz: poles[0].max(poles[1]),
            tau_s: tau,
        },
        errors,
        method,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_required_fields_and_names_what_is_wrong() {
        let c = parse(r#"{"format":"echolock-response/1","tau_s":0.0063,"f1_hz":84.6,"f2_hz":14.6,"dc_gain":-2}"#)
            .unwrap();
        assert_eq!(c.response.f1_hz, 14.6);
        assert_eq!(c.response.f2_hz, 84.6);
        assert_eq!(c.response.dc_gain, -2.0);
        assert!(c.errors.is_none());
        let c = parse(r#"{"tau_s":0.0,"f1_hz":1,"f2_hz":2}"#).unwrap();
        assert!(c.response.dc_gain.is_nan());
        for (text, field, fragment) in [
            (r#"{"f1_hz":1,"f2_hz":2}"#, Some("tau_s"), "missing"),
            (
                r#"{"tau_s":-1,"f1_hz":1,"f2_hz":2}"#,
                Some("tau_s"),
                "must be in [0, 1]",
            ),
            (
                r#"{"tau_s":0.1,"f1_hz":"x","f2_hz":2}"#,
                Some("f1_hz"),
                "must be a number",
            ),
            (
                r#"{"tau_s":0.1,"f1_hz":1,"f2_hz":0}"#,
                Some("f2_hz"),
                "must be > 0",
            ),
            (
                r#"{"tau_s":0.1,"f1_hz":1,"f2_hz":2,"format":"v2"}"#,
                Some("format"),
                "reads",
            ),
            ("[1,2]", None, "JSON object"),
            ("{", None, "not valid JSON"),
        ] {
            let e = parse(text).unwrap_err();
            match &e {
                ResponseError::BadFile { field: f, detail } => {
                    assert_eq!(f.as_deref(), field, "{text}");
                    assert!(detail.contains(fragment), "{text}: {e}");
                }
                other => panic!("{other:?}"),
            }
        }
    }
}
