//! How long to wait after a phase-coil step before counting (the four-point method,
//! PHYSICS.md §4), from a (fitted) apparatus response.
//!
//! After a step of the coil current at t = 0 the detector signal approaches its new value as
//! the normalised step response `s(t)` of `H/G`; the residual `R(t) = 1 − s(t)` is 1 until the
//! time of flight τ and then, with `t' = t − τ`, `ωj = 2πfj`,
//!
//! `R = (ω2 e^{−ω1 t'} − ω1 e^{−ω2 t'})/(ω2 − ω1)`   (`(1 + ω t') e^{−ω t'}` for equal poles).
//!
//! A four-point point counts over a dwell `D` starting at the settling time `t_s`, so what
//! biases it is the dwell-averaged residual
//!
//! `B(t_s) = (1/D) ∫_{t_s}^{t_s+D} R(t) dt`,
//!
//! a fraction of the step between successive points. [`four_point_settling_s`] returns the
//! smallest `t_s` with `B(t_s) ≤ bias_rel`, using the slow corner of the fit's uncertainties
//! (f1 and f2 lowered, τ raised by `k_sigma` standard deviations). This is better than the
//! rule of thumb [`rule_of_thumb_settling_s`] (τ + five time constants of the slower pole)
//! because it accounts for the faster pole, for the dwell, and for the tolerance that matters:
//! the rule leaves a residual of `≈ 1.2 e⁻⁵ = 0.8 %` of the step at its end, which averaged
//! over a 1-s dwell is a bias of `≈ 9e-5`; with `bias_rel = 1e-5` the settling time is the one
//! that makes that bias ten times smaller than the counting noise of a 1-s point at the
//! Cambridge rate (1.7e-3 of C, the step being a fraction of C).

use super::error::ResponseError;
use super::fit::ResponseFit;
use echolock_physics::ApparatusResponse;

/// Default dwell-averaged residual allowed (fraction of the step).
pub const DEFAULT_BIAS_REL: f64 = 1e-5;

fn omega(f_hz: f64) -> f64 {
    core::f64::consts::TAU * f_hz
}

/// `∫_{t'}^{∞} R` for `t' ≥ 0` after the delay (s), for poles `f1 ≤ f2` (either may be ∞).
fn tail_integral_s(f1_hz: f64, f2_hz: f64, t: f64) -> f64 {
    let (a, b) = if f1_hz <= f2_hz {
        (f1_hz, f2_hz)
    } else {
        (f2_hz, f1_hz)
    };
    match (a.is_finite(), b.is_finite()) {
        (false, _) => 0.0,
        (true, false) => (-omega(a) * t).exp() / omega(a),
        (true, true) => {
            let (w1, w2) = (omega(a), omega(b));
            if (w2 - w1) <= 1e-9 * w1 {
                (2.0 + w1 * t) * (-w1 * t).exp() / w1
            } else {
                (w2 * w2 * (-w1 * t).exp() - w1 * w1 * (-w2 * t).exp()) / (w1 * w2 * (w2 - w1))
            }
        }
    }
}

/// `∫_{t}^{∞} R(u) du` (s), `t` from the step (R = 1 before the delay).
fn residual_integral_s(r: &ApparatusResponse, t_s: f64) -> f64 {
    let t = t_s - r.tau_s.max(0.0);
    if t >= 0.0 {
        tail_integral_s(r.f1_hz, r.f2_hz, t)
    } else {
        -t + tail_integral_s(r.f1_hz, r.f2_hz, 0.0)
    }
}

/// Residual `R(t) = 1 − s(t)` at `t_s` after a unit step.
pub fn residual(r: &ApparatusResponse, t_s: f64) -> f64 {
    let (a, b) = (r.f1_hz.min(r.f2_hz), r.f1_hz.max(r.f2_hz));
    let t = t_s - r.tau_s.max(0.0);
    if t < 0.0 {
        return 1.0;
    }
    match (a.is_finite(), b.is_finite()) {
        (false, _) => 0.0,
        (true, false) => (-omega(a) * t).exp(),
        _ => {
            1.0 - ApparatusResponse {
                f1_hz: a,
                f2_hz: b,
                tau_s: 0.0,
                dc_gain: 1.0,
            }
            .normalised_step(t)
        }
    }
}

