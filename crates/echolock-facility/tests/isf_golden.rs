//! Issue 15 acceptance: the ISF fits, the Chudley–Elliott fit and the Arrhenius step
//! against an independent scipy implementation, `tools/isf_reference.py`, whose output is
//! committed in `tests/golden/isf_reference.json` (regenerate it with the command in the
//! script's header). The raw Ir(111) files and the processed GrNi files are read from
//! `../shared/data/cambridge/isf/` (GPL-3.0, read in place): without that folder the data
//! tests skip with a message, and fail if `ECHOLOCK_REQUIRE_FACILITY_DATA=1`.
//!
//! Tolerances (issue 15): α to 1e-4 relative, its 68 % half-width to 1e-3, τ and D of the
//! jump model and the Arrhenius values to 1e-4. The scipy side reduces the raw readings
//! itself (numpy least squares per set) and fits with `least_squares(method="trf")` at
//! ftol = xtol = gtol = 1e-15, polished with "lm" on the free parameters.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_analysis::isf::series::{ScanFit, SeriesOptions, analyse_series, fit_scan};
use echolock_analysis::isf::student_t::t_quantile;
use echolock_analysis::isf::{ArrheniusPoint, IsfFitOptions, IsfModel, Weighting, fit_arrhenius};
use echolock_facility::isf_files::read_isf;
use echolock_testdata as facility_data;
use serde_json::Value;
use std::path::PathBuf;

fn golden() -> Value {
    let text = include_str!("golden/isf_reference.json");
    serde_json::from_str(text).unwrap()
}

