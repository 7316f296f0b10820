//! Spin-echo scans on the simulated instrument (`echolock_runs::scan`, issue 15 part 2):
//! both methods measure the ISF a·exp(−α t) + c at 16 spin-echo times at equal beam time,
//! and the ISF fit gives α back. By Monte Carlo with fixed seeds (run k has the seed
//! 1 + 1000 k + 17).
//!
//! The tolerances, from the Monte Carlo's own error with 100 runs:
//! * the bias of α within 2.5 standard errors of the mean (an unbiased estimator passes with
//!   probability 0.988; the issue asks for 1 SE, which an unbiased estimator meets only with
//!   probability 0.68 — the README gives the measured values with 400 runs);
//! * the rms of the reported 68 % half-widths over the spread of α within [0.8, 1.2] (the
//!   spread of 100 runs is known to ±7 %);
//! * per point, the rms of (|P| − truth)/σ over the 1600 points of a method within
//!   [0.85, 1.15] (±1.8 % from their number if independent; the points of one run share
//!   the calibration or the tracker's state, hence the margin), its mean within ±0.15.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_runs::Config;
use echolock_runs::compare::Method;
use echolock_runs::scan::{ScanRow, fit_scan_run, run_scan, scan_monte_carlo};

/// The default scan with a minute per point (960 s per scan) and a 300-s calibration scan:
/// the four-point method has 41 s per point.
fn quick() -> Config {
    let mut c = Config::default();
    c.scan.point_time_s = 60.0;
    c.calibration.duration_s = 300.0;
    c
}

/// Runs per method.
const RUNS: usize = 100;

fn show(r: &ScanRow) {
    println!(
        "{}: {} runs, α = {:.6e} ± {:.2e} (spread), bias {:+.2e} = {:+.2} SE, reported/spread {:.3}; a bias {:+.2e} (spread {:.2e}), c bias {:+.2e} (spread {:.2e}); point z rms {:.3}, mean {:+.3}; failed {}, missing points {}",
        r.method.name(),
        r.runs,
        r.alpha_mean_per_ps,
        r.alpha_std_per_ps,
        r.alpha_bias_per_ps,
        r.alpha_bias_in_se,
        r.alpha_err_over_std,
        r.a[2],
        r.a[1],
        r.c[2],
        r.c[1],
        r.point_z_rms,
        r.point_z_mean,
        r.failed,
        r.missing_points
    );
}

#[test]
fn both_methods_recover_alpha_without_bias_and_with_honest_uncertainties() {
    let c = quick();
    let rows =
        scan_monte_carlo(&c, &[Method::SpinRotator, Method::FourPoint], RUNS, &|_| {}).unwrap();
    assert_eq!(rows.len(), 2);
    for r in &rows {
        show(r);
        assert_eq!(r.runs, RUNS);
        assert_eq!(r.failed, 0, "fits failed or α on a bound");
        assert_eq!(r.missing_points, 0);
        assert!(r.alpha_bias_in_se.abs() <= 2.5, "{}", r.alpha_bias_in_se);
        assert!(
            (0.8..=1.2).contains(&r.alpha_err_over_std),
            "reported/spread {}",
            r.alpha_err_over_std
        );
        assert!(
            (0.85..=1.15).contains(&r.point_z_rms),
            "point z rms {}",
            r.point_z_rms
        );
        assert!(r.point_z_mean.abs() <= 0.15, "{}", r.point_z_mean);
        // a and c: unbiased within 3 standard errors too.
        for (name, s) in [("a", r.a), ("c", r.c)] {
            assert!(
                s[2].abs() <= 3.0 * s[1] / (RUNS as f64).sqrt(),
                "{name}: bias {} spread {}",
                s[2],
                s[1]
            );
        }
    }
    // At equal beam time the spin-rotator's α is the more precise (the four-point method
    // loses its calibration scan and its settling time).
    let (sr, fp) = (&rows[0], &rows[1]);
    assert!(
        sr.alpha_std_per_ps < fp.alpha_std_per_ps,
        "{} {}",
        sr.alpha_std_per_ps,
        fp.alpha_std_per_ps
    );
}

#[test]
fn each_point_uses_its_own_time_only() {
    let c = quick();
    let f_saw = f64::from(c.controller.sawtooth_frequency_hz);
    let sr = run_scan(&c, Method::SpinRotator, Box::new(|_| {})).unwrap();
    assert_eq!(sr.points.len(), 16);
    assert_eq!(sr.calibration_s, 0.0);
    let lock = sr.lock_time_s.expect("the spin-rotator locks");
    assert!(lock < 10.0, "{lock}");
    // After the first point: every period of the point but those of the settling time
    // (the period in which the sample changes ends the previous point's usable time).
    let whole = ((c.scan.point_time_s - c.scan.settle_s) * f_saw).round() as u64;
    for p in &sr.points[1..] {
        assert_eq!(p.blocks, whole, "{p:?}");
    }
    assert!(sr.points[0].blocks > whole - (lock * f_saw) as u64 - 10);
    let fp = run_scan(&c, Method::FourPoint, Box::new(|_| {})).unwrap();
    assert_eq!(fp.calibration_s, 300.0);
    assert!((fp.point_time_s - (960.0 - 300.0) / 16.0).abs() < 1e-9);
    for p in &fp.points {
        assert!(p.blocks >= 8, "{p:?}");
        // The truth is the instrument's at the point's sample: beam polarisation × I(t).
        assert!((p.true_polarisation - 0.6 * p.isf).abs() < 1e-9 * p.isf);
    }
    // The fit names what it fitted.
    let (data, f) = fit_scan_run(&fp).unwrap();
    assert_eq!(data.times_ps.len(), 16);
    assert_eq!(f.fit.points, 16);
}

#[test]
fn scans_refuse_what_they_cannot_simulate() {
    let mut c = quick();
    c.beam.schedule.kind = echolock_sim::config::ScheduleKind::NozzleRamp;
    let e = run_scan(&c, Method::SpinRotator, Box::new(|_| {})).unwrap_err();
    assert!(e.to_string().contains("[beam.schedule] kind"), "{e}");
    let mut c = quick();
    c.controller.correct_readout = false;
    let e = run_scan(&c, Method::SpinRotator, Box::new(|_| {})).unwrap_err();
    assert!(
        e.to_string().contains("[controller] correct_readout"),
        "{e}"
    );
    let mut c = quick();
    c.sample.vanish_start_s = Some(10.0);
    c.sample.vanish_duration_s = Some(1.0);
    let e = run_scan(&c, Method::FourPoint, Box::new(|_| {})).unwrap_err();
    assert!(e.to_string().contains("[sample] vanish_start_s"), "{e}");
    // The four-point method's calibration scan leaves too little time per point.
    let mut c = quick();
    c.calibration.duration_s = 900.0;
    let e = run_scan(&c, Method::FourPoint, Box::new(|_| {})).unwrap_err();
    assert!(e.to_string().contains("[scan] point_time_s"), "{e}");
}
