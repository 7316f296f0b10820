//! `echolock isf` (issue 15): whole runs of the binary on the shared Cambridge ISF files
//! (skipped with a message when `../shared` is absent; failing then if
//! `ECHOLOCK_REQUIRE_FACILITY_DATA=1`), and on synthetic processed ISF files written here,
//! for the options and every kind of bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{facility_data, json, run, s, tmp};

use std::path::{Path, PathBuf};

fn data(test: &str) -> Option<PathBuf> {
    facility_data(test).map(|d| d.join("isf"))
}

fn golden() -> serde_json::Value {
    serde_json::from_str(include_str!(
        "../../echolock-facility/tests/golden/isf_reference.json"
    ))
    .unwrap()
}

fn mat_files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mat"))
        .map(|p| p.to_str().unwrap().to_string())
        .collect();
    v.sort();
    v
}

/// A minimal MATLAB v5 writer (little-endian, uncompressed): doubles and one struct.
mod mat {
    fn element(kind: u32, data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend(kind.to_le_bytes());
        out.extend((data.len() as u32).to_le_bytes());
        out.extend(data);
        while out.len() % 8 != 0 {
            out.push(0);
        }
        out
    }

    fn header(class: u32, dims: &[u32], name: &str) -> Vec<u8> {
        let mut flags = class.to_le_bytes().to_vec();
        flags.extend(0u32.to_le_bytes());
        let d: Vec<u8> = dims.iter().flat_map(|x| x.to_le_bytes()).collect();
        let mut out = element(6, &flags);
        out.extend(element(5, &d));
        out.extend(element(1, name.as_bytes()));
        out
    }

    pub fn doubles(name: &str, values: &[f64]) -> Vec<u8> {
        let mut body = header(6, &[1, values.len() as u32], name);
        let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        body.extend(element(9, &data));
        element(14, &body)
    }

    pub fn structure(name: &str, fields: &[(&str, Vec<u8>)]) -> Vec<u8> {
        let mut body = header(2, &[1, 1], name);
        let flen = fields.iter().map(|f| f.0.len()).max().unwrap_or(0) + 1;
        body.extend(element(5, &(flen as u32).to_le_bytes()));
        let mut names = Vec::new();
        for (f, _) in fields {
            let mut b = f.as_bytes().to_vec();
            b.resize(flen, 0);
            names.extend(b);
        }
        body.extend(element(1, &names));
        for (_, v) in fields {
            body.extend(v);
        }
        element(14, &body)
    }

    pub fn file(vars: &[Vec<u8>]) -> Vec<u8> {
        let mut out = vec![b' '; 116];
        out[..20].copy_from_slice(b"MATLAB 5.0 MAT-file,");
        out.extend([0u8; 8]);
        out.extend([0x00, 0x01]);
        out.extend(b"IM");
        for v in vars {
            out.extend(v);
        }
        out
    }
}

/// A processed ISF file: `data.{dK, xdata, ydata, cutoff}`, y = a·exp(−αt) + c with a
/// deterministic ±0.003 wiggle.
fn processed(
    dir: &Path,
    name: &str,
    dk: f64,
    alpha: f64,
    n: usize,
    edit: impl Fn(&mut Vec<f64>),
) -> PathBuf {
    let x: Vec<f64> = (0..n)
        .map(|k| {
            if k == 0 {
                0.0
            } else {
                0.6 * 1.12f64.powi(k as i32)
            }
        })
        .collect();
    let mut y: Vec<f64> = x
        .iter()
        .enumerate()
        .map(|(k, &t)| 0.3 * (-alpha * t).exp() + 0.2 + 0.003 * ((k * 7 % 5) as f64 / 2.0 - 1.0))
        .collect();
    edit(&mut y);
    let data = mat::structure(
        "data",
        &[
            ("dK", mat::doubles("", &[dk])),
            ("xdata", mat::doubles("", &x)),
            ("ydata", mat::doubles("", &y)),
            ("cutoff", mat::doubles("", &[1.0])),
        ],
    );
    let p = dir.join(name);
    std::fs::write(&p, mat::file(&[data])).unwrap();
    p
}

