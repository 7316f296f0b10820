//! The apparatus-response analysis on the simulated instrument (issue 5 acceptance; PHYSICS.md
//! §2 and §5): the fit recovers what the simulator was configured with, G is the slope of the
//! detector signal at the operating point times the electrometer gain, Table I is reproduced,
//! and the reported uncertainties match the scatter of repeated measurements.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use echolock_analysis::response::{
    AnalysisOptions, FitMethod, ResponseFit, Trace, analyse, fit, four_point_settling_s,
    rule_of_thumb_settling_s, settling_time_s,
};
use echolock_runs::Config;
use echolock_runs::response::{SquareWaveSummary, run_square_wave};
use std::path::Path;

fn table1_config() -> Config {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/response-table1.toml"
    );
    echolock_runs::load(Some(Path::new(path)), None).unwrap()
}

fn measure(c: &Config) -> (Trace, SquareWaveSummary) {
    let (mut t, mut x, mut y) = (Vec::new(), Vec::new(), Vec::new());
    let s = run_square_wave(
        c,
        |r| {
            t.push(r.t_s);
            x.push(r.coil_a);
            y.push(r.detector_v);
        },
        |_| {},
    )
    .unwrap();
    (Trace::new(t, x, y).unwrap(), s)
}

/// `g_e dn/dI` at `current_a`, straight from the instrument's static signal model (central
/// difference), and the secant over `[lo, hi]`.
fn slopes(c: &Config, current_a: f64, lo: f64, hi: f64) -> (f64, f64) {
    let inst = c.new_instrument().unwrap();
    let g = inst.electrometer_v_per_a();
    let n = |i: f64| inst.noiseless_intensity_a(i);
    let h = 1e-4;
    (
        g * (n(current_a + h) - n(current_a - h)) / (2.0 * h),
        g * (n(hi) - n(lo)) / (hi - lo),
    )
}

fn z(v: f64, truth: f64, err: f64) -> f64 {
    (v - truth) / err
}

fn check_dynamics(f: &ResponseFit, s: &SquareWaveSummary, rel: Option<f64>) {
    let r = f.response;
    let e = s.expected;
    for (name, v, truth, err) in [
        ("f1", r.f1_hz, e.f1_hz, f.f1_hz_err),
        ("f2", r.f2_hz, e.f2_hz, f.f2_hz_err),
        ("tau", r.tau_s, e.tau_s, f.tau_s_err),
    ] {
        assert!(
            z(v, truth, err).abs() < 3.0,
            "{:?} {name}: {v} ± {err} vs {truth} (z = {:.2})",
            f.method,
            z(v, truth, err)
        );
        if let Some(rel) = rel {
            assert!(
                (v / truth - 1.0).abs() < rel,
                "{:?} {name}: {v} vs {truth}",
                f.method
            );
        }
    }
}

