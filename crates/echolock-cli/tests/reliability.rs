//! Issue 18 through the binary: ill-posed fits and nonsense refused in one line with exit
//! code 2 (or done right), outputs that appear complete or not at all (on a full disk too),
//! and no output over an input or a device.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{bin, children_under_1gb, facility_data, json, run, s, tmp};

use std::path::{Path, PathBuf};
use std::process::Output;

fn data(test: &str) -> Option<PathBuf> {
    facility_data(test)
}

/// Refused in one short line with exit code 2; returns the line.
fn refused(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.len() < 800, "{} bytes: {}", err.len(), &err[..200]);
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// A calibration scan whose currents appear twice (the sweep concatenated with itself)
/// gives the facility's ω0 and E0, not the alias.
#[test]
fn a_repeated_calibration_scan_gives_the_one_sweep_answer() {
    let Some(d) = data("a_repeated_calibration_scan_gives_the_one_sweep_answer") else {
        return;
    };
    let dir = tmp("repeated");
    let scan = d.join("calib").join("beam_2021-06-23T10-22-19_scan.csv");
    let once = json(&run(&["calibrate", "--scan", s(&scan), "--json"]));
    let text = std::fs::read_to_string(&scan).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let rows: Vec<&str> = lines.filter(|l| !l.trim().is_empty()).collect();
    let twice = dir.join("twice_scan.csv");
    std::fs::write(
        &twice,
        format!("{header}\n{}\n{}\n", rows.join("\n"), rows.join("\n")),
    )
    .unwrap();
    let v = json(&run(&["calibrate", "--scan", s(&twice), "--json"]));
    let (w1, w2) = (
        once["omega0_rad_per_a"].as_f64().unwrap(),
        v["omega0_rad_per_a"].as_f64().unwrap(),
    );
    let err = once["omega0_rad_per_a_err"].as_f64().unwrap();
    assert!((w1 - w2).abs() < 3.0 * err, "{w2} against {w1} ± {err}");
    let e0 = v["e0_mev"].as_f64().unwrap();
    assert!((e0 - once["e0_mev"].as_f64().unwrap()).abs() < 0.05, "{e0}");
    assert!((7.5..8.5).contains(&e0), "E0 = {e0} meV");
    children_under_1gb();
}

/// A four-point set whose currents are one period apart (the facility's export of dy018713
/// with its currents, and the sidecar's phase step, made four times the quarter period):
/// refused in one line, exit 2, no output — it once gave |P| = 76 ± 0.19 with exit 0.
#[test]
fn four_point_currents_one_period_apart_are_refused() {
    let Some(d) = data("four_point_currents_one_period_apart_are_refused") else {
        return;
    };
    let dir = tmp("one-period");
    let raw = std::fs::read_to_string(d.join("dy").join("ASSA_dy018713_raw.csv")).unwrap();
    let mut lines = raw.lines();
    let header = lines.next().unwrap();
    let cols: Vec<&str> = header.split(',').collect();
    let idx: Vec<usize> = (1..=4)
        .map(|k| cols.iter().position(|c| *c == format!("I{k}_A")).unwrap())
        .collect();
    let first: Vec<f64> = lines
        .clone()
        .next()
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap_or(f64::NAN))
        .collect();
    let quarter = first[idx[1]] - first[idx[0]];
    let mut text = format!("{header}\n");
    for l in lines.filter(|l| !l.trim().is_empty()) {
        let mut f: Vec<String> = l.split(',').map(str::to_string).collect();
        for (k, &i) in idx.iter().enumerate() {
            f[i] = format!("{:?}", first[idx[0]] + 4.0 * quarter * k as f64);
        }
        text.push_str(&f.join(","));
        text.push('\n');
    }
    let raw_path = dir.join("period_raw.csv");
    std::fs::write(&raw_path, text).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(d.join("dy").join("ASSA_dy018713.json")).unwrap(),
    )
    .unwrap();
    meta["four_point"]["phase_step_A"] = serde_json::json!(4.0 * quarter);
    let meta_path = dir.join("period.json");
    std::fs::write(&meta_path, meta.to_string()).unwrap();
    let out = dir.join("r.csv");
    let err = refused(&run(&[
        "fourpoint",
        "--raw",
        s(&raw_path),
        "--meta",
        s(&meta_path),
        "--out",
        s(&out),
    ]));
    assert!(err.contains("whole periods apart"), "{err}");
    assert!(!out.exists());
    children_under_1gb();
}

