//! The spin-rotator's noiseless read-out through its public interface, kept apart from
//! `spin_rotator/` (whose own tests change with the controller) so that the lock-in
//! reference's phase stays pinned whatever the module's own tests become (issue 21: a
//! reference shifted by 0.0005 turn, 3.1 mrad, must fail the core's tests).
//!
//! The instrument is ideal (no delay, no poles, no noise): the DAC holds each command for
//! its sample interval and the detector reads the interval's level at its end,
//! `y = C (1 + P cos(Ω0 I − δ))` at the command `I`, C = 1, |P| = 0.36, Ω0 = π/a0 — the
//! sampled identity response, which the controller is told (`response_tau_s` = 0, no
//! poles: its half-sample lag at each harmonic is corrected, and the centre offset's
//! change at a period's start leaves its one sample of the previous level in the model's
//! transient). Every one of the last 100 of 200 periods is locked and reads δ to 1e-6 rad,
//! |P| to 1e-6 and a0 to 1e-5 (measured worst over the 16 phases and two starting amplitudes
//! and all 100 periods, 2026-12-18: δ 4.8e-7 rad, |P| 5.4e-7, a/a0 3.9e-6; f32 arithmetic
//! in the lock-ins, the model and the fit, whose solve is refined once — unrefined, δ was
//! 2.6e-6 rad in the last period). The test is deterministic (no noise), so its bounds are
//! 1.9–2.6× the measured; a 3.1-mrad reference error is 3 000× the δ bound.
//!
//! (An instrument that reads a continuous ramp at the interval's end — the command plus
//! half a step — has no response this model can describe exactly: with `response` none
//! the periodic part matches, but the one sample of the previous period a centre offset's
//! change leaves is half a step off, and the periods that change the offset's sign read δ
//! 1.4e-4 rad off at 200 samples a period, ∝ 1/N².)
#![allow(clippy::unwrap_used)]

use echolock_core::{
    InputGuard, InstrumentSettings, Readout, ResponseSource, SpinRotator, SpinRotatorSettings,
};

/// The worst errors `[a/a0, |P|, δ]` over the last `checked` periods of `periods`, the
/// number of those that were locked, and the last period's read-out.
fn run_ideal(
    start: f32,
    a0: f32,
    delta: f32,
    periods: usize,
    checked: usize,
) -> ([f32; 3], usize, Readout) {
    let settings = SpinRotatorSettings {
        response: ResponseSource::Configured,
        envelope_correction: false,
        initial_amplitude_a: start * a0,
        ..Default::default()
    };
    let instrument = InstrumentSettings {
        response_tau_s: 0.0,
        response_f1_hz: f32::INFINITY,
        response_f2_hz: f32::INFINITY,
        ..Default::default()
    };
    let mut sr = SpinRotator::new(&settings, &instrument, InputGuard::UNBOUNDED).unwrap();
    let omega = core::f32::consts::PI / a0;
    let n = sr.config.samples_per_period();
    let mut y = 1.0f32;
    let mut worst = [0.0f32; 3];
    let mut locked = 0;
    let mut seen = 0;
    for _ in 0..(periods as f32 * n) as usize {
        let command = sr.step(y);
        y = 1.0 + 0.36 * libm::cosf(omega * command - delta);
        let r = sr.readout();
        if r.periods != seen {
            seen = r.periods;
            if r.periods as usize + checked >= periods {
                locked += r.locked as usize;
                let dd = libm::remainderf(r.phase_rad - delta, core::f32::consts::TAU);
                let errs = [
                    (r.amplitude_a / a0 - 1.0).abs(),
                    (r.polarisation - 0.36).abs(),
                    dd.abs(),
                ];
                for (w, e) in worst.iter_mut().zip(errs) {
                    *w = w.max(e);
                }
            }
        }
    }
    (worst, locked, *sr.readout())
}

#[test]
fn noiseless_readout_has_no_phase_offset() {
    let a0 = 0.5;
    let mut worst = [0.0f32; 3];
    for k in 0..16 {
        let delta = k as f32 * core::f32::consts::TAU / 16.0 - 3.0;
        for start in [0.3f32, 1.7] {
            let (errs, locked, r) = run_ideal(start, a0, delta, 200, 100);
            assert!(
                locked == 100,
                "δ={delta} start={start}: {locked} of the last 100 periods locked; {r:?}"
            );
            for (w, e) in worst.iter_mut().zip(errs) {
                *w = w.max(e);
            }
            assert!(
                errs[0] < 1e-5,
                "δ={delta} start={start}: a/a0 − 1 = {}",
                errs[0]
            );
            assert!(
                errs[1] < 1e-6,
                "δ={delta} start={start}: |P| off {}",
                errs[1]
            );
            assert!(
                errs[2] <= 1e-6,
                "δ={delta} start={start}: δ off {}",
                errs[2]
            );
        }
    }
    eprintln!(
        "noiseless read-out, worst of 32 runs × 100 periods: a/a0 {:.1e}, |P| {:.1e}, δ {:.1e} rad",
        worst[0], worst[1], worst[2]
    );
}
