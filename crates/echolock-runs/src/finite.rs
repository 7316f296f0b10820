//! The runs' guard against non-finite numbers (issue 18): every setting is checked against
//! the range where the model stays finite ([`crate::Config::validate`]), and should settings
//! that are each within range still take it out of that range together, a run stops at the
//! first non-finite detector sample or estimate with an error that says so (exit code 2 on
//! the command line), rather than reporting |P| = 0 ± 0.

use crate::config::ConfigError;

/// What to do about it, in every message.
const HINT: &str = "each setting is within its own range, but together they take the model outside the range where it stays finite; bring the most extreme ones nearer the defaults (`echolock config show`)";

/// Ok while the detector current `detector_a` and the coil current `coil_a` at `t_s` are
/// finite numbers.
#[inline]
pub fn sample(run: &str, t_s: f64, detector_a: f64, coil_a: f64) -> Result<(), ConfigError> {
    if detector_a.is_finite() && coil_a.is_finite() {
        return Ok(());
    }
    let (what, v) = if detector_a.is_finite() {
        ("coil current", coil_a)
    } else {
        ("detector current", detector_a)
    };
    Err(ConfigError::run_stopped(format!(
        "{run}: the simulation stopped at t = {t_s:.6} s: the {what} is {v}; {HINT}"
    )))
}

/// Ok while every estimate `(name, value)` of a run is a finite number.
pub fn estimates(run: &str, values: &[(&str, f64)]) -> Result<(), ConfigError> {
    for (name, v) in values {
        if !v.is_finite() {
            return Err(ConfigError::run_stopped(format!(
                "{run}: the estimate {name} is {v}; {HINT}"
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_samples_and_estimates_stop_the_run_with_one_line() {
        assert!(sample("closed loop", 1.0, 1e-9, 0.3).is_ok());
        let e = sample("closed loop", 1.25, f64::NAN, 0.3).unwrap_err();
        let line = e.to_string();
        assert!(
            line.starts_with("closed loop: the simulation stopped at t = 1.250000 s: the detector current is NaN;"),
            "{line}"
        );
        assert!(e.key.is_empty() && !line.contains('\n'), "{line}");
        let e = sample("open loop", 0.0, 1e-9, f64::INFINITY).unwrap_err();
        assert!(e.to_string().contains("the coil current is inf"), "{e}");
        assert!(estimates("four-point", &[("|P|", 0.3), ("δ", 0.4)]).is_ok());
        let e = estimates("four-point", &[("|P|", 0.3), ("δ", f64::NAN)]).unwrap_err();
        assert!(e.to_string().contains("the estimate δ is NaN"), "{e}");
    }
}
