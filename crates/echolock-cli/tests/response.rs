//! Whole runs of `echolock response measure`, `echolock response fit` and
//! `echolock simulate --response`: outputs, recovery of traces this code did not make, and bad
//! input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{bin, json, run, tmp};

use serde_json::Value;
use std::path::{Path, PathBuf};

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// Measure on the Table I configuration, fit, and feed the response file to the spin-rotator.
#[test]
fn measure_fit_and_simulate_with_the_response_file() {
    let d = tmp("flow");
    let trace = d.join("trace.csv");
    let config = repo("configs/response-table1.toml");
    let m = json(&run(&[
        "response",
        "measure",
        "--config",
        config.to_str().unwrap(),
        "--cycles",
        "100",
        "--out",
        trace.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(m["samples"], 100_000);
    assert!((f(&m, "tangent_gain_v_per_a") + 11.66).abs() < 1e-5);
    let expected = &m["expected"];
    assert!((f(expected, "tau_s") - 6.328e-3).abs() < 1e-9);
    let text = std::fs::read_to_string(&trace).unwrap();
    assert!(text.starts_with("t_s,coil_a,detector_v\n"));
    assert_eq!(text.lines().count(), 100_001);
    let sidecar: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("trace.measure.json")).unwrap())
            .unwrap();
    assert_eq!(sidecar["expected"], m["expected"]);

    let out = d.join("fit");
    let v = json(&run(&[
        "response",
        "fit",
        "--trace",
        trace.to_str().unwrap(),
        "--frequency-hz",
        "10",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(v["method"], "joint");
    assert_eq!(v["format"], "echolock-response/1");
    assert_eq!(v["dc_gain_unit"], "V/A");
    for (key, truth) in [
        ("dc_gain", f(&m, "secant_gain_v_per_a")),
        ("f1_hz", f(expected, "f1_hz")),
        ("f2_hz", f(expected, "f2_hz")),
        ("tau_s", f(expected, "tau_s")),
    ] {
        let (x, e) = (f(&v, key), f(&v, &format!("{key}_err")));
        assert!(e > 0.0);
        assert!(((x - truth) / e).abs() < 4.0, "{key}: {x} ± {e} vs {truth}");
    }
    assert!(f(&v, "dc_gain") < 0.0);
    assert!(v["linearity"]["consistent"].as_bool().unwrap());
    assert!(f(&v["four_point_settling"], "settle_s") > 0.06);
    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("response.json")).unwrap()).unwrap();
    assert_eq!(written, v);
    let bode = std::fs::read_to_string(out.join("bode.csv")).unwrap();
    assert!(bode.starts_with("frequency_hz,harmonic,used,gain,gain_err,phase_rad"));
    assert_eq!(bode.lines().count(), 1 + 13); // odd harmonics 10 … 250 Hz
    for fig in ["bodeplot.png", "bodeplot.svg"] {
        assert!(out.join(fig).exists(), "{fig}");
    }
    let p = json(&run(&[
        "response",
        "fit",
        "--trace",
        trace.to_str().unwrap(),
        "--frequency-hz",
        "10",
        "--method",
        "paper",
        "--json",
    ]));
    assert_eq!(p["method"], "paper");
    assert_eq!(p["other_method"]["method"], "joint");

    // The spin-rotator with the fitted response reads |P| and δ as well as with the
    // configured one; with τ 10 ms too long its δ read-out moves by −2π·5 Hz·10 ms.
    let sim = |extra: &[&str]| {
        let o = d.join("sim");
        let mut args = vec![
            "simulate",
            "--config",
            config.to_str().unwrap(),
            "--duration-s",
            "20",
            "--no-figures",
            "--no-series",
            "--json",
            "--out",
            o.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        json(&run(&args))
    };
    let configured = sim(&[]);
    assert_eq!(configured["response"], "configured");
    let file = out.join("response.json");
    let fitted = sim(&["--response", file.to_str().unwrap()]);
    assert_eq!(fitted["response"]["source"], file.display().to_string());
    assert!((f(&fitted["response"], "tau_s") - f(&v, "tau_s")).abs() < 1e-8);
    let truth_p = f(&fitted, "true_polarisation");
    let truth_d = f(&fitted, "true_phase_rad");
    assert!((f(&fitted, "polarisation") - truth_p).abs() < 2e-3);
    assert!((f(&fitted, "phase_rad") - truth_d).abs() < 0.01);
    assert!((f(&fitted, "phase_rad") - f(&configured, "phase_rad")).abs() < 0.005);
    let mut wrong = v.clone();
    wrong["tau_s"] = serde_json::json!(f(&v, "tau_s") + 0.010);
    let wrong_file = d.join("wrong.json");
    std::fs::write(&wrong_file, wrong.to_string()).unwrap();
    let shifted = sim(&["--response", wrong_file.to_str().unwrap()]);
    let shift = f(&shifted, "phase_rad") - f(&fitted, "phase_rad");
    let expect = -core::f64::consts::TAU * 5.0 * 0.010;
    assert!((shift - expect).abs() < 0.02, "{shift} vs {expect}");
}

/// Traces from an independent generator (`tools/response_traces.py`, scipy, seed in the
/// script), for parameters unlike the paper's: recovered to 0.3 % (G, f1, f2) and to half a
/// sample plus 3σ (τ), because a sampled square wave locates its edges only to a sample.
#[test]
fn independent_traces_are_recovered() {
    for name in ["fast_positive", "slow_negative", "lr_coil"] {
        let truth: Value = serde_json::from_str(
            &std::fs::read_to_string(repo(&format!("tools/response_traces/{name}.json"))).unwrap(),
        )
        .unwrap();
        let trace = repo(&format!("tools/response_traces/{name}.csv"));
        let freq = f(&truth, "frequency_hz").to_string();
        let v = json(&run(&[
            "response",
            "fit",
            "--trace",
            trace.to_str().unwrap(),
            "--frequency-hz",
            &freq,
            "--json",
        ]));
        let half_sample = 0.5 / f(&truth, "sample_rate_hz");
        for key in ["dc_gain", "f1_hz", "f2_hz"] {
            let (x, t) = (f(&v, key), f(&truth, key));
            assert!((x / t - 1.0).abs() < 3e-3, "{name} {key}: {x} vs {t}");
        }
        let (tau, tau_err) = (f(&v, "tau_s"), f(&v, "tau_s_err"));
        let dt = tau - f(&truth, "tau_s");
        assert!(
            dt.abs() < half_sample + 3.0 * tau_err,
            "{name}: τ off by {dt} s (half a sample is {half_sample} s, σ {tau_err})"
        );
        assert!(v["linearity"]["consistent"].as_bool().unwrap(), "{name}");
        let unit = match truth["column"].as_str().unwrap() {
            "detector_v" => "V/A",
            "detector_a" => "A/A",
            _ => "detector unit per A",
        };
        assert_eq!(v["dc_gain_unit"], unit);
    }
}

fn write_trace(path: &Path, rows: usize, edit: impl Fn(usize, &mut [f64; 3])) {
    let mut s = String::from("t_s,coil_a,detector_v\n");
    for i in 0..rows {
        let high = (i % 100) < 50;
        let mut r = [
            i as f64 * 1e-3,
            if high { 0.1 } else { 0.0 },
            if high { 1.2 } else { 1.0 },
        ];
        edit(i, &mut r);
        s.push_str(&format!("{},{},{}\n", r[0], r[1], r[2]));
    }
    std::fs::write(path, s).unwrap();
}

/// Bad input: one line on stderr saying what is wrong, exit code 2, never a panic.
#[test]
fn bad_input_says_what_is_wrong_and_exits_2() {
    let d = tmp("bad");
    let p = |name: &str| d.join(name).to_str().unwrap().to_string();
    write_trace(&d.join("uneven.csv"), 1000, |i, r| {
        if i >= 500 {
            r[0] += 0.5e-3;
        }
    });
    write_trace(&d.join("short.csv"), 150, |_, _| {});
    write_trace(&d.join("good.csv"), 1000, |_, _| {});
    write_trace(&d.join("nan.csv"), 1000, |i, r| {
        if i == 123 {
            r[2] = f64::NAN;
        }
    });
    write_trace(&d.join("flat.csv"), 1000, |_, r| r[1] = 0.25);
    std::fs::write(d.join("noresp.json"), r#"{"f1_hz": 14.6, "f2_hz": 84.6}"#).unwrap();
    std::fs::write(
        d.join("negresp.json"),
        r#"{"tau_s": -0.01, "f1_hz": 14.6, "f2_hz": 84.6}"#,
    )
    .unwrap();
    let fit = |file: &str, freq: &str| {
        vec![
            "response".to_string(),
            "fit".into(),
            "--trace".into(),
            p(file),
            "--frequency-hz".into(),
            freq.into(),
        ]
    };
    let out = p("o");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (fit("uneven.csv", "10"), "not uniformly sampled"),
        (fit("short.csv", "10"), "at least two whole cycles"),
        (fit("good.csv", "7"), "does not match the trace"),
        (fit("good.csv", "20"), "does not match the trace"),
        (
            fit("nan.csv", "10"),
            "line 125: `detector_v` = NaN: every value must be a finite number",
        ),
        (fit("flat.csv", "10"), "`coil_a` never changes"),
        (fit("missing.csv", "10"), "cannot read"),
        (fit("good.csv", "-1"), "--frequency-hz = -1"),
        (
            [
                fit("good.csv", "10"),
                vec!["--method".into(), "best".into()],
            ]
            .concat(),
            "--method = best",
        ),
        (
            ["simulate", "--out", &out, "--response", &p("noresp.json")]
                .map(String::from)
                .to_vec(),
            "`tau_s`: missing",
        ),
        (
            ["simulate", "--out", &out, "--response", &p("negresp.json")]
                .map(String::from)
                .to_vec(),
            "`tau_s` = -0.01",
        ),
        (
            ["simulate", "--out", &out, "--response", &p("nothere.json")]
                .map(String::from)
                .to_vec(),
            "cannot read",
        ),
        (
            [
                "simulate",
                "--open-loop",
                "--out",
                &out,
                "--response",
                &p("noresp.json"),
            ]
            .map(String::from)
            .to_vec(),
            "only used by the closed loop",
        ),
        (
            [
                "response",
                "measure",
                "--operating-point-a",
                "0.3",
                "--out",
                &p("t.csv"),
            ]
            .map(String::from)
            .to_vec(),
            "`[response] operating_point_a` = 0.3",
        ),
        (
            [
                "response",
                "measure",
                "--frequency-hz",
                "3",
                "--out",
                &p("t.csv"),
            ]
            .map(String::from)
            .to_vec(),
            "`[response] frequency_hz` = 3",
        ),
        (
            ["response", "measure", "--cycles", "1", "--out", &p("t.csv")]
                .map(String::from)
                .to_vec(),
            "`[response] cycles` = 1",
        ),
    ];
    for (args, fragment) in cases {
        let o = bin().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(fragment), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}
