//! Closed-loop benchmark (issue 3): the spin-rotator controller and the default instrument
//! stepped together through the raw-code interface (ADC code → controller → DAC code →
//! instrument), N samples (default 10⁷), one core. Compared side by side with the numpy
//! open-loop baseline by `bench/closedloop.sh`.

use echolock_runs::Config;
use echolock_runs::closed_loop::{Discard, run_closed_loop};
use std::time::Instant;

fn main() {
    let n: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(1e7);
    let mut best = f64::INFINITY;
    let mut samples = 0;
    let mut pol = 0.0;
    for rep in 0..3u64 {
        let mut c = Config::default();
        c.run.seed = rep + 1;
        c.run.duration_s = n / c.run.sample_rate_hz;
        let t0 = Instant::now();
        let Ok(s) = run_closed_loop(&c, None, &mut Discard) else {
            eprintln!("invalid default configuration");
            std::process::exit(1);
        };
        best = best.min(t0.elapsed().as_secs_f64());
        samples = s.samples;
        pol = s.polarisation;
    }
    println!(
        "{{\"samples\": {samples}, \"seconds\": {best}, \"ns_per_sample\": {}, \"samples_per_s\": {}, \"polarisation\": {pol}}}",
        best / samples as f64 * 1e9,
        samples as f64 / best
    );
}