/// Configuration values that would make the model nonsense are refused under the user's
/// key, with long values cut.
#[test]
fn nonsense_configurations_are_refused_under_the_users_key() {
    let dir = tmp("nonsense");
    let cases: &[(&str, &str, &str)] = &[
        (
            "negative.toml",
            "[phase_coil]\nfield_integral_t_m_per_a = -1.5e-5\n",
            "`[phase_coil] field_integral_t_m_per_a` = -1.5e-5",
        ),
        (
            "tiny.toml",
            "[phase_coil]\nfield_integral_t_m_per_a = 1e-300\n",
            "phase_coil] field_integral_t_m_per_a",
        ),
    ];
    for (name, body, expect) in cases {
        let p = dir.join(name);
        std::fs::write(&p, body).unwrap();
        let out = bin()
            .args(["simulate", "--config", s(&p), "--out"])
            .arg(dir.join("o"))
            .args(["--no-figures", "--no-series", "--duration-s", "1"])
            .output()
            .unwrap();
        let e = refused(&out);
        assert!(e.contains(expect), "{name}: {e}");
        assert!(!e.contains("response_reference"), "{name}: {e}");
        assert!(e.len() < 400, "{name}: {e}");
    }
    // A 3 MB value makes a short message.
    let p = dir.join("long.toml");
    std::fs::write(
        &p,
        format!("[beam]\nenergy_mev = \"{}\"\n", "9".repeat(3 << 20)),
    )
    .unwrap();
    let e = refused(&run(&["config", "show", "--config", s(&p)]));
    assert!(e.contains("characters"), "{e}");
    assert!(!dir.join("o").join("summary.json").exists());
    children_under_1gb();
}

/// `[detector] f1_hz` far above the sample rate: the detector is the other pole alone, the
/// run finite (it made every sample NaN and reported |P| = 0 ± 0).
#[test]
fn a_very_fast_detector_pole_gives_a_finite_run() {
    let dir = tmp("fastpole");
    let p = dir.join("fast.toml");
    std::fs::write(&p, "[detector]\nf1_hz = 2e5\n").unwrap();
    let out = bin()
        .args([
            "simulate",
            "--config",
            s(&p),
            "--json",
            "--no-figures",
            "--out",
        ])
        .arg(dir.join("o"))
        .args(["--duration-s", "20"])
        .output()
        .unwrap();
    let v = json(&out);
    let text = v.to_string();
    assert!(
        !text.contains("NaN") && !text.contains("null,\"polar"),
        "{text}"
    );
    let series = std::fs::read_to_string(dir.join("o").join("timeseries.csv")).unwrap();
    assert!(!series.contains("NaN"));
    children_under_1gb();
}

/// A response trace whose detector never changes is refused.
#[test]
fn a_constant_detector_trace_is_refused() {
    let dir = tmp("flat");
    let p = dir.join("flat.csv");
    let mut t = String::from("t_s,coil_a,detector_v\n");
    for k in 0..4000 {
        let coil = if (k / 50) % 2 == 0 { 0.70 } else { 0.75 };
        t.push_str(&format!("{},{coil},-1.25\n", k as f64 * 1e-3));
    }
    std::fs::write(&p, t).unwrap();
    let out = run(&[
        "response",
        "fit",
        "--trace",
        s(&p),
        "--frequency-hz",
        "10",
        "--out",
        s(&dir.join("fit")),
    ]);
    let e = refused(&out);
    assert!(e.contains("never changes"), "{e}");
    children_under_1gb();
}

/// `board set k=a k=b` and an unusable `--flash` are refused.
#[test]
fn duplicate_settings_and_an_unusable_flash_are_refused() {
    let e = refused(&run(&[
        "board",
        "set",
        "--port",
        "/nonexistent",
        "centre_offset_rel=0.1",
        "centre_offset_rel=0.2",
    ]));
    assert!(e.contains("twice"), "{e}");
    for flash in ["/proc/version", "/nonexistent-dir/flash.bin", "/tmp"] {
        let e = refused(&run(&[
            "board",
            "virtual",
            "--duration-s",
            "0.1",
            "--flash",
            flash,
        ]));
        assert!(e.contains("--flash"), "{flash}: {e}");
    }
    children_under_1gb();
}

fn synthetic_dy(dir: &Path) -> Option<(PathBuf, PathBuf)> {
    let d = data("synthetic_dy")?;
    let mat = d.join("mat").join("dy019253.mat");
    let copy = dir.join("dy019253.mat");
    std::fs::copy(&mat, &copy).unwrap();
    Some((copy, d))
}

