//! `echolock simulate --scan` and `echolock compare --scan` (issue 15, part 2): the outputs,
//! a scan's α against its truth, and the refusals. The Monte Carlo acceptance (α unbiased,
//! uncertainties matching the spread) is `echolock-runs`' `tests/scan.rs`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{json, run, tmp};

/// A short scan: 8 points of 30 s, a 60-s calibration scan for the four-point method.
fn short(dir: &std::path::Path) -> String {
    let p = dir.join("scan.toml");
    std::fs::write(
        &p,
        "[scan]\nspin_echo_times_ps = [0, 10, 25, 50, 100, 200, 400, 800]\npoint_time_s = 30\n\n[calibration]\nduration_s = 60\n",
    )
    .unwrap();
    p.display().to_string()
}

#[test]
fn a_simulated_scan_gives_alpha_back_with_both_methods() {
    let d = tmp("both");
    let cfg = short(&d);
    for method in ["spin-rotator", "four-point"] {
        let out_dir = d.join(method);
        let o = out_dir.display().to_string();
        let v = json(&run(&[
            "simulate", "--scan", "--method", method, "--config", &cfg, "--out", &o, "--json",
        ]));
        assert_eq!(v["method"], method);
        assert_eq!(v["points"], 8);
        assert_eq!(v["beam_time_s"], 240.0);
        let truth = v["truth"]["alpha_per_ps"].as_f64().unwrap();
        assert_eq!(truth, 0.01);
        let alpha = v["fit"]["alpha_per_ps"].as_f64().unwrap();
        let err = v["fit"]["alpha_err_per_ps"].as_f64().unwrap();
        println!("{method}: α = {alpha} ± {err} (true {truth})");
        assert!(err > 0.0 && err < 0.02 * truth, "{err}");
        assert!((alpha - truth).abs() < 4.0 * err, "{alpha} ± {err}");
        assert_eq!(v["fit"]["points"], 8);
        assert!(v["points_without_estimate"].as_array().unwrap().is_empty());
        if method == "four-point" {
            assert_eq!(v["calibration_s"], 60.0);
            assert!(v["lock_time_s"].is_null());
        } else {
            assert!(v["lock_time_s"].as_f64().unwrap() < 10.0);
        }
        let csv = std::fs::read_to_string(out_dir.join("scan.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 9);
        assert!(lines[0].starts_with("spin_echo_time_ps,isf,true_polarisation,polarisation"));
        for f in ["summary.json", "config.toml", "scan.png", "scan.svg"] {
            assert!(out_dir.join(f).is_file(), "{f}");
        }
        assert!(!out_dir.join("timeseries.csv").exists());
        // The resolved configuration has the scan.
        let resolved = std::fs::read_to_string(out_dir.join("config.toml")).unwrap();
        assert!(resolved.contains("[scan]") && resolved.contains("point_time_s = 30"));
    }
}

#[test]
fn the_example_scan_configuration_runs() {
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/scan.toml");
    let d = tmp("example");
    for method in ["spin-rotator", "four-point"] {
        let o = d.join(method).display().to_string();
        let v = json(&run(&[
            "simulate", "--scan", "--method", method, "--config", cfg, "--out", &o, "--json",
        ]));
        assert_eq!(v["points"], 24);
        let alpha = v["fit"]["alpha_per_ps"].as_f64().unwrap();
        let err = v["fit"]["alpha_err_per_ps"].as_f64().unwrap();
        assert!(
            (alpha - 0.005).abs() < 4.0 * err,
            "{method}: {alpha} ± {err}"
        );
    }
}

#[test]
fn compare_scan_reports_both_methods() {
    let d = tmp("compare");
    let cfg = short(&d);
    let v = json(&run(&[
        "compare", "--scan", "--runs", "4", "--config", &cfg, "--json",
    ]));
    let rows = v["methods"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for r in rows {
        assert_eq!(r["runs"], 4);
        assert_eq!(r["failed"], 0);
        for k in [
            "alpha_mean_per_ps",
            "alpha_std_per_ps",
            "alpha_bias_in_se",
            "alpha_err_over_std",
            "point_z_rms",
        ] {
            assert!(r[k].as_f64().is_some_and(f64::is_finite), "{k}: {r}");
        }
    }
    assert_eq!(v["scan"]["point_time_s"], 30.0);
}

#[test]
fn scan_options_and_settings_that_cannot_apply_are_refused() {
    let d = tmp("refuse");
    let o = d.join("o").display().to_string();
    let refused = |args: &[&str], expect: &str| {
        let out = run(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    };
    refused(
        &["simulate", "--scan", "--open-loop", "--out", &o],
        "--open-loop does not apply to --scan",
    );
    refused(
        &["simulate", "--scan", "--duration-s", "10", "--out", &o],
        "--duration-s",
    );
    refused(&["compare", "--scan", "--budget-s", "100"], "--budget-s");
    refused(
        &["compare", "--scan", "--polarisation", "0.1"],
        "--polarisation",
    );
    for (toml, expect) in [
        ("[scan]\namplitude = 2\n", "[scan] amplitude"),
        ("[scan]\noffset = 0.5\n", "amplitude + offset ≤ 1"),
        (
            "[scan]\nspin_echo_times_ps = [0, 1]\n",
            "[scan] spin_echo_times_ps",
        ),
        ("[scan]\nrate = 1\n", "rate"),
        (
            "[scan]\npoint_time_s = 30\n[calibration]\nduration_s = 600\n",
            "[scan] point_time_s",
        ),
    ] {
        let p = d.join("bad.toml");
        std::fs::write(&p, toml).unwrap();
        let c = p.display().to_string();
        refused(
            &[
                "simulate",
                "--scan",
                "--method",
                "four-point",
                "--config",
                &c,
                "--out",
                &o,
            ],
            expect,
        );
    }
}