/// Acceptance through the command line: the 14 raw Ir(111) files give scipy's α and
/// half-widths and the Chudley–Elliott τ and D; `--out` writes the JSON, the CSVs and the
/// figures; `--arrhenius-dk` with one temperature says so plainly and does not fail.
#[test]
fn isf_on_the_ir111_series() {
    let Some(dir) = data("isf_on_the_ir111_series") else {
        return;
    };
    let files = mat_files(&dir.join("ir111_125K"));
    assert_eq!(files.len(), 14);
    let out = tmp("ir111");
    let mut args = vec!["isf", "--json", "--arrhenius-dk", "1.1", "--out", s(&out)];
    args.extend(files.iter().map(String::as_str));
    let r = run(&args);
    let v = json(&r);
    let g = golden();
    let fits = v["fits"].as_array().unwrap();
    assert_eq!(fits.len(), 14);
    for (f, e) in fits.iter().zip(g["raw"].as_array().unwrap()) {
        assert_eq!(f["file"], e["file"]);
        assert_eq!(f["temperature_k"], 125.0);
        assert_eq!(f["dk_per_angstrom"], e["dk_per_angstrom"]);
        let u = &e["unweighted"];
        let rel = |k: &str| {
            (f[k].as_f64().unwrap() - u[k].as_f64().unwrap()).abs() / u[k].as_f64().unwrap()
        };
        assert!(
            rel("alpha_per_ps") <= 1e-4 && rel("alpha_err_per_ps") <= 1e-3,
            "{f}"
        );
        assert_eq!(f["points"], 61);
        assert_eq!(f["at_bound"], serde_json::json!([]));
        for k in ["a", "a_err", "c", "c_err", "r_squared"] {
            assert!(f[k].is_number(), "{k}");
        }
    }
    let ce = &v["chudley_elliott"][0];
    let gc = &g["chudley_elliott_125k"];
    for k in [
        "tau_ps",
        "tau_err_ps",
        "diffusion_m2_per_s",
        "diffusion_err_m2_per_s",
    ] {
        let (a, b) = (ce[k].as_f64().unwrap(), gc[k].as_f64().unwrap());
        assert!((a - b).abs() <= 1e-4 * b.abs(), "{k}: {a} against {b}");
    }
    assert_eq!(ce["lattice"], "hexagonal");
    assert_eq!(ce["temperature_k"], 125.0);
    assert_eq!(ce["files"].as_array().unwrap().len(), 14);
    let a = &v["arrhenius"][0];
    assert!(a["activation_energy_mev"].is_null());
    assert!(
        a["note"]
            .as_str()
            .unwrap()
            .contains("two or more temperatures")
    );
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(
        stderr.contains("note: --arrhenius-dk 1.1: not fitted"),
        "{stderr}"
    );
    for f in [
        "isf.json",
        "isf_fits.csv",
        "isf_points.csv",
        "isf_fits_1.png",
        "isf_fits_3.svg",
        "isf_rates.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let csv = std::fs::read_to_string(out.join("isf_fits.csv")).unwrap();
    assert!(csv.starts_with("file,dk_per_angstrom,temperature_k,points,a,a_err,alpha_per_ps,alpha_err_per_ps,c,c_err,r_squared,at_bound,dof\n"));
    assert_eq!(csv.lines().count(), 15);
    // No partial scratch folder is left behind.
    assert!(
        std::fs::read_dir(&out).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with('.'))
    );
}

/// The CSV export (raw readings + sidecar) gives the same ISF and fit as the `.mat`.
#[test]
fn isf_reads_the_csv_export_like_the_mat() {
    let Some(dir) = data("isf_reads_the_csv_export_like_the_mat") else {
        return;
    };
    let root = dir.parent().unwrap();
    let csv = root.join("dy").join("ASSA_dy019253_raw.csv");
    let mat = root.join("mat").join("dy019253.mat");
    let v = json(&run(&["isf", "--json", s(&csv), s(&mat)]));
    let (a, b) = (&v["fits"][0], &v["fits"][1]);
    assert_eq!(a["dk_per_angstrom"], b["dk_per_angstrom"]);
    assert_eq!(a["temperature_k"], 900.0);
    assert_eq!(b["temperature_k"], 900.0);
    for k in ["alpha_per_ps", "alpha_err_per_ps", "a", "c"] {
        let (x, y) = (a[k].as_f64().unwrap(), b[k].as_f64().unwrap());
        assert!((x - y).abs() <= 1e-10 * y.abs(), "{k}: {x} against {y}");
    }
    // The sidecar names the pair too.
    let json_side = root.join("dy").join("ASSA_dy019253.json");
    let v2 = json(&run(&["isf", "--json", s(&json_side)]));
    assert_eq!(v2["fits"][0]["alpha_per_ps"], a["alpha_per_ps"]);
}

