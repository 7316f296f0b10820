//! Issue 14 acceptance: the spin-rotator's read-out over the range of |P| and δ a spin-echo
//! scan visits — bias against the Cramér–Rao bound of the whole beam time, and efficiency —
//! by Monte Carlo with fixed seeds (the `echolock compare` cells, its seeds).
//!
//! The README's table is the same grid at 1800 s of beam per run (`echolock compare --runs
//! 60 --case white-noise --method spin-rotator --polarisation 0.03,0.06,0.12,0.358
//! --phase-rad 0.4,1.5,3.0,4.5,6.0`). Here the beam time per run is
//! `ECHOLOCK_RANGE_BEAM_S` (default 300 s, so that the suite stays within its time; 1800
//! reproduces the README's grid) and the runs per cell `ECHOLOCK_RANGE_RUNS` (default 60).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_runs::Config;
use echolock_runs::compare::{Case, Method, Row, compare};

fn env(name: &str, default: f64) -> f64 {
    match std::env::var(name) {
        Ok(v) => v
            .parse()
            .unwrap_or_else(|_| panic!("{name} = {v:?}: not a number")),
        Err(_) => default,
    }
}

fn cell(polarisation: f64, phase_rad: f64, beam_s: f64, runs: usize) -> Row {
    let mut c = Config::default();
    c.sample.polarisation = polarisation / c.beam.polarisation;
    c.sample.phase_rad = phase_rad;
    let rows = compare(
        &c,
        beam_s,
        runs,
        &[Method::SpinRotator],
        &[Case::White],
        &|_| {},
    )
    .unwrap();
    rows[0]
}

/// |P| and δ bias within ±1 Cramér–Rao σ of the run's whole beam time at true |P| 0.03, 0.06,
/// 0.12 and 0.358 and sample phases 0.4, 1.5, 3.0, 4.5 and 6.0 rad, 60 runs a cell. The
/// Monte Carlo error of a cell's bias is ±σ/√(60·efficiency) ≈ ±0.13 σ, so a true bias of
/// 0.6 σ would still pass; the grid's largest |bias| is printed.
#[test]
fn unbiased_over_the_range_a_scan_visits() {
    let beam_s = env("ECHOLOCK_RANGE_BEAM_S", 300.0);
    let runs = env("ECHOLOCK_RANGE_RUNS", 60.0) as usize;
    let mut worst: (f64, f64) = (0.0, 0.0);
    let mut failures = Vec::new();
    for p in [0.03, 0.06, 0.12, 0.358] {
        for d in [0.4, 1.5, 3.0, 4.5, 6.0] {
            let r = cell(p, d, beam_s, runs);
            let bp = r.polarisation_bias / r.polarisation_bound_std;
            let bd = r.phase_bias_rad / r.phase_bound_std_rad;
            println!(
                "|P| {p:.3} δ {d:.1}: |P| bias {bp:+.2} σ, δ bias {bd:+.2} σ, efficiency {:.3} / {:.3}",
                r.polarisation_efficiency, r.phase_efficiency
            );
            worst = (worst.0.max(bp.abs()), worst.1.max(bd.abs()));
            if !(bp.abs() <= 1.0 && bd.abs() <= 1.0) {
                failures.push(format!("|P| {p} δ {d}: {bp:+.2} σ, {bd:+.2} σ"));
            }
        }
    }
    println!(
        "{runs} runs × {beam_s} s per cell: largest |bias| {:.2} σ in |P|, {:.2} σ in δ",
        worst.0, worst.1
    );
    assert!(failures.is_empty(), "bias beyond 1 σ: {failures:?}");
}