/// `--out` naming the input, its sidecar or a device is refused, and the input unchanged.
#[test]
fn outputs_never_overwrite_inputs_or_devices() {
    let dir = tmp("inputs");
    let Some((mat, d)) = synthetic_dy(&dir) else {
        return;
    };
    let before = std::fs::read(&mat).unwrap();
    let e = refused(&run(&["fourpoint", s(&mat), "--out", s(&mat)]));
    assert!(e.contains("is the input"), "{e}");
    assert_eq!(std::fs::read(&mat).unwrap(), before);
    // The loop means would land on the input: `--out X.csv` with X_mean.csv the input.
    let means_on_input = dir.join("dy019253.csv");
    std::fs::rename(&mat, dir.join("dy019253_mean.csv")).unwrap();
    let moved = dir.join("dy019253_mean.csv");
    let e = refused(&run(&["fourpoint", s(&moved), "--out", s(&means_on_input)]));
    assert!(e.contains("is the input"), "{e}");
    assert_eq!(std::fs::read(&moved).unwrap(), before);
    std::fs::rename(&moved, &mat).unwrap();
    let raw = d.join("dy").join("ASSA_dy018713_raw.csv");
    let meta = d.join("dy").join("ASSA_dy018713.json");
    if raw.exists() && meta.exists() {
        let raw_copy = dir.join("ASSA_dy018713_raw.csv");
        let meta_copy = dir.join("ASSA_dy018713.json");
        std::fs::copy(&raw, &raw_copy).unwrap();
        std::fs::copy(&meta, &meta_copy).unwrap();
        let m0 = std::fs::read(&meta_copy).unwrap();
        let e = refused(&run(&[
            "fourpoint",
            "--raw",
            s(&raw_copy),
            "--meta",
            s(&meta_copy),
            "--out",
            s(&meta_copy),
        ]));
        assert!(e.contains("is the input"), "{e}");
        assert_eq!(std::fs::read(&meta_copy).unwrap(), m0);
    }
    let e = refused(&run(&["fourpoint", s(&mat), "--out", "/dev/null"]));
    assert!(e.contains("device"), "{e}");
    assert!(!Path::new("/dev/null_mean.csv").exists());
    children_under_1gb();
}

/// On a full disk (a 96 KiB tmpfs), a failed `fourpoint --out` leaves the good results of
/// an earlier run, and a failed `simulate` the earlier run's outputs, exactly as they were,
/// and no temporary file behind. Needs root for the mount: skipped with a message if it
/// cannot mount.
#[test]
fn a_full_disk_leaves_the_previous_outputs_unchanged() {
    let dir = tmp("fulldisk");
    let Some((mat, _)) = synthetic_dy(&dir) else {
        return;
    };
    let mnt = dir.join("small");
    std::fs::create_dir_all(&mnt).unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=96k", "tmpfs"])
        .arg(&mnt)
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !mounted {
        eprintln!(
            "a_full_disk_leaves_the_previous_outputs_unchanged: skipped (cannot mount a tmpfs here)"
        );
        return;
    }
    let result = std::panic::catch_unwind(|| {
        // A good, small earlier output: one loop's file would not fit, so make one that does
        // from a run elsewhere, then fill the disk but for a little.
        let good = mnt.join("r.csv");
        let good_mean = mnt.join("r_mean.csv");
        std::fs::write(&good, "loop,point\n1,1\n").unwrap();
        std::fs::write(&good_mean, "point\n1\n").unwrap();
        let sim = mnt.join("sim");
        std::fs::create_dir_all(&sim).unwrap();
        for f in [
            "config.toml",
            "summary.json",
            "periods.csv",
            "timeseries.csv",
        ] {
            std::fs::write(sim.join(f), format!("old {f}\n")).unwrap();
        }
        // Fill the disk: the filler's write stops at the first byte that does not fit.
        let filler = mnt.join("filler");
        assert!(std::fs::write(&filler, vec![0u8; 1 << 20]).is_err());
        let out = run(&["fourpoint", s(&mat), "--out", s(&good)]);
        assert_ne!(out.status.code(), Some(0));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("No space") || err.contains("space"), "{err}");
        assert_eq!(std::fs::read_to_string(&good).unwrap(), "loop,point\n1,1\n");
        assert_eq!(std::fs::read_to_string(&good_mean).unwrap(), "point\n1\n");
        // A run too large for the free space is refused before it starts.
        let out = run(&["simulate", "--out", s(&sim), "--duration-s", "100"]);
        let e = refused(&out);
        assert!(e.contains("free in"), "{e}");
        // simulate on a disk with one 4 KiB page free: its estimate (1.5 kB) fits, its
        // files (a page each) do not; an earlier complete run's files stay.
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&filler)
            .unwrap();
        let len = f.metadata().unwrap().len();
        f.set_len(len - 4096).unwrap();
        drop(f);
        let out = run(&[
            "simulate",
            "--out",
            s(&sim),
            "--duration-s",
            "2",
            "--no-series",
            "--no-figures",
        ]);
        assert_ne!(out.status.code(), Some(0));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("space"), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        for f in [
            "config.toml",
            "summary.json",
            "periods.csv",
            "timeseries.csv",
        ] {
            assert_eq!(
                std::fs::read_to_string(sim.join(f)).unwrap(),
                format!("old {f}\n"),
                "{f}"
            );
        }
        let left: Vec<_> = std::fs::read_dir(&sim)
            .unwrap()
            .chain(std::fs::read_dir(&mnt).unwrap())
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("echolock-tmp"))
            .collect();
        assert!(left.is_empty(), "{left:?}");
    });
    let _ = std::process::Command::new("umount").arg(&mnt).status();
    if let Err(e) = result {
        std::panic::resume_unwind(e);
    }
    let _ = std::fs::remove_dir_all(&dir);
    children_under_1gb();
}

