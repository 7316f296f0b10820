//! Instructions per `SpinRotator::step` (issue 3), for `valgrind --tool=callgrind` (see
//! `bench/step_instructions.sh`): runs the default controller over a fixed input vector of
//! `N` detector samples (a 5 Hz signal at the perfect amplitude with a little deterministic
//! noise, generated beforehand). Each step goes through `step_once`, which is never inlined,
//! so that callgrind can count only inside it (`--toggle-collect=*step_once*`): the count
//! divided by N is the cost of one step, the once-per-period work included.

use echolock_core::{InputGuard, InstrumentSettings, SpinRotator, SpinRotatorSettings};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let settings = SpinRotatorSettings::default();
    let Ok(mut sr) = SpinRotator::new(
        &settings,
        &InstrumentSettings::default(),
        InputGuard::UNBOUNDED,
    ) else {
        std::process::exit(1);
    };
    // Input: 2.4 V ± 0.86 V at 5 Hz (1 kHz sampling), xorshift noise.
    let mut x: u32 = 0x1234_5678;
    let input: Vec<f32> = (0..n)
        .map(|k| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            let noise = (x as f32 / u32::MAX as f32 - 0.5) * 0.05;
            let psi = core::f32::consts::TAU * (k % 200) as f32 / 200.0 - core::f32::consts::PI;
            2.4 + 0.86 * libm::cosf(psi - 0.4) + noise
        })
        .collect();
    let mut acc = 0.0f32;
    for &y in &input {
        acc += step_once(&mut sr, core::hint::black_box(y));
    }
    println!("{acc} {}", sr.readout().amplitude_a);
}

/// One controller step, kept out of line for the instruction count.
#[inline(never)]
fn step_once(sr: &mut SpinRotator, y: f32) -> f32 {
    sr.step(y)
}
