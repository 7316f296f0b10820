//! The calibration-scan fit against scipy's `curve_fit` on a committed synthetic scan
//! (`tests/golden/calibration_scipy.py` generates both files): the same optimum to 1e-6 of
//! each parameter's uncertainty (measured: at most 8.2e-7, σ_A and σ_σ; the objective is so
//! flat there that two scipy runs at different tolerances differ by 3.6e-7), the same
//! uncertainties to 1e-7 (measured 5.6e-8), the same residual sum of squares to 1e-9.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_analysis::calibration::{Envelope, fit_scan};

#[test]
fn matches_scipy_curve_fit() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let csv = std::fs::read_to_string(dir.join("calibration_synthetic_scan.csv")).unwrap();
    let (mut i, mut y) = (Vec::new(), Vec::new());
    for line in csv.lines().skip(1) {
        let (a, b) = line.split_once(',').unwrap();
        i.push(a.parse::<f64>().unwrap());
        y.push(b.parse::<f64>().unwrap());
    }
    assert_eq!(i.len(), 151);
    let g: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("calibration_synthetic_scipy.json")).unwrap(),
    )
    .unwrap();
    let f = fit_scan(&i, &y, Envelope::Gaussian).unwrap();
    for (name, m) in [
        ("offset", f.offset),
        ("amplitude", f.amplitude),
        ("omega0_rad_per_a", f.omega0_rad_per_a),
        ("sigma_a", f.sigma_a),
        ("phase_rad", f.phase_rad),
    ] {
        let v = g["fit"][name].as_f64().unwrap();
        let e = g["err"][name].as_f64().unwrap();
        assert!(
            (m.value - v).abs() < 1e-6 * e,
            "{name}: {} vs scipy {v} (±{e})",
            m.value
        );
        assert!(
            (m.err / e - 1.0).abs() < 1e-7,
            "{name}: err {} vs scipy {e}",
            m.err
        );
    }
    let rss = g["rss"].as_f64().unwrap();
    assert!((f.rss / rss - 1.0).abs() < 1e-9);
}
