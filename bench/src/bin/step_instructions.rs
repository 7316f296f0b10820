//! Instructions per `SpinRotator::step` (issues 3 and 14), for `valgrind --tool=callgrind`
//! (see `bench/step_instructions.sh`): the default controller in closed loop for `N`
//! samples with a small instrument computed here (the default instrument's response: a
//! delay of 6.328 ms, rounded to whole samples, and detector poles at 14.61 and 84.6 Hz;
//! a0 = 0.735 A, C = 2.4 V, |P| 0.358, δ 0.4 rad, a little deterministic noise), started
//! from the default amplitude, so that the count covers the acquisition, the hand-over and
//! tracking as a run does. Each step goes through `step_once`, which is never inlined, so
//! that callgrind counts only inside it (`--toggle-collect=*step_once*`): the count divided
//! by N is the cost of one step, the once-per-period work included; the instrument's
//! arithmetic is outside it.
//!
//! (Until issue 14 the input was a fixed 5 Hz vector that did not respond to the coil: the
//! controller then sits at its amplitude limit, where the centre offset is cut by the
//! driver's range every period and the envelope moments are recomputed each time.)

use echolock_core::{InputGuard, InstrumentSettings, SpinRotator, SpinRotatorSettings};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let settings = SpinRotatorSettings::default();
    let instrument = InstrumentSettings::default();
    let Ok(mut sr) = SpinRotator::new(&settings, &instrument, InputGuard::UNBOUNDED) else {
        std::process::exit(1);
    };
    let fs = 1000.0f64;
    let a0 = 0.735f64;
    let delay = (6.328e-3 * fs).round() as usize;
    let pole = |f: f64| 1.0 - (-std::f64::consts::TAU * f / fs).exp();
    let (g1, g2) = (pole(14.61), pole(84.6));
    let mut line = vec![2.4f64; delay.max(1)];
    let mut at = 0usize;
    let (mut y1, mut y2) = (2.4f64, 2.4f64);
    let mut x: u32 = 0x1234_5678;
    let mut acc = 0.0f32;
    let mut y = 2.4f32;
    for _ in 0..n {
        let current_a = step_once(&mut sr, core::hint::black_box(y)) as f64;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        let noise = (x as f64 / u32::MAX as f64 - 0.5) * 0.05;
        let intensity = 2.4 * (1.0 + 0.358 * (std::f64::consts::PI * current_a / a0 - 0.4).cos());
        let delayed = std::mem::replace(&mut line[at], intensity);
        at = (at + 1) % line.len();
        y1 += g1 * (delayed - y1);
        y2 += g2 * (y1 - y2);
        y = (y2 + noise) as f32;
        acc += current_a as f32;
    }
    let r = sr.readout();
    println!(
        "{acc} amplitude {} A (a0 {a0}), locked {}, periods {}",
        r.amplitude_a, r.locked, r.periods
    );
}

#[inline(never)]
fn step_once(sr: &mut SpinRotator, y: f32) -> f32 {
    sr.step(y)
}