/// Configured with Table I's values (`configs/response-table1.toml`), the simulated paper
/// instrument gives back f1, f2 and τ within 3σ and 1 %, a negative G equal to the slope at
/// the operating point, and Table I itself; and its fitted response gives the four-point
/// settling time.
#[test]
fn table_one_is_reproduced_from_the_physics() {
    let c = table1_config();
    let (trace, s) = measure(&c);
    // The configuration puts the operating point on the steepest falling flank; the slope
    // there, from the signal model, is the paper's G — nothing in the file types it in.
    let op = c.response.operating_point_a;
    let (tangent, secant) = slopes(&c, op, s.low_current_a, s.high_current_a);
    assert!((tangent + 11.66).abs() < 1e-5, "{tangent}");
    assert!((s.tangent_gain_v_per_a - tangent).abs() < 1e-6);
    assert!((s.secant_gain_v_per_a - secant).abs() < 1e-9);
    assert!((s.expected.tau_s - 6.328e-3).abs() < 1e-9);

    let bode = analyse(&trace, &AnalysisOptions::new(c.response.frequency_hz)).unwrap();
    assert!(bode.linearity.consistent, "{:?}", bode.linearity);
    assert!(bode.used_count() >= 10);
    // (value, Table I's uncertainty)
    let table = [(-11.66, 0.03), (14.61, 0.03), (84.6, 0.6), (6.328e-3, 5e-6)];
    for method in [FitMethod::Joint, FitMethod::Paper] {
        let f = fit(&bode, method).unwrap();
        check_dynamics(&f, &s, Some(0.01));
        let g = f.response.dc_gain;
        assert!(g < 0.0);
        // A square wave measures the secant over its two currents…
        assert!(
            z(g, secant, f.dc_gain_err).abs() < 3.0,
            "{method:?}: G = {g} ± {} vs secant {secant}",
            f.dc_gain_err
        );
        // …which is the tangent slope at the operating point to (Ω0 ΔI)²/24 = 0.19 %.
        assert!((g / tangent - 1.0).abs() < 0.01, "{g} vs {tangent}");
        let r = f.response;
        let errs = [f.dc_gain_err, f.f1_hz_err, f.f2_hz_err, f.tau_s_err];
        for (i, v) in [r.dc_gain, r.f1_hz, r.f2_hz, r.tau_s]
            .into_iter()
            .enumerate()
        {
            let (t, te) = table[i];
            let comb = (errs[i].powi(2) + te * te).sqrt();
            assert!(
                ((v - t) / comb).abs() < 3.0,
                "{method:?} Table I parameter {i}: {v} ± {} vs {t} ± {te}",
                errs[i]
            );
        }
        if method == FitMethod::Joint {
            // The README's figures (`echolock response measure --config
            // configs/response-table1.toml` then `response fit --frequency-hz 10`: this trace,
            // seed and fit): G = −11.640 ± 0.004 V/A, f1 = 14.617 ± 0.011 Hz, f2 = 84.65 ±
            // 0.19 Hz, τ = 6.3274 ± 0.0020 ms. A fixed seed makes them deterministic, so each
            // value and σ is asserted to one unit of the README's last digit (0.05–0.25 of
            // its σ: rounding, not noise), and the README's "each within 1σ" of Table I
            // (G of the secant slope) as stated.
            let stated = [
                (r.dc_gain, -11.640, 1e-3, f.dc_gain_err, 0.004, 1e-3, secant),
                (r.f1_hz, 14.617, 1e-3, f.f1_hz_err, 0.011, 1e-3, 14.61),
                (r.f2_hz, 84.65, 1e-2, f.f2_hz_err, 0.19, 1e-2, 84.6),
                (
                    r.tau_s,
                    6.3274e-3,
                    1e-7,
                    f.tau_s_err,
                    2.0e-6,
                    1e-7,
                    6.328e-3,
                ),
            ];
            for (i, (v, want, unit, e, want_e, unit_e, table)) in stated.into_iter().enumerate() {
                println!("parameter {i}: {v:.6e} ± {e:.3e} (README {want} ± {want_e})");
                assert!(
                    (v - want).abs() <= unit,
                    "parameter {i}: {v} against {want}"
                );
                assert!(
                    (e - want_e).abs() <= unit_e,
                    "parameter {i}: σ {e} against {want_e}"
                );
                assert!(
                    (v - table).abs() < e,
                    "parameter {i}: {v} ± {e} against {table}"
                );
            }
            assert!(f.p_value > 1e-3, "χ²/dof = {}", f.chi2_per_dof());
            // The four-point settling time from the fitted response agrees with the one
            // from the configured response (the fit's uncertainties add little), and is a
            // little longer than the rule of thumb.
            let from_fit = four_point_settling_s(&f, 1.0, 1e-5, 2.0).unwrap();
            let configured = settling_time_s(&s.expected, 1.0, 1e-5).unwrap();
            assert!(
                (from_fit - configured).abs() < 1e-3,
                "{from_fit} {configured}"
            );
            assert!(from_fit > rule_of_thumb_settling_s(&f.response));
        }
    }
}