/// The GrNi files store no temperature: fitted above their cutoff, not grouped (a note says
/// so); with `--assume-temperature-k` they form one group and get a jump-model fit.
#[test]
fn isf_on_the_grni_files() {
    let Some(dir) = data("isf_on_the_grni_files") else {
        return;
    };
    let files = mat_files(&dir.join("grni"));
    let mut args = vec!["isf", "--json"];
    args.extend(files.iter().map(String::as_str));
    let r = run(&args);
    let v = json(&r);
    let g = golden();
    for (f, e) in v["fits"]
        .as_array()
        .unwrap()
        .iter()
        .zip(g["processed"].as_array().unwrap())
    {
        assert!(f["temperature_k"].is_null());
        let (a, b) = (
            f["alpha_per_ps"].as_f64().unwrap(),
            e["unweighted"]["alpha_per_ps"].as_f64().unwrap(),
        );
        assert!((a - b).abs() <= 1e-4 * b, "{}", f["file"]);
        assert_eq!(f["points"], e["unweighted"]["points"]);
    }
    assert_eq!(v["chudley_elliott"], serde_json::json!([]));
    assert!(String::from_utf8_lossy(&r.stderr).contains("store no sample temperature"));
    args.extend(["--assume-temperature-k", "100"]);
    let v = json(&run(&args));
    assert_eq!(v["chudley_elliott"][0]["temperature_k"], 100.0);
    assert_eq!(v["fits"][0]["temperature_assumed"], true);
}

