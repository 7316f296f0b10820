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

/// Longest text echoed from the user's input into a message (characters).
pub const ECHO_CHARS: usize = 60;

/// `text` as an error message echoes it: at most [`ECHO_CHARS`] characters, a longer value
/// cut with how long it was (a 3 MB configuration value makes a short message).
pub fn truncated(text: &str) -> String {
    let n = text.chars().count();
    if n <= ECHO_CHARS {
        return text.to_string();
    }
    let head: String = text.chars().take(ECHO_CHARS / 2).collect();
    format!("{head}… ({n} characters)")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_values_are_cut() {
        assert_eq!(truncated("short"), "short");
        let t = truncated(&"a".repeat(3_000_000));
        assert!(t.len() < 80, "{t}");
        assert!(t.ends_with("(3000000 characters)"), "{t}");
    }
}