/// Dwell-averaged residual `B(t_s)` for a count over `[t_s, t_s + dwell_s]`.
pub fn dwell_bias(r: &ApparatusResponse, settle_s: f64, dwell_s: f64) -> f64 {
    (residual_integral_s(r, settle_s) - residual_integral_s(r, settle_s + dwell_s)) / dwell_s
}

/// The rule of thumb: time of flight plus five time constants of the slower pole (s).
pub fn rule_of_thumb_settling_s(r: &ApparatusResponse) -> f64 {
    let slow = r.f1_hz.min(r.f2_hz);
    let tc = if slow.is_finite() {
        1.0 / omega(slow)
    } else {
        0.0
    };
    r.tau_s.max(0.0) + 5.0 * tc
}

fn check(r: &ApparatusResponse, dwell_s: f64, bias_rel: f64) -> Result<(), ResponseError> {
    let bad = |field: &str, v: f64, allowed: &str| {
        Err(ResponseError::BadFile {
            field: Some(field.into()),
            detail: format!("= {v}: {allowed}"),
        })
    };
    if !(r.f1_hz > 0.0) {
        return bad("f1_hz", r.f1_hz, "must be > 0 (Hz)");
    }
    if !(r.f2_hz > 0.0) {
        return bad("f2_hz", r.f2_hz, "must be > 0 (Hz)");
    }
    if !r.tau_s.is_finite() {
        return bad("tau_s", r.tau_s, "must be finite (s)");
    }
    if !(dwell_s.is_finite() && dwell_s > 0.0) {
        return Err(ResponseError::InvalidOption {
            name: "dwell_s",
            value: dwell_s,
            allowed: "must be > 0 (s)".into(),
        });
    }
    if !(bias_rel > 0.0 && bias_rel < 1.0) {
        return Err(ResponseError::InvalidOption {
            name: "bias_rel",
            value: bias_rel,
            allowed: "must be in (0, 1)".into(),
        });
    }
    Ok(())
}