/// Options on synthetic files: models, fixed parameters, bounds (a parameter on a bound is
/// listed with a null error), weights, the jump model on two assumed-temperature files.
#[test]
fn isf_options_on_synthetic_files() {
    let d = tmp("options");
    let f1 = processed(&d, "s1.mat", 0.5, 0.02, 40, |_| {});
    let f2 = processed(&d, "s2.mat", 1.0, 0.05, 40, |_| {});
    let v = json(&run(&[
        "isf",
        "--json",
        s(&f1),
        s(&f2),
        "--assume-temperature-k",
        "150",
    ]));
    let a = v["fits"][0]["alpha_per_ps"].as_f64().unwrap();
    assert!((a - 0.02).abs() < 2e-3, "{a}");
    assert_eq!(
        v["chudley_elliott"][0]["files"].as_array().unwrap().len(),
        2
    );
    // c held at 0.1 (fixed, not on a bound); c's upper bound at 0.15 (on it).
    let v = json(&run(&["isf", "--json", s(&f1), "--fix", "c=0.1"]));
    assert_eq!(v["fits"][0]["c"], 0.1);
    assert_eq!(v["fits"][0]["fixed"], serde_json::json!(["c"]));
    assert!(v["fits"][0]["c_err"].is_null());
    let v = json(&run(&["isf", "--json", s(&f1), "--upper", "c=0.15"]));
    assert_eq!(v["fits"][0]["c"], 0.15);
    assert_eq!(v["fits"][0]["at_bound"], serde_json::json!(["c"]));
    assert!(v["fits"][0]["c_err"].is_null() && v["fits"][0]["alpha_err_per_ps"].is_number());
    assert_eq!(
        v["fits"][0]["dof"],
        v["fits"][0]["points"].as_u64().unwrap() - 2
    );
    // Two processes: a fast one added to the slow decay.
    let f3 = processed(&d, "s3.mat", 1.0, 0.02, 40, |y| {
        for (k, v) in y.iter_mut().enumerate().skip(1) {
            *v += 0.2 * (-0.3 * 0.6 * 1.12f64.powi(k as i32)).exp();
        }
    });
    let v = json(&run(&["isf", "--json", s(&f3), "--model", "two-exp"]));
    let f = &v["fits"][0];
    assert_eq!(f["model"], "two-exp");
    assert!(
        (f["alpha1_per_ps"].as_f64().unwrap() - 0.3).abs() < 0.05,
        "{f}"
    );
    assert!(
        (f["alpha2_per_ps"].as_f64().unwrap() - 0.02).abs() < 0.005,
        "{f}"
    );
    assert!(f["alpha2_err_per_ps"].is_number());
    let v = json(&run(&["isf", "--json", s(&f1), "--model", "gaussian"]));
    assert_eq!(v["fits"][0]["model"], "gaussian");
    // Processed files have no uncertainties to weight by.
    let r = run(&["isf", s(&f1), "--weights", "sigma"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("no uncertainties of P"));
    // The text summary.
    let r = run(&["isf", s(&f1)]);
    assert!(r.status.success());
    assert!(String::from_utf8_lossy(&r.stdout).contains("s1.mat: ΔK = +0.5000"));
}

/// Bad input: one clear line per file naming it; exit code 1 with the others' results when
/// some files are good, 2 when none is; bad options are refused with code 2.
#[test]
fn isf_bad_input() {
    let d = tmp("bad");
    let good = processed(&d, "good.mat", 0.5, 0.02, 40, |_| {});
    let nan = processed(&d, "nan.mat", 0.5, 0.02, 40, |y| y[10] = f64::NAN);
    let short = processed(&d, "short.mat", 0.5, 0.02, 4, |_| {});
    let novar = d.join("novar.mat");
    std::fs::write(&novar, mat::file(&[mat::doubles("x", &[1.0, 2.0])])).unwrap();
    let garbage = d.join("garbage.mat");
    std::fs::write(&garbage, b"not a mat file").unwrap();
    let missing = d.join("missing.mat");
    let txt = d.join("notes.txt");
    std::fs::write(&txt, "hello").unwrap();

    let r = run(&[
        "isf",
        "--json",
        s(&good),
        s(&nan),
        s(&short),
        s(&novar),
        s(&garbage),
        s(&missing),
        s(&txt),
    ]);
    assert_eq!(r.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(v["fits"].as_array().unwrap().len(), 1);
    assert_eq!(v["failed_files"], 6);
    let err = String::from_utf8_lossy(&r.stderr);
    let lines: Vec<&str> = err.lines().collect();
    let has = |file: &str, what: &str| {
        assert!(
            lines.iter().any(|l| l.contains(file) && l.contains(what)),
            "{file}: {what}\n{err}"
        )
    };
    has("nan.mat", "point 11 (t = ");
    has("nan.mat", "P = NaN: must be finite");
    has(
        "short.mat",
        "points fitted: 3 free parameters need at least 4",
    );
    has("novar.mat", "no variable `meas` (a raw dy file) or `data`");
    has("garbage.mat", "not a MATLAB v5 file");
    has("missing.mat", "missing.mat");
    has("notes.txt", "not an ISF file");
    assert!(err.contains("6 of 7 files could not be analysed"), "{err}");
    // One temperature group of one file: said plainly, not a failure.
    let r = run(&["isf", s(&good), "--assume-temperature-k", "120"]);
    assert!(r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("needs at least 2 files"));
    // Nothing analysable: exit 2.
    let r = run(&["isf", s(&nan), s(&novar)]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("none of the 2 file(s) could be analysed"));
    // Bad options.
    for (args, what) in [
        (vec!["--model", "cubic"], "--model \"cubic\""),
        (vec!["--fix", "beta=1"], "the exp model has a, alpha, c"),
        (vec!["--fix", "c"], "expected NAME=VALUE"),
        (vec!["--lower", "alpha=0.6"], "not below the upper bound"),
        (vec!["--weights", "sqrt"], "--weights \"sqrt\""),
        (vec!["--lattice", "kagome"], "hexagonal or square"),
        (
            vec!["--jump-length-angstrom", "-1"],
            "must be finite and > 0",
        ),
    ] {
        let mut a = vec!["isf", s(&good)];
        a.extend(args);
        let r = run(&a);
        assert_eq!(r.status.code(), Some(2), "{a:?}");
        let e = String::from_utf8_lossy(&r.stderr);
        assert!(e.contains(what) && e.lines().count() == 1, "{a:?}: {e}");
    }
}
