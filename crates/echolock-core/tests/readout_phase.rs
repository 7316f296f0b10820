//! The spin-rotator's noiseless read-out through its public interface, kept apart from
//! `spin_rotator/` (whose own tests change with the controller) so that the lock-in
//! reference's phase stays pinned whatever the module's own tests become (issue 21: a reference shifted by 0.0005
//! turn, 3.1 mrad, must fail the core's tests).
//!
//! The instrument is ideal (no delay, no poles, no noise): the detector sample taken at the
//! end of an interval sees the ramp there, `y = C (1 + P cos(Ω0 I − δ))` with `I` half a step
//! above the command, C = 1, |P| = 0.36, Ω0 = π/a0. Locked for every one of the last 100
//! of 200 periods, the last period's read-out is off by at most 2.6e-6 rad in δ, 1.1e-6 in
//! |P| and 2.3e-5 in a/a0 over these 16 phases and two starting amplitudes (measured
//! 2026-12-18, printed; f32 arithmetic, the amplitude filter's finite convergence, and the
//! transient of the centre offset's changes). The bounds are 4× that; a 3.1-mrad reference
//! error is 300× the δ bound. (Issue 21 asks for ≤ 1e-6 rad: not reached, the measured
//! worst is 2.6e-6.)
#![allow(clippy::unwrap_used)]

use echolock_core::{
    InputGuard, InstrumentSettings, Readout, ResponseSource, SpinRotator, SpinRotatorSettings,
};

/// The read-out of the last locked period of `periods`, and how many of the last 100
/// periods were locked.
fn run_ideal(start: f32, a0: f32, delta: f32, periods: usize) -> (Readout, usize) {
    let settings = SpinRotatorSettings {
        response: ResponseSource::None,
        envelope_correction: false,
        initial_amplitude_a: start * a0,
        ..Default::default()
    };
    let mut sr = SpinRotator::new(
        &settings,
        &InstrumentSettings::default(),
        InputGuard::UNBOUNDED,
    )
    .unwrap();
    let omega = core::f32::consts::PI / a0;
    let n = sr.config.samples_per_period();
    let mut y = 1.0f32;
    let mut last_locked = *sr.readout();
    let mut locked_late = 0;
    let mut seen = 0;
    for _ in 0..(periods as f32 * n) as usize {
        let command = sr.step(y);
        let half_step = sr.readout().amplitude_a / n;
        y = 1.0 + 0.36 * libm::cosf(omega * (command + half_step) - delta);
        let r = sr.readout();
        if r.periods != seen {
            seen = r.periods;
            if r.locked {
                last_locked = *r;
                if r.periods as usize + 100 >= periods {
                    locked_late += 1;
                }
            }
        }
    }
    (last_locked, locked_late)
}

#[test]
fn noiseless_readout_has_no_phase_offset() {
    let a0 = 0.5;
    let mut worst = [0.0f32; 3];
    for k in 0..16 {
        let delta = k as f32 * core::f32::consts::TAU / 16.0 - 3.0;
        for start in [0.3f32, 1.7] {
            let (r, locked_late) = run_ideal(start, a0, delta, 200);
            assert!(
                r.locked && locked_late >= 100,
                "δ={delta} start={start}: {locked_late} of the last 100 periods locked; {r:?}"
            );
            let dd = libm::remainderf(r.phase_rad - delta, core::f32::consts::TAU);
            let errs = [
                (r.amplitude_a / a0 - 1.0).abs(),
                (r.polarisation - 0.36).abs(),
                dd.abs(),
            ];
            for (w, e) in worst.iter_mut().zip(errs) {
                *w = w.max(e);
            }
            assert!(
                errs[0] < 1e-4,
                "δ={delta} start={start}: a/a0 − 1 = {}",
                errs[0]
            );
            assert!(
                errs[1] < 5e-6,
                "δ={delta} start={start}: |P| {}",
                r.polarisation
            );
            assert!(
                errs[2] < 1.1e-5,
                "δ={delta} start={start}: δ read {}",
                r.phase_rad
            );
        }
    }
    eprintln!(
        "noiseless read-out, worst of 32 runs: a/a0 {:.1e}, |P| {:.1e}, δ {:.1e} rad",
        worst[0], worst[1], worst[2]
    );
}
