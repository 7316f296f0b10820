//! The distribution of the spin-rotator's lock time over many seeds, against the count
//! model's information limit (`information_lock_time_s` of the run summary: the time an
//! efficient estimator needs for σ(a/a0) ≤ 0.33 %).
//!
//! Usage: `locktimes [SEEDS] [POLARISATION] [FROM]`: SEEDS (default 3000) runs of 40 s
//! (60 s below |P| 0.2) at the true |P| POLARISATION at the detector (default: the
//! configuration's 0.358), starting from FROM·a0 (default 0.3) at 8 meV. Prints quantiles,
//! the median's ratio to the information limit, the number over 10 s and the slowest
//! eight as (lock time s, seed).

use echolock_runs::Config;
use echolock_runs::closed_loop::{Discard, run_closed_loop};

fn arg<T: std::str::FromStr>(k: usize, name: &str, default: T) -> T {
    match std::env::args().nth(k).map(|s| s.parse::<T>()) {
        None => default,
        Some(Ok(v)) => v,
        Some(Err(_)) => {
            eprintln!("{name}: not a number");
            std::process::exit(2);
        }
    }
}

fn main() {
    let n: u64 = arg(1, "SEEDS", 3000);
    let base = Config::default();
    let p: f64 = arg(
        2,
        "POLARISATION",
        base.beam.polarisation * base.sample.polarisation,
    );
    let from: f64 = arg(3, "FROM", 0.3);
    if n == 0 || !(p > 0.0 && p <= base.beam.polarisation) || !(from > 0.0 && from < 3.0) {
        eprintln!(
            "SEEDS ≥ 1, POLARISATION in (0, {}], FROM in (0, 3)",
            base.beam.polarisation
        );
        std::process::exit(2);
    }
    let a0 = echolock_physics::perfect_amplitude_a(
        echolock_physics::precession_constant_rad_per_a(1.5e-5, 8.0),
    );
    let duration_s = if p < 0.2 { 60.0 } else { 40.0 };
    let mut times = Vec::new();
    let mut limit = f64::NAN;
    for seed in 1..=n {
        let mut c = base.clone();
        c.run.seed = seed;
        c.run.duration_s = duration_s;
        c.sample.polarisation = p / c.beam.polarisation;
        c.controller.initial_amplitude_a = (from * a0) as f32;
        let Ok(s) = run_closed_loop(&c, None, &mut Discard) else {
            eprintln!("seed {seed}: the run failed");
            std::process::exit(1);
        };
        limit = s.information_lock_time_s.unwrap_or(f64::NAN);
        // A run that has not locked within its duration counts as the duration.
        times.push((s.lock_time_s.unwrap_or(duration_s), seed));
    }
    times.sort_by(|a, b| a.0.total_cmp(&b.0));
    let q = |f: f64| times[((times.len() - 1) as f64 * f).round() as usize].0;
    let over = times.iter().filter(|t| t.0 > 10.0).count();
    println!(
        "|P| {p:.4}, from {from}·a0, {n} seeds: median {:.1} s, 90 % {:.1} s, 99 % {:.1} s, worst {:.1} s; over 10 s: {over}; information limit {limit:.2} s (median {:.2}×)",
        q(0.5),
        q(0.9),
        q(0.99),
        times[times.len() - 1].0,
        q(0.5) / limit
    );
    let slowest: Vec<String> = times
        .iter()
        .rev()
        .take(8)
        .map(|(t, s)| format!("{t:.1} s (seed {s})"))
        .collect();
    println!("slowest: {}", slowest.join(", "));
}
