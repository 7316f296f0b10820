//! The distribution of the spin-rotator's lock time over many seeds (issue 3's "lock time
//! ≤ 10 s" with the default tuning and noise, from 0.3·a0 at 8 meV, as
//! `crates/echolock-cli/tests/spin_rotator.rs::lock_time_with_default_noise` runs it for
//! seeds 1–24). Usage: `locktimes [SEEDS]` (default 3000); prints quantiles, the number of
//! seeds over 10 s and the slowest eight as (lock time s, seed).

use echolock_runs::Config;
use echolock_runs::closed_loop::{Discard, run_closed_loop};

fn main() {
    let n: u64 = match std::env::args().nth(1).map(|s| s.parse::<u64>()) {
        None => 3000,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("SEEDS: must be a whole number ≥ 1");
            std::process::exit(2);
        }
    };
    let a0 = echolock_physics::perfect_amplitude_a(
        echolock_physics::precession_constant_rad_per_a(1.5e-5, 8.0),
    );
    let mut times = Vec::new();
    for seed in 1..=n {
        let mut c = Config::default();
        c.run.seed = seed;
        c.run.duration_s = 40.0;
        c.controller.initial_amplitude_a = (0.3 * a0) as f32;
        let Ok(s) = run_closed_loop(&c, None, &mut Discard) else {
            eprintln!("seed {seed}: the run failed");
            std::process::exit(1);
        };
        // A run that has not locked within its 40 s counts as 40 s.
        times.push((s.lock_time_s.unwrap_or(40.0), seed));
    }
    times.sort_by(|a, b| a.0.total_cmp(&b.0));
    let q = |f: f64| times[((times.len() - 1) as f64 * f).round() as usize].0;
    let over = times.iter().filter(|t| t.0 > 10.0).count();
    println!(
        "{n} seeds: median {:.1} s, 90 % {:.1} s, 99 % {:.1} s, worst {:.1} s; over 10 s: {over}",
        q(0.5),
        q(0.9),
        q(0.99),
        times[times.len() - 1].0
    );
    let slowest: Vec<String> = times
        .iter()
        .rev()
        .take(8)
        .map(|(t, s)| format!("{t:.1} s (seed {s})"))
        .collect();
    println!("slowest: {}", slowest.join(", "));
}
