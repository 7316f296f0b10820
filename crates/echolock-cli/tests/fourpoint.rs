//! `echolock fourpoint`, `echolock calibrate` and `echolock simulate --method four-point`:
//! whole runs of the binary, on the Cambridge data (skipped with a message when the folder
//! is absent; failing then if `ECHOLOCK_REQUIRE_FACILITY_DATA=1`) and on synthetic files,
//! and every kind of bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{facility_data, json, run, s, tmp};

use std::path::{Path, PathBuf};

fn data(test: &str) -> Option<PathBuf> {
    facility_data(test)
}

fn no_nan_in(path: &Path) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(
        !text.contains("NaN") && !text.contains("nan") && !text.contains("inf"),
        "{}",
        path.display()
    );
}

/// Acceptance through the command line: both dy files, from the CSV export and from the
/// `.mat`, agree with the facility to ≤ 1e-9; the results files have the documented columns.
#[test]
fn fourpoint_on_the_facility_files() {
    let Some(dir) = data("fourpoint_on_the_facility_files") else {
        return;
    };
    let out = tmp("facility");
    for (export, mat, sets) in [
        ("ASSA_dy018713", "dy018713", 3604),
        ("ASSA_dy019253", "dy019253", 390),
    ] {
        let raw = dir.join("dy").join(format!("{export}_raw.csv"));
        let meta = dir.join("dy").join(format!("{export}.json"));
        let m = dir.join("mat").join(format!("{mat}.mat"));
        let r_csv = out.join(format!("{export}.csv"));
        let r_mat = out.join(format!("{mat}.csv"));
        let a = json(&run(&[
            "fourpoint",
            "--raw",
            s(&raw),
            "--meta",
            s(&meta),
            "--out",
            s(&r_csv),
            "--json",
        ]));
        let b = json(&run(&["fourpoint", s(&m), "--out", s(&r_mat), "--json"]));
        for v in [&a, &b] {
            assert_eq!(v["sets"], sets);
            let g = &v["facility_agreement"];
            assert_eq!(g["compared"], sets);
            assert!(g["max"].as_f64().unwrap() <= 1e-9, "{g}");
        }
        assert_eq!(a["source"], "csv");
        assert_eq!(b["source"], "mat");
        let text = std::fs::read_to_string(&r_csv).unwrap();
        let mut lines = text.lines();
        assert!(lines.next().unwrap().starts_with(
            "loop,point,A,B,C,Preal,Pimag,Pmag,A_err,B_err,C_err,Preal_err,Pimag_err,Pmag_err"
        ));
        assert_eq!(lines.count(), sets);
        // The same numbers from both readers.
        assert_eq!(text, std::fs::read_to_string(&r_mat).unwrap());
        let mean = std::fs::read_to_string(out.join(format!("{export}_mean.csv"))).unwrap();
        assert!(mean.starts_with("point,ibase_A,loops,A,B,C,Preal,Pimag,Pmag,"));
        no_nan_in(&r_csv);
        no_nan_in(&out.join(format!("{export}_mean.csv")));
    }
    // The plain-text summary names the agreement.
    let o = run(&["fourpoint", s(&dir.join("mat").join("dy019253.mat"))]);
    assert!(o.status.success());
    let t = String::from_utf8(o.stdout).unwrap();
    assert!(
        t.contains("deltacoarse") && t.contains("agreement with the facility"),
        "{t}"
    );
}