/// A run with no valid period says so and fails (exit code 2, no output), for every method,
/// instead of printing |P| = 0 ± 0: too short to hold one (refused before it starts), or
/// every period invalid (a signal that saturates the ADC at its peaks; refused at the end).
/// A four-point run whose readings were clipped is refused too (it gave |P| = 1.43 ± 0.0003
/// for a true 0.358).
#[test]
fn a_run_with_no_valid_period_says_so() {
    let dir = tmp("noperiod");
    let out_dir = dir.join("o");
    let short = dir.join("short-calibration.toml");
    std::fs::write(&short, "[calibration]\nduration_s = 20.0\n").unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&[], "last quarter of the run"),
        (&["--method", "four-point"], "no complete four-point set"),
        (&["--open-loop"], "one sawtooth period"),
    ];
    for (method, expect) in cases {
        let out = bin()
            .args([
                "simulate",
                "--json",
                "--no-figures",
                "--no-series",
                "--config",
            ])
            .arg(&short)
            .args(*method)
            .arg("--out")
            .arg(&out_dir)
            .args(["--duration-s", "0.1"])
            .output()
            .unwrap();
        let e = refused(&out);
        assert!(e.contains(expect), "{method:?}: {e}");
        assert!(e.contains("`[run] duration_s` = 0.1"), "{e}");
        assert!(out.stdout.is_empty(), "{method:?}");
        assert!(!out_dir.join("summary.json").exists());
    }
    // The peaks saturate the ADC: every period of the closed loop is invalid.
    let peaks = dir.join("peaks.toml");
    std::fs::write(
        &peaks,
        "[beam]\ndetector_current_a = 2.0e-9\n[calibration]\nduration_s = 20.0\n",
    )
    .unwrap();
    let out = bin()
        .args(["simulate", "--no-figures", "--no-series", "--config"])
        .arg(&peaks)
        .arg("--out")
        .arg(&out_dir)
        .args(["--duration-s", "5"])
        .output()
        .unwrap();
    let e = refused(&out);
    assert!(e.contains("no valid period"), "{e}");
    assert!(!e.contains("0.0000 ± 0.0000"), "{e}");
    assert!(!out_dir.join("summary.json").exists());
    let out = bin()
        .args([
            "simulate",
            "--method",
            "four-point",
            "--no-figures",
            "--config",
        ])
        .arg(&peaks)
        .arg("--out")
        .arg(&out_dir)
        .args(["--duration-s", "10"])
        .output()
        .unwrap();
    let e = refused(&out);
    assert!(e.contains("at the ADC's rails"), "{e}");
    assert!(e.contains("`[beam] detector_current_a` = 2e-9"), "{e}");
    // A mean signal above the ADC's full scale is refused before anything runs.
    let above = dir.join("above.toml");
    std::fs::write(&above, "[beam]\ndetector_current_a = 1e-6\n").unwrap();
    let e = refused(&run(&["config", "show", "--config", s(&above)]));
    assert!(e.contains("every sample would saturate"), "{e}");
    children_under_1gb();
}
