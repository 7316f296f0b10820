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

/// Whole-beam-time |P| efficiency against the Ω0-known bound: ≥ 0.9 at the default
/// instrument and ≥ 0.85 at |P| 0.06, from 400 runs each (Monte Carlo error of an
/// efficiency ±√(2/400) = ±7 %).
#[test]
fn efficient_at_the_default_and_at_low_polarisation() {
    let beam_s = env("ECHOLOCK_RANGE_BEAM_S", 300.0);
    let runs = 400;
    let base = Config::default();
    let default_p = base.beam.polarisation * base.sample.polarisation;
    for (p, floor) in [(default_p, 0.9), (0.06, 0.85)] {
        let r = cell(p, base.sample.phase_rad, beam_s, runs);
        println!(
            "|P| {p:.3}: {runs} runs × {beam_s} s: |P| efficiency {:.3}, δ {:.3}; bias {:+.2} σ / {:+.2} σ",
            r.polarisation_efficiency,
            r.phase_efficiency,
            r.polarisation_bias / r.polarisation_bound_std,
            r.phase_bias_rad / r.phase_bound_std_rad
        );
        assert!(
            r.polarisation_efficiency >= floor,
            "|P| {p}: efficiency {} < {floor}",
            r.polarisation_efficiency
        );
    }
}