/// The paper preset as it is (the Cambridge data's weak scattered beam, an AC-coupled
/// driver, so the square wave sits on zero current and droops): at zero current the slope is
/// positive, and so is G; the dynamics are recovered within their (large) uncertainties.
#[test]
fn paper_preset_gives_a_positive_slope_through_an_ac_coupled_driver() {
    let c = Config::default();
    assert!(c.coil_driver.ac_corner_hz > 0.0);
    let (trace, s) = measure(&c);
    let (tangent, secant) = slopes(&c, 0.0, s.low_current_a, s.high_current_a);
    assert!(tangent > 0.0);
    let bode = analyse(&trace, &AnalysisOptions::new(c.response.frequency_hz)).unwrap();
    for method in [FitMethod::Joint, FitMethod::Paper] {
        let f = fit(&bode, method).unwrap();
        check_dynamics(&f, &s, None);
        let g = f.response.dc_gain;
        assert!(g > 0.0);
        assert!(z(g, secant, f.dc_gain_err).abs() < 3.0, "{g} vs {secant}");
    }
}

/// Fifty noisy repeats (seeds 1 to 50): the standard deviation of each fitted parameter
/// agrees with the mean reported uncertainty within 20 %, and the mean is within half a
/// single measurement's uncertainty of the truth. (With 300 repeats the ratios are
/// 0.96–1.10 and the largest bias is f2's, +0.11 % or 0.20 σ for the joint fit and +0.22 %
/// or 0.25 σ for the paper's way; the recording convention alone gives +0.06 %.)
#[test]
fn reported_uncertainties_match_the_scatter_of_fifty_repeats() {
    let mut c = table1_config();
    c.response.cycles = 100;
    let reps = 50u64;
    let mut runs: Vec<(ResponseFit, ResponseFit, SquareWaveSummary)> = Vec::new();
    for seed in 1..=reps {
        c.run.seed = seed;
        let (trace, s) = measure(&c);
        let b = analyse(&trace, &AnalysisOptions::new(c.response.frequency_hz)).unwrap();
        runs.push((
            fit(&b, FitMethod::Joint).unwrap(),
            fit(&b, FitMethod::Paper).unwrap(),
            s,
        ));
    }
    let n = reps as f64;
    for m in 0..2 {
        for p in 0..4 {
            let (mut vals, mut errs, mut truth) = (Vec::new(), Vec::new(), 0.0);
            for (j, pa, s) in &runs {
                let f = if m == 0 { j } else { pa };
                let r = f.response;
                let (v, e, t) = match p {
                    0 => (r.dc_gain, f.dc_gain_err, s.secant_gain_v_per_a),
                    1 => (r.f1_hz, f.f1_hz_err, s.expected.f1_hz),
                    2 => (r.f2_hz, f.f2_hz_err, s.expected.f2_hz),
                    _ => (r.tau_s, f.tau_s_err, s.expected.tau_s),
                };
                vals.push(v);
                errs.push(e);
                truth = t;
            }
            let mean = vals.iter().sum::<f64>() / n;
            let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            let reported = errs.iter().sum::<f64>() / n;
            let ratio = sd / reported;
            let method = if m == 0 { "joint" } else { "paper" };
            println!(
                "{method} parameter {p}: scatter {sd:.4e}, reported {reported:.4e}, ratio {ratio:.3}, bias {:.2} σ_mean",
                (mean - truth) / (sd / n.sqrt())
            );
            assert!(
                (0.8..=1.2).contains(&ratio),
                "{method} parameter {p}: scatter {sd} vs reported {reported}"
            );
            assert!(
                (mean - truth).abs() < 0.5 * sd,
                "{method} parameter {p}: mean {mean} vs {truth} (scatter {sd})"
            );
        }
    }
}
