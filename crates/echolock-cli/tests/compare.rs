//! `echolock compare`: the acceptance points of the comparison, by Monte Carlo with fixed
//! seeds (the defaults' seed; run k of a cell has seed 1 + 1000 k + 17).
//!
//! * the spin-rotator's steady-state |P| efficiency under white noise is ≥ 0.8 (400 runs of
//!   300 s: the efficiency is known to ±7 %), its |P| and δ biases far below one run's spread;
//! * under beam-energy drift the four-point method's bias shows (many times the bound and
//!   its own spread), the spin-rotator's does not (below the bound);
//! * bad options are refused with the option named.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use serde_json::Value;
use std::process::Command;

fn compare(args: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_echolock"))
        .arg("compare")
        .args(args)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn row<'a>(v: &'a Value, method: &str, case: &str) -> &'a Value {
    v["methods"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["method"] == method && r["case"] == case)
        .unwrap_or_else(|| panic!("no row {method} {case}"))
}

fn f(r: &Value, k: &str) -> f64 {
    r[k].as_f64().unwrap_or_else(|| panic!("{k}: {r}"))
}

#[test]
fn spin_rotator_steady_state_efficiency_under_white_noise() {
    let v = compare(&[
        "--method",
        "spin-rotator",
        "--case",
        "white-noise",
        "--runs",
        "400",
        "--budget-s",
        "300",
    ]);
    assert_eq!(v["methods"].as_array().unwrap().len(), 1);
    let r = row(&v, "spin-rotator", "white-noise");
    let (steady_p, steady_d) = (
        f(r, "polarisation_steady_efficiency"),
        f(r, "phase_steady_efficiency"),
    );
    println!(
        "spin-rotator, white noise, 400 × 300 s: steady-state efficiency |P| {steady_p:.3}, δ {steady_d:.3} (bound with Ω0 from the same counts); whole beam time against the Ω0-known bound: |P| {:.3}, δ {:.3}; measuring time {:.0} s",
        f(r, "polarisation_efficiency"),
        f(r, "phase_efficiency"),
        f(r, "measurement_s")
    );
    assert!(steady_p >= 0.8, "|P| steady-state efficiency {steady_p}");
    assert!(steady_d >= 0.8, "δ steady-state efficiency {steady_d}");
    // Not above the bound beyond the Monte Carlo's own uncertainty (an estimator cannot beat
    // the Cramér–Rao bound; a value far above 1 would mean a wrong bound).
    assert!(steady_p < 1.35 && steady_d < 1.35, "{steady_p} {steady_d}");
    // Bias far below the spread of one run, in |P| and δ: 0.3 σ is 6 standard errors of
    // the 400-run mean (σ/√400 = 0.05 σ). Not 3: the mean need not be exactly unbiased
    // (the README's table shows −1.7e-5 in |P|, 0.3 of the 1800-s σ, for both methods),
    // and a 3.1-mrad phase error (issue 21) is ≈ 8 σ of one run's δ here.
    for (bias, std) in [
        ("polarisation_bias", "polarisation_std"),
        ("phase_bias_rad", "phase_std_rad"),
    ] {
        assert!(
            f(r, bias).abs() < 0.3 * f(r, std),
            "{bias} {} against {std} {}",
            f(r, bias),
            f(r, std)
        );
    }
}

#[test]
fn energy_drift_biases_the_four_point_method_only() {
    let v = compare(&["--case", "energy-drift", "--runs", "12"]);
    let fp = row(&v, "four-point", "energy-drift");
    let sr = row(&v, "spin-rotator", "energy-drift");
    let (bound_p, bound_d) = (
        f(fp, "polarisation_bound_std"),
        f(fp, "phase_bound_std_rad"),
    );
    println!(
        "energy drift (+1.5 K nozzle over 1800 s): four-point bias |P| {:+.2e}, δ {:+.2e} rad; spin-rotator bias |P| {:+.2e}, δ {:+.2e} rad; bound σ {:.2e}, {:.2e} rad",
        f(fp, "polarisation_bias"),
        f(fp, "phase_bias_rad"),
        f(sr, "polarisation_bias"),
        f(sr, "phase_bias_rad"),
        bound_p,
        bound_d
    );
    // The four-point method's calibration goes stale: its bias is many bounds and many of
    // its own spreads.
    for (k, s, b) in [
        ("polarisation_bias", "polarisation_std", bound_p),
        ("phase_bias_rad", "phase_std_rad", bound_d),
    ] {
        let bias = f(fp, k).abs();
        assert!(
            bias > 10.0 * b && bias > 5.0 * f(fp, s),
            "four-point {k} {bias}"
        );
        // The spin-rotator follows the beam: its bias stays below one bound σ.
        let bias = f(sr, k).abs();
        assert!(bias < b, "spin-rotator {k} {bias} against the bound {b}");
    }
}

#[test]
fn bad_options_are_refused_with_the_option_named() {
    for (args, expect) in [
        (vec!["--runs", "1"], "--runs = 1"),
        (vec!["--budget-s", "100"], "--budget-s = 100"),
        (vec!["--budget-s", "nan"], "--budget-s = NaN"),
        (vec!["--threads", "0"], "--threads = 0"),
        (vec!["--case", "sunny"], "sunny"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_echolock"))
            .arg("compare")
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expect), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // Without the four-point method the budget need not cover its calibration scan.
    let v = compare(&[
        "--method",
        "spin-rotator",
        "--case",
        "white-noise",
        "--runs",
        "2",
        "--budget-s",
        "60",
    ]);
    assert_eq!(v["runs"], 2);
}