/// Whole-beam-time |P| efficiency against the Ω0-known bound at the default instrument and
/// at |P| 0.06, 400 runs each (Monte Carlo error of an efficiency ±√(2/400) = ±7 %).
///
/// Issue 14 asks for ≥ 0.9 and ≥ 0.85 at 1800 s. Measured (`ECHOLOCK_RANGE_BEAM_S=1800`,
/// 2026-12-18, the centre offset's sign held for 4 periods): 0.932 ± 0.066 at the default
/// and 0.924 ± 0.065 at 0.06 (0.893 and 0.863 at 300 s, where the lock's seconds weigh
/// more). The window's own σ, which matches the spread, says 0.93 at the default (an
/// estimate with much less Monte Carlo error). The floors here are what was measured at each
/// beam time less three Monte Carlo errors, to catch a regression, not to claim the target.
#[test]
fn efficient_at_the_default_and_at_low_polarisation() {
    let beam_s = env("ECHOLOCK_RANGE_BEAM_S", 300.0);
    let runs = 400;
    let base = Config::default();
    let default_p = base.beam.polarisation * base.sample.polarisation;
    // (|P|, measured at 300 s, measured at 1800 s)
    let cases = [(default_p, 0.893, 0.932), (0.06, 0.863, 0.924)];
    let mut failures = Vec::new();
    for (p, at_300, at_1800) in cases {
        let measured: f64 = if beam_s >= 1800.0 { at_1800 } else { at_300 };
        let floor = measured * (1.0 - 3.0 * (2.0 / runs as f64).sqrt());
        let r = cell(p, base.sample.phase_rad, beam_s, runs);
        println!(
            "|P| {p:.3}: {runs} runs × {beam_s} s: |P| efficiency {:.3} (floor {floor:.3}), δ {:.3}; bias {:+.2} σ / {:+.2} σ",
            r.polarisation_efficiency,
            r.phase_efficiency,
            r.polarisation_bias / r.polarisation_bound_std,
            r.phase_bias_rad / r.phase_bound_std_rad
        );
        if !(r.polarisation_efficiency >= floor) {
            failures.push(format!(
                "|P| {p}: efficiency {} < {floor}",
                r.polarisation_efficiency
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

/// The window read-out's own information (no Monte Carlo: noise-free statistics from the
/// model, the Poisson covariance at 72 000 counts a period) against the Ω0-known bound, at
/// the default instrument's response and |P| 0.358, δ 0.4, for the centre offset's sign held
/// for M periods. Each change of sign leaves a transient in the detector's response (its
/// delay and poles carry the previous period's levels into the next period's first
/// samples), whose information the nine statistics of a period catch only in part: changing
/// every period costs ~9 % of |P|'s information and ~11 % of δ's, holding for 4 periods a
/// quarter of that (docs/physics-notes.md §2b). Computed values (2026-12-18): |P| 0.909,
/// 0.956, 0.976, 0.986 and δ 0.886, 0.943, 0.969, 0.982 for M = 1, 2, 4, 8; asserted to
/// 0.002, far above the f32 model's precision.
#[test]
fn holding_the_offset_sign_keeps_the_transient_s_information() {
    use echolock_analysis::cramer_rao::poisson_even;
    use echolock_core::{
        Cf32, Harmonics, OffsetHistory, PeriodStatistics, ResponseModel, SawtoothModel, Window,
    };
    let r = ResponseModel {
        tau_s: 6.328e-3,
        f1_hz: 14.61,
        f2_hz: 84.6,
    };
    let (fs, f) = (1000.0f32, 5.0f32);
    let phi0 = std::f32::consts::FRAC_PI_4;
    let mut model = SawtoothModel::new(fs / f, 0.0, phi0);
    let correction: [Cf32; 4] =
        core::array::from_fn(|k| Cf32::ONE / r.eval_sampled((k + 1) as f32 * f, fs).conj());
    model.set_transient(&r.sampled_filter(fs), &correction);
    let p = Cf32::from_polar(0.3582, 0.4);
    let counts_per_period = 72_000.0f64;
    let periods = 1000;
    let want = [
        (1, 0.909, 0.886),
        (2, 0.956, 0.943),
        (4, 0.976, 0.969),
        (8, 0.986, 0.982),
    ];
    for (m, want_p, want_d) in want {
        let mut win = Window::new();
        model.set_sign_periods(m as u32);
        let mut last = 0.0f32;
        for k in 0..periods {
            let phi = if (k / m) % 2 == 0 { phi0 } else { -phi0 };
            let change = if k > 0 { phi - last } else { 0.0 };
            last = phi;
            let history = OffsetHistory {
                change_rad: change,
                flip_rad: 2.0 * phi,
                periods_since_flip: (k % m) as u32,
            };
            let z = model.mean(p * Cf32::from_polar(1.0, -phi), phi, &history);
            win.add(
                &PeriodStatistics {
                    harmonics: Harmonics::from_array(&z),
                    centre_phase_rad: phi,
                    offset: history,
                    prior_amplitude_error: 0.0,
                    reference_polarisation: p,
                    reference_level: 1.0,
                    background_rel: 0.0,
                    noise_variance: (2.0 / counts_per_period) as f32,
                    usable: true,
                },
                &model,
            );
        }
        let e = win.estimate().unwrap();
        let [vp, vd] = poisson_even(counts_per_period * periods as f64, 0.3582);
        let (eff_p, eff_d) = (
            vp / e.polarisation_std.powi(2),
            vd / e.phase_std_rad.powi(2),
        );
        println!("sign held {m} periods: window information |P| {eff_p:.4}, δ {eff_d:.4}");
        assert!(
            (eff_p - want_p).abs() < 2e-3 && (eff_d - want_d).abs() < 2e-3,
            "M {m}: |P| {eff_p}, δ {eff_d}"
        );
    }
}
