//! Whole runs of the `echolock` binary: outputs, reproducibility, and bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{json, run, tmp};

use std::path::{Path, PathBuf};

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn simulate_writes_summary_series_and_figures() {
    let d = tmp("sim");
    let out = d.join("out");
    let o = run(&[
        "simulate",
        "--duration-s",
        "20",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let v = json(&o);
    for key in [
        "perfect_amplitude_a",
        "final_amplitude_a",
        "lock_time_s",
        "amplitude_jitter",
        "polarisation",
        "polarisation_std",
        "phase_rad",
        "phase_std_rad",
        "true_polarisation",
        "true_phase_rad",
        "samples",
        "sim_seconds",
        "wall_seconds",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert_eq!(v["samples"], 20_000);
    assert!((v["true_polarisation"].as_f64().unwrap() - 0.3582).abs() < 1e-12);
    let a0 = v["perfect_amplitude_a"].as_f64().unwrap();
    assert!((a0 - 0.7353).abs() < 1e-3);
    assert!(v["lock_time_s"].as_f64().unwrap() < 10.0);
    for f in [
        "summary.json",
        "timeseries.csv",
        "periods.csv",
        "config.toml",
        "imperfectresponse.png",
        "imperfectresponse.svg",
        "polandphasereal.png",
        "inputoutputreal.svg",
    ] {
        assert!(out.join(f).exists(), "missing {f}");
    }
    let series = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    assert!(series.starts_with("t_s,coil_a,detector_a,"));
    assert_eq!(series.lines().count(), 20_001);
}

#[test]
fn same_seed_same_run_bit_for_bit() {
    let d = tmp("seed");
    let run_to = |name: &str, seed: &str| {
        let out = d.join(name);
        let o = run(&[
            "simulate",
            "--duration-s",
            "6",
            "--seed",
            seed,
            "--no-figures",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success());
        std::fs::read(out.join("timeseries.csv")).unwrap()
    };
    let a = run_to("a", "11");
    let b = run_to("b", "11");
    let c = run_to("c", "12");
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn open_loop_run() {
    let d = tmp("open");
    let out = d.join("o");
    let o = run(&[
        "simulate",
        "--open-loop",
        "--amplitude-a",
        "0.6",
        "--duration-s",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let v = json(&o);
    assert_eq!(v["method"], "open-loop");
    assert_eq!(v["amplitude_a"], 0.6);
    assert!(out.join("figure3.png").exists() && out.join("figure3.svg").exists());
    let header = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    assert!(header.starts_with("t_s,coil_a,detector_a"));
}

#[test]
fn harmonics_zero_crossing_near_perfect_amplitude() {
    let d = tmp("harm");
    let o = run(&[
        "harmonics",
        "--points",
        "31",
        "--json",
        "--out",
        d.to_str().unwrap(),
    ]);
    let v = json(&o);
    let a0 = v["perfect_amplitude_a"].as_f64().unwrap();
    let z = v["zero_crossing_2f_a"].as_f64().unwrap();
    // The 2f zero sits at a0 less the Gaussian envelope's shift, −1.556e-4 (the instrument's
    // dynamics add < 1e-6: `echolock-runs` open_loop tests); the README's −0.0155 %.
    assert!((-1.6e-4..-1.5e-4).contains(&(z / a0 - 1.0)), "{z} vs {a0}");
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 31);
    for k in ["amplitude_a", "h1", "h2", "h3"] {
        assert!(rows[0].get(k).is_some());
    }
    assert!(d.join("perfectampcomponents.png").exists());
    assert!(d.join("harmonics.csv").exists());
}

#[test]
fn config_show_prints_a_loadable_configuration() {
    let d = tmp("show");
    for preset in ["paper", "cambridge-2021"] {
        let o = run(&["config", "show", "--preset", preset]);
        assert!(o.status.success());
        let text = String::from_utf8(o.stdout).unwrap();
        assert!(text.contains("[beam]") && text.contains("energy_mev"));
        let p = write(&d, "resolved.toml", &text);
        let again = run(&["config", "show", "--config", p.to_str().unwrap()]);
        assert_eq!(String::from_utf8(again.stdout).unwrap(), text);
    }
}

/// Bad input: one line on stderr naming the key, exit code 2, never a panic.
#[test]
fn bad_input_names_the_key_and_exits_2() {
    let d = tmp("bad");
    let cases = [
        ("[beam]\nenergy_mev = -3.0\n", "[beam] energy_mev"),
        ("[run]\nsample_rate_hz = 0.0\n", "[run] sample_rate_hz"),
        ("[run]\nsample_rate_hz = -5.0\n", "[run] sample_rate_hz"),
        (
            "[controller]\nsawtooth_frequency_hz = 150.0\n",
            "[controller] sawtooth_frequency_hz",
        ),
        ("[beam]\nenergy = 8.0\n", "[beam] energy"),
        ("[beam]\nenergy_mev = \"eight\"\n", "[beam] energy_mev"),
        (
            "[noise]\ncount_rate_per_s = true\n",
            "[noise] count_rate_per_s",
        ),
        (
            "[controller]\ncentre_offset_rel = 1.5\n",
            "[controller] centre_offset_rel",
        ),
    ];
    for (i, (text, key)) in cases.iter().enumerate() {
        let p = write(&d, &format!("bad{i}.toml"), text);
        for sub in [
            &["simulate", "--no-figures"][..],
            &["harmonics"][..],
            &["config", "show"][..],
        ] {
            let mut args: Vec<&str> = sub.to_vec();
            let out_dir = d.join(format!("o{i}"));
            if sub[0] == "simulate" {
                args.extend(["--out", out_dir.to_str().unwrap()]);
            }
            args.extend(["--config", p.to_str().unwrap()]);
            let o = run(&args);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{text} {sub:?}: {err}");
            assert!(err.contains(key), "{text}: {err}");
            assert_eq!(err.trim_end().lines().count(), 1, "{err}");
            assert!(!err.contains("panicked"), "{err}");
        }
    }
    // Flags.
    for args in [
        &["simulate", "--duration-s", "-1"][..],
        &["simulate", "--open-loop", "--amplitude-a", "0"][..],
        &["simulate", "--open-loop", "--amplitude-a", "abc"][..],
        &["harmonics", "--points", "1"][..],
        &["config", "show", "--preset", "nope"][..],
    ] {
        let mut a: Vec<&str> = args.to_vec();
        let out_dir = d.join("flags");
        if args[0] == "simulate" {
            a.extend(["--out", out_dir.to_str().unwrap()]);
        }
        let o = run(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let o = run(&["simulate", "--config", "/nonexistent/x.toml"]);
    assert_eq!(o.status.code(), Some(2));
}

/// `echolock figures`: every figure the paper's data can make plus the new ones, as PNG and
/// SVG, each listed in the index with a caption; the captions carry the measured numbers.
#[test]
fn figures_writes_every_figure_and_an_index() {
    let d = tmp("figures");
    let out = d.join("figs");
    let o = run(&["figures", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let index = std::fs::read_to_string(out.join("index.md")).unwrap();
    for stem in [
        "figure3",
        "perfectampcomponents",
        "bodeplot",
        "imperfectresponse",
        "inputoutputreal",
        "polandphasereal",
        "changepol",
        "FourPoint",
        "lockvsphase",
        "precision",
    ] {
        for ext in ["png", "svg"] {
            let p = out.join(format!("{stem}.{ext}"));
            let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            assert!(
                bytes.len() > 5_000,
                "{} is {} bytes",
                p.display(),
                bytes.len()
            );
            if ext == "png" {
                assert_eq!(&bytes[1..4], b"PNG", "{}", p.display());
            } else {
                assert!(String::from_utf8_lossy(&bytes).contains("<svg"));
            }
        }
        assert!(
            index.contains(&format!("[{stem}]({stem}.png)")),
            "{stem} not in the index"
        );
    }
    // The Bode fit reproduces Table I within its uncertainties' reach.
    let line = index.lines().find(|l| l.contains("[bodeplot]")).unwrap();
    let value = |name: &str| -> (f64, f64) {
        let rest = line.split(&format!("{name} = ")).nth(1).unwrap_or("");
        let mut it = rest.split_whitespace();
        let v = it.next().and_then(|x| x.parse().ok());
        let sigma = it.nth(1).and_then(|x| x.trim_end_matches(',').parse().ok());
        match (v, sigma) {
            (Some(v), Some(s)) => (v, s),
            _ => panic!("no {name} = value ± σ in {line}"),
        }
    };
    for (name, table1) in [("f1", 14.61), ("τ", 6.328)] {
        let (v, s) = value(name);
        assert!(
            (v - table1).abs() < 3.0 * s,
            "{name} = {v} ± {s} against {table1}: {line}"
        );
    }
    // The phase-referenced detector locks for every sample phase.
    let line = index.lines().find(|l| l.contains("[lockvsphase]")).unwrap();
    assert!(
        line.contains("from 0.3 a0 for 32 and from 1.3 a0 for 32 of 32"),
        "{line}"
    );
}