/// `echolock calibrate` on the facility's beam scan: every documented key, the stored ω
/// within 2σ, the figure and the fit table written.
#[test]
fn calibrate_a_facility_scan() {
    let Some(dir) = data("calibrate_a_facility_scan") else {
        return;
    };
    let out = tmp("calibrate");
    let scan = dir.join("calib").join("beam_2021-10-22T09-26-17_scan.csv");
    let v = json(&run(&[
        "calibrate",
        "--scan",
        s(&scan),
        "--json",
        "--out",
        s(&out),
    ]));
    for k in [
        "omega0_rad_per_a",
        "sigma_a",
        "amplitude",
        "offset",
        "phase_rad",
        "e0_mev",
        "fwhm_mev",
    ] {
        assert!(v[k].as_f64().unwrap().is_finite(), "{k}");
        assert!(v[format!("{k}_err")].as_f64().unwrap() > 0.0, "{k}_err");
    }
    let stored = 2055.53721027601;
    let z = (stored - v["omega0_rad_per_a"].as_f64().unwrap())
        / v["omega0_rad_per_a_err"].as_f64().unwrap();
    assert!(z.abs() < 2.0, "{z}");
    assert!((v["e0_mev"].as_f64().unwrap() - 8.0964).abs() < 0.003);
    for f in [
        "calibration.json",
        "calibration_fit.csv",
        "calibration.png",
        "calibration.svg",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    no_nan_in(&out.join("calibration_fit.csv"));
    // Without the envelope: σ and the FWHM are not determined and written as null.
    let v = json(&run(&[
        "calibrate",
        "--scan",
        s(&scan),
        "--json",
        "--no-envelope",
    ]));
    assert!(v["sigma_a"].is_null() && v["fwhm_mev"].is_null());
}

/// A small synthetic export (any PSU name, tilt, loop count) through the command line.
fn synthetic_export(dir: &Path, currents: [f64; 4], npoints_meta: usize) -> (PathBuf, PathBuf) {
    let (w0, sigma, wratio) = (2055.5, 0.046, 1326.0);
    let (wp, sp) = (w0 / wratio, sigma * wratio);
    let poly = [0.0, 0.0, 0.012, 1.46];
    let tilt = 127.0f64;
    let mut raw = String::from(
        "loop,point,ibase_A,setime_ps,I1_A,I2_A,I3_A,I4_A,n1_A,n2_A,n3_A,n4_A,bkg_A\n",
    );
    for lp in 1..=2 {
        let bkg = 4.4e-13 * lp as f64;
        for pt in 1..=3 {
            let ib = 0.5 * pt as f64;
            let x = ib * (tilt * std::f64::consts::PI / 180.0).cos();
            let i0 = poly.iter().fold(0.0, |a, c| a * x + c);
            let n: Vec<String> = currents
                .iter()
                .map(|&i| {
                    let xx = i - i0;
                    let w = (-xx * xx / (2.0 * sp * sp)).exp();
                    // A little deterministic "noise" so that no set fits exactly.
                    let wiggle = 2e-14 * ((lp * 7 + pt * 3) as f64 + 10.0 * i).sin();
                    let v = w * (2e-11 * (wp * xx).cos() + 3e-12 * (wp * xx).sin())
                        + 4.8e-11
                        + 1e-14 * pt as f64
                        + wiggle;
                    format!("{v:e}")
                })
                .collect();
            raw.push_str(&format!(
                "{lp},{pt},{ib},NaN,{},{},{},{},{},{bkg}\n",
                currents[0],
                currents[1],
                currents[2],
                currents[3],
                n.join(",")
            ));
        }
    }
    let rp = dir.join("X_raw.csv");
    std::fs::write(&rp, raw).unwrap();
    let meta = serde_json::json!({
        "export_name": "X", "psu": "norm", "tilt_deg": tilt,
        "numloops": 2, "loops_present": 2, "npoints": npoints_meta,
        "loop_bkg_A": [4.4e-13, 8.8e-13],
        "beam": {"omega0_rad_per_A": w0, "sigma_A": sigma},
        "phasecoil": {"wratio": wratio},
        "four_point": {"poly_coeff_highest_first": poly},
    });
    let mp = dir.join("X.json");
    std::fs::write(&mp, meta.to_string()).unwrap();
    (rp, mp)
}

#[test]
fn fourpoint_on_a_synthetic_export() {
    let d = tmp("synthetic");
    let (raw, meta) = synthetic_export(&d, [0.1, 1.1134, 2.1268, 3.1402], 3);
    let out = d.join("r.csv");
    let v = json(&run(&[
        "fourpoint",
        "--raw",
        s(&raw),
        "--meta",
        s(&meta),
        "--out",
        s(&out),
        "--json",
    ]));
    assert_eq!(v["psu"], "norm");
    assert_eq!(v["sets"], 6);
    assert!(v["facility_agreement"].is_null());
    no_nan_in(&out);
    for noise in ["pooled-shot", "per-set", "1e-13"] {
        let v = json(&run(&[
            "fourpoint",
            "--raw",
            s(&raw),
            "--meta",
            s(&meta),
            "--noise",
            noise,
            "--json",
        ]));
        assert!(v["noise_a"].as_f64().unwrap() > 0.0, "{noise}");
    }
}

/// Bad input: one line on stderr naming the file and the line or field, exit code 2, no
/// panic, no output file with NaN.
#[test]
fn bad_input_is_refused_clearly() {
    let d = tmp("bad");
    let good = [0.1, 1.1134, 2.1268, 3.1402];
    let check = |args: &[&str], needles: &[&str]| {
        let o = run(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(!err.contains("panicked"), "{err}");
        for n in needles {
            assert!(err.contains(n), "{args:?}: expected {n:?} in {err}");
        }
    };
    // Wrong column count, non-numeric cell, NaN current, in the raw file.
    let (raw, meta) = synthetic_export(&d, good, 3);
    let text = std::fs::read_to_string(&raw).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let variants = [
        (
            lines[2].rsplit_once(',').unwrap().0.to_string(),
            ":3: 12 columns, expected 13",
        ),
        (
            lines[2].replacen("1.1134", "x1", 1),
            ":3: `I2_A` = \"x1\": not a number",
        ),
        (
            lines[2].replacen("1.1134", "NaN", 1),
            ":3: `I2_A` = NaN: phase-coil currents must be finite",
        ),
    ];
    for (k, (row, msg)) in variants.iter().enumerate() {
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        l[2] = row.clone();
        let p = d.join(format!("bad{k}_raw.csv"));
        std::fs::write(&p, l.join("\n")).unwrap();
        let out = d.join(format!("bad{k}.csv"));
        check(
            &[
                "fourpoint",
                "--raw",
                s(&p),
                "--meta",
                s(&meta),
                "--out",
                s(&out),
            ],
            &[s(&p), msg],
        );
        assert!(!out.exists());
    }
    // Metadata that does not match the file.
    let dm = tmp("bad-meta");
    let (raw2, meta2) = synthetic_export(&dm, good, 4);
    check(
        &["fourpoint", "--raw", s(&raw2), "--meta", s(&meta2)],
        &[
            s(&meta2),
            "`npoints` = 4: does not match X_raw.csv (3 points)",
        ],
    );
    // Four equal currents: a singular fit, named by loop and point.
    let de = tmp("bad-equal");
    let (raw3, meta3) = synthetic_export(&de, [0.5; 4], 3);
    check(
        &["fourpoint", "--raw", s(&raw3), "--meta", s(&meta3)],
        &[s(&raw3), "loop 1, point 1", "singular"],
    );
    // Corrupt and truncated .mat files.
    let junk = d.join("junk.mat");
    std::fs::write(&junk, b"this is not a mat file at all").unwrap();
    check(
        &["fourpoint", s(&junk)],
        &[s(&junk), "not a MATLAB v5 file"],
    );
    let mut header = vec![b' '; 116];
    header.extend([0u8; 8]);
    header.extend([0x00, 0x01, b'I', b'M']);
    header.extend([15, 0, 0, 0, 200, 0, 0, 0, 1, 2, 3]);
    let trunc = d.join("trunc.mat");
    std::fs::write(&trunc, &header).unwrap();
    check(&["fourpoint", s(&trunc)], &[s(&trunc), "truncated"]);
    if let Some(data) = data("bad_input_is_refused_clearly (real .mat part)") {
        let bytes = std::fs::read(data.join("mat").join("dy019253.mat")).unwrap();
        let cut = d.join("cut.mat");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        check(&["fourpoint", s(&cut)], &[s(&cut), "byte"]);
        let mut flipped = bytes.clone();
        for b in &mut flipped[2000..2100] {
            *b ^= 0xa5;
        }
        let corrupt = d.join("corrupt.mat");
        std::fs::write(&corrupt, &flipped).unwrap();
        check(&["fourpoint", s(&corrupt)], &[s(&corrupt)]);
    }
    // Arguments.
    check(&["fourpoint"], &["nothing to reduce"]);
    check(&["fourpoint", "--raw", s(&raw)], &["--raw needs --meta"]);
    check(
        &["fourpoint", s(&raw)],
        &["--raw FILE_raw.csv --meta FILE.json"],
    );
    check(
        &[
            "fourpoint",
            "--raw",
            s(&raw),
            "--meta",
            s(&meta),
            "--noise",
            "loud",
        ],
        &["--noise"],
    );
    check(&["fourpoint", s(&d.join("missing.mat"))], &["missing.mat"]);
    // Calibration scans.
    let scan = d.join("s_scan.csv");
    std::fs::write(&scan, "I_A,detector_A\n0.0,1e-10\n0.001,abc\n").unwrap();
    check(
        &["calibrate", "--scan", s(&scan)],
        &[s(&scan), ":3: `detector_A` = \"abc\""],
    );
    std::fs::write(&scan, "I_A,detector_A\n0.0,1e-10,3\n").unwrap();
    check(
        &["calibrate", "--scan", s(&scan)],
        &[":2: 3 columns, expected 2"],
    );
    let flat: String = (0..40)
        .map(|k| format!("{},1e-10\n", k as f64 * 1e-3))
        .collect();
    std::fs::write(&scan, format!("I_A,detector_A\n{flat}")).unwrap();
    check(
        &["calibrate", "--scan", s(&scan)],
        &[s(&scan), "readings are equal"],
    );
    check(
        &[
            "calibrate",
            "--scan",
            s(&scan),
            "--field-integral-t-m-per-a",
            "0",
        ],
        &["--field-integral-t-m-per-a"],
    );
    // A set the AC-coupled driver cannot hold (refused before the calibration scan).
    check(
        &[
            "simulate",
            "--method",
            "four-point",
            "--preset",
            "cambridge-2021",
            "--out",
            s(&d.join("sim2")),
        ],
        &["`[four_point] base_current_a` = 0.1", "ac_corner_hz = 0"],
    );
    // Simulation flags that do not apply.
    check(
        &[
            "simulate",
            "--method",
            "four-point",
            "--open-loop",
            "--out",
            s(&d.join("sim")),
        ],
        &["four-point"],
    );
}

/// `echolock simulate --method four-point`: the spin-rotator's summary fields plus the
/// calibration; a beam-energy ramp after the calibration shows as a bias.
#[test]
fn simulate_four_point_and_the_drift_bias() {
    let d = tmp("sim");
    let cfg = d.join("fp.toml");
    std::fs::write(
        &cfg,
        "[four_point]\ndwell_s = 0.25\n[calibration]\nduration_s = 300.0\n",
    )
    .unwrap();
    let out = d.join("steady");
    let v = json(&run(&[
        "simulate",
        "--method",
        "four-point",
        "--config",
        s(&cfg),
        "--duration-s",
        "120",
        "--out",
        s(&out),
        "--json",
    ]));
    for key in [
        "polarisation",
        "polarisation_std",
        "phase_rad",
        "phase_std_rad",
        "true_polarisation",
        "true_phase_rad",
        "samples",
        "sim_seconds",
        "wall_seconds",
        "sets",
        "reported_polarisation_err",
        "polarisation_bias",
    ] {
        assert!(v[key].is_number(), "missing {key}");
    }
    assert_eq!(v["method"], "four-point");
    let cal = &v["calibration"];
    for key in [
        "omega0_rad_per_a",
        "sigma_a",
        "e0_mev",
        "fwhm_mev",
        "duration_s",
    ] {
        assert!(cal[key].is_number(), "calibration.{key}");
    }
    assert_eq!(cal["duration_s"], 300.0);
    assert_eq!(v["samples"], 420_000);
    assert!((v["sim_seconds"].as_f64().unwrap() - 420.0).abs() < 1e-6);
    // The efficiencies against the §7 limit: least squares on counts reaches 0.96 of the
    // counting-time limit (`four_point_efficiency.rs`, 20 000 sets); here the observed
    // variance comes from this run's sets alone, whose relative Monte Carlo error is
    // √(2/(sets − 1)) (15 % for the 93 sets of 120 s), so the efficiency must lie within
    // 3 of those of 0.96, both ways; including the settling time it is smaller by exactly
    // the fraction of time counted.
    let cr = &v["cramer_rao"];
    let sets = v["sets"].as_f64().unwrap();
    let mc = 3.0 * (2.0 / (sets - 1.0)).sqrt();
    assert!(mc < 0.6, "{sets} sets");
    for key in [
        "efficiency_counting_polarisation",
        "efficiency_counting_phase",
    ] {
        let e = cr[key].as_f64().unwrap();
        assert!(
            (0.96 / (1.0 + mc)..0.96 / (1.0 - mc)).contains(&e),
            "{key} {e}, {sets} sets"
        );
    }
    let frac = v["dwell_s"].as_f64().unwrap()
        / (v["dwell_s"].as_f64().unwrap() + v["settle_s"].as_f64().unwrap());
    for q in ["polarisation", "phase"] {
        let counting = cr[format!("efficiency_counting_{q}")].as_f64().unwrap();
        let total = cr[format!("efficiency_total_{q}")].as_f64().unwrap();
        assert!(
            (total / counting - frac).abs() < 1e-9,
            "{q}: {total} {counting}"
        );
    }
    for f in [
        "summary.json",
        "sets.csv",
        "calibration.csv",
        "timeseries.csv",
        "config.toml",
        "calibration.png",
        "fourpointsets.svg",
    ] {
        assert!(out.join(f).exists(), "missing {f}");
    }
    no_nan_in(&out.join("sets.csv"));
    let steady_bias = v["max_segment_polarisation_bias"].as_f64().unwrap();
    let sd = v["polarisation_std"].as_f64().unwrap();

    // The nozzle warms from 8 to 9.5 meV after the calibration.
    std::fs::write(
        &cfg,
        "[four_point]\ndwell_s = 0.25\n[calibration]\nduration_s = 300.0\n[beam.schedule]\nkind = \"nozzle-ramp\"\nstart_s = 320.0\nduration_s = 60.0\n",
    )
    .unwrap();
    let v = json(&run(&[
        "simulate",
        "--method",
        "four-point",
        "--config",
        s(&cfg),
        "--duration-s",
        "120",
        "--out",
        s(&d.join("drift")),
        "--json",
        "--no-series",
    ]));
    let drift_bias = v["max_segment_polarisation_bias"].as_f64().unwrap();
    eprintln!(
        "max segment bias of |P|: steady {steady_bias:.2e}, drifting {drift_bias:.2e} (set sd {sd:.2e})"
    );
    assert!(
        drift_bias > 10.0 * steady_bias.max(sd / 3.0),
        "{drift_bias} vs {steady_bias}"
    );
    assert!(v["energy_mev_end"].as_f64().unwrap() > 9.4);
    assert!(d.join("drift").join("fourpointsets.png").exists());
}