/// Smallest settling time (s) after which the dwell-averaged residual of a step is at most
/// `bias_rel`, for the response `r` (bisection to 1 ns).
pub fn settling_time_s(
    r: &ApparatusResponse,
    dwell_s: f64,
    bias_rel: f64,
) -> Result<f64, ResponseError> {
    check(r, dwell_s, bias_rel)?;
    if dwell_bias(r, 0.0, dwell_s) <= bias_rel {
        return Ok(0.0);
    }
    let mut hi = rule_of_thumb_settling_s(r).max(1e-6);
    while dwell_bias(r, hi, dwell_s) > bias_rel {
        hi *= 2.0;
        if hi > 1e6 {
            return Err(ResponseError::FitFailed {
                detail: "the response does not settle within 1e6 s".into(),
            });
        }
    }
    let mut lo = 0.0;
    while hi - lo > 1e-9 {
        let mid = 0.5 * (lo + hi);
        if dwell_bias(r, mid, dwell_s) > bias_rel {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(hi)
}

/// The four-point settling time (s) from a fitted response: [`settling_time_s`] at the slow
/// corner of the uncertainties (poles lowered, delay raised, by `k_sigma` standard
/// deviations; the poles never below half their fitted value).
pub fn four_point_settling_s(
    fit: &ResponseFit,
    dwell_s: f64,
    bias_rel: f64,
    k_sigma: f64,
) -> Result<f64, ResponseError> {
    conservative_settling_s(
        &fit.response,
        Some((fit.tau_s_err, fit.f1_hz_err, fit.f2_hz_err)),
        dwell_s,
        bias_rel,
        k_sigma,
    )
}

/// [`settling_time_s`] for `r` moved by `k_sigma` of `errors = (σ_τ, σ_f1, σ_f2)` towards a
/// slower response (non-finite or missing uncertainties count as zero).
pub fn conservative_settling_s(
    r: &ApparatusResponse,
    errors: Option<(f64, f64, f64)>,
    dwell_s: f64,
    bias_rel: f64,
    k_sigma: f64,
) -> Result<f64, ResponseError> {
    let k = if k_sigma.is_finite() {
        k_sigma.max(0.0)
    } else {
        0.0
    };
    let clean = |e: f64| if e.is_finite() { e.max(0.0) } else { 0.0 };
    let (et, e1, e2) = errors.unwrap_or((0.0, 0.0, 0.0));
    let lower = |f: f64, e: f64| (f - k * clean(e)).max(0.5 * f);
    let slow = ApparatusResponse {
        dc_gain: r.dc_gain,
        f1_hz: lower(r.f1_hz, e1),
        f2_hz: lower(r.f2_hz, e2),
        tau_s: r.tau_s + k * clean(et),
    };
    settling_time_s(&slow, dwell_s, bias_rel)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table1() -> ApparatusResponse {
        ApparatusResponse {
            dc_gain: -11.66,
            f1_hz: 14.61,
            f2_hz: 84.6,
            tau_s: 6.328e-3,
        }
    }

    /// The closed-form dwell average against a slow, obvious reference: the trapezoidal
    /// integral of the step response itself.
    #[test]
    fn dwell_bias_matches_numerical_integration() {
        for r in [
            table1(),
            ApparatusResponse {
                f2_hz: 14.61,
                ..table1()
            },
            ApparatusResponse {
                f2_hz: f64::INFINITY,
                ..table1()
            },
        ] {
            for &(ts, d) in &[(0.0, 0.2), (0.004, 0.05), (0.03, 1.0), (0.08, 0.3)] {
                let n = 200_000;
                let h = d / n as f64;
                let mut s = 0.0;
                for i in 0..=n {
                    let w = if i == 0 || i == n { 0.5 } else { 1.0 };
                    s += w * residual(&r, ts + i as f64 * h);
                }
                let num = s * h / d;
                let b = dwell_bias(&r, ts, d);
                assert!(
                    (b - num).abs() < 1e-6 * num.max(1e-3),
                    "{r:?} {ts} {d}: {b} {num}"
                );
            }
        }
    }

    #[test]
    fn settling_time_is_where_the_bias_falls_to_the_tolerance() {
        let r = table1();
        let t = settling_time_s(&r, 1.0, 1e-5).unwrap();
        assert!((dwell_bias(&r, t, 1.0) - 1e-5).abs() < 1e-9);
        assert!(dwell_bias(&r, t - 1e-4, 1.0) > 1e-5);
        // Close to, and a little longer than, the rule of thumb (60.8 ms).
        let rule = rule_of_thumb_settling_s(&r);
        assert!((rule - (6.328e-3 + 5.0 / (core::f64::consts::TAU * 14.61))).abs() < 1e-12);
        assert!(t > rule && t < rule + 0.03, "{t} vs {rule}");
        // A looser tolerance or a longer dwell settles sooner.
        assert!(settling_time_s(&r, 1.0, 1e-4).unwrap() < t);
        assert!(settling_time_s(&r, 10.0, 1e-5).unwrap() < t);
        assert!(settling_time_s(&r, 0.0, 1e-5).is_err());
        // With the uncertainties of Table I, two standard deviations towards a slower
        // response settle a little later.
        let errors = Some((5e-6, 0.03, 0.6));
        let with = conservative_settling_s(&r, errors, 1.0, 1e-5, 2.0).unwrap();
        let without = conservative_settling_s(&r, errors, 1.0, 1e-5, 0.0).unwrap();
        assert!((without - t).abs() < 1e-8);
        assert!(with > without && with < without + 1e-3, "{with} {without}");
        assert!(settling_time_s(&r, 1.0, 0.0).is_err());
        assert!(settling_time_s(&ApparatusResponse { f1_hz: -1.0, ..r }, 1.0, 1e-5).is_err());
    }
}