fn data(test: &str) -> Option<PathBuf> {
    match facility_data::locate(env!("CARGO_MANIFEST_DIR")) {
        Ok(Some(d)) => Some(d.join("isf")),
        Ok(None) => {
            eprintln!(
                "{}",
                facility_data::skip_message(test, env!("CARGO_MANIFEST_DIR"))
            );
            None
        }
        Err(e) => panic!("{e}"),
    }
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// Compare one fit with a golden entry; returns the relative differences of α and its
/// half-width.
fn compare(file: &str, fit: &ScanFit, g: &Value) -> (f64, f64) {
    let f = &fit.fit;
    assert_eq!(f.points as u64, g["points"].as_u64().unwrap(), "{file}");
    let at_bound: Vec<&str> = g["at_bound"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(f.at_bound(), at_bound, "{file}");
    let alpha = f.get("alpha").unwrap();
    let ra = rel(alpha.value, g["alpha_per_ps"].as_f64().unwrap());
    let re = rel(
        alpha.half_width.unwrap(),
        g["alpha_err_per_ps"].as_f64().unwrap(),
    );
    assert!(
        ra <= 1e-4,
        "{file}: α {} against {}",
        alpha.value,
        g["alpha_per_ps"]
    );
    assert!(
        re <= 1e-3,
        "{file}: α half-width {:?} against {}",
        alpha.half_width,
        g["alpha_err_per_ps"]
    );
    for (name, key) in [("a", "a"), ("c", "c")] {
        let p = f.get(name).unwrap();
        assert!(
            rel(p.value, g[key].as_f64().unwrap()) <= 1e-4,
            "{file}: {name}"
        );
        let e = g[format!("{key}_err")].as_f64().unwrap();
        assert!(rel(p.half_width.unwrap(), e) <= 1e-3, "{file}: {name}_err");
    }
    if f.weighting == Weighting::None {
        assert!(
            (f.r_squared - g["r_squared"].as_f64().unwrap()).abs() <= 1e-6,
            "{file}: R²"
        );
    }
    // KKT: the free parameters' gradient cosines vanish at the optimum.
    assert!(
        f.gradient_cosine <= 1e-9,
        "{file}: gradient cosine {}",
        f.gradient_cosine
    );
    (ra, re)
}

fn fits_of(dir: &std::path::Path, golden: &[Value], options: &SeriesOptions) -> Vec<ScanFit> {
    golden
        .iter()
        .map(|e| {
            let name = e["file"].as_str().unwrap();
            let d = read_isf(&dir.join(name)).unwrap();
            assert_eq!(d.dk_per_angstrom, e["dk_per_angstrom"].as_f64().unwrap());
            fit_scan(&d, options).unwrap()
        })
        .collect()
}

#[test]
fn raw_ir111_fits_match_scipy() {
    let Some(dir) = data("raw_ir111_fits_match_scipy") else {
        return;
    };
    let g = golden();
    let raw = g["raw"].as_array().unwrap();
    assert_eq!(raw.len(), 14);
    let dir = dir.join("ir111_125K");
    let mut worst = (0.0f64, 0.0f64);
    for (weighting, key) in [
        (Weighting::None, "unweighted"),
        (Weighting::Sigma, "weighted"),
    ] {
        let mut fit = IsfFitOptions::new(IsfModel::Exp);
        fit.weighting = weighting;
        let options = SeriesOptions::new(fit);
        let fits = fits_of(&dir, raw, &options);
        for (f, e) in fits.iter().zip(raw) {
            assert_eq!(f.temperature_k, Some(e["temperature_k"].as_f64().unwrap()));
            let (a, b) = compare(e["file"].as_str().unwrap(), f, &e[key]);
            worst = (worst.0.max(a), worst.1.max(b));
        }
    }
    eprintln!(
        "Ir(111) 125 K, 14 files, unweighted and weighted: worst relative difference from scipy: α {:.1e}, α half-width {:.1e}",
        worst.0, worst.1
    );
    // The README's "agreeing with scipy to 1e-7" (measured 7.9e-8 and 2.0e-8): both sides are
    // deterministic (fixed files, the golden file fixed), so this is what the two optimisers'
    // stopping points leave, not a statistic; 1e-4 and 1e-3 per file are the acceptance.
    assert!(worst.0 <= 1e-7 && worst.1 <= 1e-7, "{worst:?}");
}

#[test]
fn the_counting_uncertainty_of_p_matches_scipy() {
    let Some(dir) = data("the_counting_uncertainty_of_p_matches_scipy") else {
        return;
    };
    let g = golden();
    for e in g["raw"].as_array().unwrap() {
        let d = read_isf(&dir.join("ir111_125K").join(e["file"].as_str().unwrap())).unwrap();
        let s = d.sigma_counts.as_ref().unwrap();
        for (k, v) in e["pmag_err_first"].as_array().unwrap().iter().enumerate() {
            assert!(
                rel(s[k], v.as_f64().unwrap()) < 1e-9,
                "{}: point {}",
                e["file"],
                k + 1
            );
        }
        // Two loops: a scatter estimate at every point.
        assert!(
            d.sigma_scatter
                .as_ref()
                .unwrap()
                .iter()
                .all(|v| v.is_finite())
        );
    }
}

#[test]
fn processed_grni_fits_match_scipy() {
    let Some(dir) = data("processed_grni_fits_match_scipy") else {
        return;
    };
    let g = golden();
    let processed = g["processed"].as_array().unwrap();
    assert_eq!(processed.len(), 15);
    let options = SeriesOptions::new(IsfFitOptions::new(IsfModel::Exp));
    let fits = fits_of(&dir.join("grni"), processed, &options);
    let mut worst = (0.0f64, 0.0f64);
    for (f, e) in fits.iter().zip(processed) {
        assert_eq!(f.temperature_k, None, "GrNi files store no temperature");
        let (a, b) = compare(e["file"].as_str().unwrap(), f, &e["unweighted"]);
        worst = (worst.0.max(a), worst.1.max(b));
    }
    // Without temperatures the series forms no group.
    let s = analyse_series(&fits, &options);
    assert!(s.groups.is_empty() && s.without_temperature.len() == 15);
    eprintln!(
        "GrNi, 15 files above their cutoff: worst relative difference from scipy: α {:.1e}, α half-width {:.1e}",
        worst.0, worst.1
    );
    // The README's 1e-7 (measured 3.0e-8 and 2.6e-8), as for the raw files.
    assert!(worst.0 <= 1e-7 && worst.1 <= 1e-7, "{worst:?}");
}

#[test]
fn chudley_elliott_of_the_125k_series_matches_scipy() {
    let Some(dir) = data("chudley_elliott_of_the_125k_series_matches_scipy") else {
        return;
    };
    let g = golden();
    let raw = g["raw"].as_array().unwrap();
    let mut options = SeriesOptions::new(IsfFitOptions::new(IsfModel::Exp));
    options.arrhenius_dk_per_angstrom = vec![1.1];
    let fits = fits_of(&dir.join("ir111_125K"), raw, &options);
    let s = analyse_series(&fits, &options);
    assert_eq!(s.groups.len(), 1);
    assert_eq!(s.groups[0].temperature_k, 125.0);
    let ce = s.jump[0].result.as_ref().unwrap();
    let gc = &g["chudley_elliott_125k"];
    assert_eq!(ce.points as u64, gc["files"].as_u64().unwrap());
    let d = [
        ("tau_ps", ce.tau_ps),
        ("tau_err_ps", ce.tau_err_ps),
        ("diffusion_m2_per_s", ce.diffusion_m2_per_s),
        ("diffusion_err_m2_per_s", ce.diffusion_err_m2_per_s),
        ("published_tau_ps", ce.published_tau_ps),
    ];
    for (key, v) in d {
        let r = rel(v, gc[key].as_f64().unwrap());
        eprintln!(
            "Chudley–Elliott 125 K {key}: {v:.6e} (scipy {}, relative difference {r:.1e})",
            gc[key]
        );
        // 1e-4 is the acceptance; the README states agreement to 1e-7 (measured 3.3e-9 to
        // 1.7e-8; deterministic, as above).
        assert!(r <= 1e-7, "{key}: {r:.1e}");
    }
    // Weighted by the counting σ (`--weights sigma`; not in the golden file): the README's
    // τ = 192.8 ps, deterministic, to its rounding (±0.05 ps, 0.0014 of τ's half-width).
    let mut weighted = SeriesOptions::new(IsfFitOptions::new(IsfModel::Exp));
    weighted.fit.weighting = Weighting::Sigma;
    let sw = analyse_series(&fits_of(&dir.join("ir111_125K"), raw, &weighted), &weighted);
    let tau_w = sw.jump[0].result.as_ref().unwrap().tau_ps;
    eprintln!("Chudley–Elliott 125 K, weighted: τ {tau_w:.3} ps");
    assert!((tau_w - 192.8).abs() <= 0.05, "{tau_w}");
    // One temperature: the Arrhenius step reports that it cannot be done.
    let a = &s.arrhenius[0];
    assert_eq!(a.chosen.len(), 1);
    assert!(
        a.result
            .as_ref()
            .unwrap_err()
            .to_string()
            .contains("two or more temperatures")
    );
}

/// The shared data hold one temperature, so the Arrhenius step is checked on explicit
/// inputs: two temperatures (125 K: α = 0.0213 ± 0.0011 ps⁻¹, 135 K: 0.0312 ± 0.0017; the
/// exact solution) and three (the same and 150 K: 0.0561 ± 0.0042; weighted least
/// squares), the same values `tools/isf_reference.py` fits.
#[test]
fn arrhenius_matches_scipy_on_explicit_inputs() {
    let g = golden();
    for e in g["arrhenius"].as_array().unwrap() {
        let col = |k: &str| -> Vec<f64> {
            e[k].as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        };
        let (t, a, s) = (
            col("temperatures_k"),
            col("alpha_per_ps"),
            col("alpha_err_per_ps"),
        );
        let points: Vec<ArrheniusPoint> = (0..t.len())
            .map(|i| ArrheniusPoint {
                temperature_k: t[i],
                alpha_per_ps: a[i],
                alpha_err_per_ps: s[i],
            })
            .collect();
        let f = fit_arrhenius(&points).unwrap();
        for (key, v) in [
            ("activation_energy_mev", f.activation_energy_mev),
            ("activation_energy_err_mev", f.activation_energy_err_mev),
            ("prefactor_per_ps", f.prefactor_per_ps),
            ("prefactor_err_per_ps", f.prefactor_err_per_ps),
        ] {
            let r = rel(v, e[key].as_f64().unwrap());
            assert!(
                r <= 1e-4,
                "{} temperatures, {key}: {v} against {}",
                t.len(),
                e[key]
            );
            assert!(r <= 1e-10, "{} temperatures, {key}: {r:.1e}", t.len());
        }
    }
}

#[test]
fn student_t_quantiles_match_scipy() {
    let g = golden();
    let mut worst = 0.0f64;
    for e in g["student_t_ppf"].as_array().unwrap() {
        let (p, dof, t) = (
            e["p"].as_f64().unwrap(),
            e["dof"].as_f64().unwrap(),
            e["t"].as_f64().unwrap(),
        );
        let r = rel(t_quantile(p, dof), t);
        assert!(
            r <= 1e-10,
            "t.ppf({p}, {dof}) = {t}: ours {}",
            t_quantile(p, dof)
        );
        worst = worst.max(r);
    }
    eprintln!(
        "Student t quantiles against scipy.stats.t.ppf: worst relative difference {worst:.1e}"
    );
}
