//! Numbers as the commands print them: JSON numbers that are never NaN, and `value ± error`
//! with the digits the error allows.

use serde_json::json;

/// `Option<f64>` as JSON (null for None or non-finite).
pub fn num(x: Option<f64>) -> serde_json::Value {
    match x {
        Some(v) if v.is_finite() => json!(v),
        _ => serde_json::Value::Null,
    }
}

/// `v ± e` with `e` to two significant digits and `v` to the same decimal place (scientific
/// notation for very small or large values).
pub fn pm(v: f64, e: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if !(e.is_finite() && e > 0.0) {
        return format!("{v:.6} ± {e}");
    }
    let mag = v.abs().max(e);
    if !(1e-3..1e5).contains(&mag) {
        let exp = mag.log10().floor() as i32;
        let scale = 10f64.powi(exp);
        let digits = (exp - (e.log10().floor() as i32 - 1)).clamp(0, 12) as usize;
        return format!("({:.d$} ± {:.d$})e{exp}", v / scale, e / scale, d = digits);
    }
    let digits = (1 - e.log10().floor() as i32).clamp(0, 12) as usize;
    format!("{v:.digits$} ± {e:.digits$}")
}
