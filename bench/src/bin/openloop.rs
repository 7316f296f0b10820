//! Open-loop benchmark (issue 2): the instrument driven by a fixed sawtooth at the perfect
//! amplitude, through the physical interface (`Instrument::run_block_physical`,
//! bit-identical to `step_physical` sample by sample), for N samples (default 10⁷), on one
//! core. Compared side by side with `bench/openloop_numpy.py` by `bench/openloop.sh`.
//!
//! Two instruments (second argument): `chain` (the default) is the signal chain the numpy
//! baseline computes — the default instrument with an ideal coil driver (no AC coupling,
//! no L/R lag) and no intensity drift, driven by the same staircase sawtooth in f64:
//! sawtooth → envelope·cos → Poisson counting → delay → two poles → white noise. `full` is
//! the default instrument as `echolock simulate` runs it (AC coupling, L/R, drift), driven
//! by the controller's pre-emphasised f32 sawtooth (`echolock_core::drive`), which the
//! numpy script does not compute.
//!
//! Prints one JSON line: samples, best-of-3 seconds, ns per sample, samples per second, the
//! mean detector current (a check that the work was done) and the peak resident memory of
//! the process, which must not grow with N (the run is streamed; nothing is stored).

use echolock_core::Process;
use echolock_core::drive::{SawtoothDrive, SawtoothDriveState};
use echolock_sim::{Instrument, InstrumentConfig};
use std::time::Instant;

fn peak_rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn main() {
    let mut args = std::env::args().skip(1);
    let n: u64 = args
        .next()
        .and_then(|s| s.parse::<f64>().ok())
        .map(|x| x as u64)
        .unwrap_or(10_000_000);
    let full = match args.next().as_deref() {
        None | Some("chain") => false,
        Some("full") => true,
        Some(other) => {
            eprintln!("instrument: {other:?} is not one of chain, full");
            std::process::exit(2);
        }
    };
    let mut config = InstrumentConfig::default();
    if !full {
        config.coil_driver.ac_corner_hz = 0.0;
        config.phase_coil.time_constant_s = 0.0;
        config.noise.intensity_drift_rel = 0.0;
    }
    let mut best = f64::INFINITY;
    let mut mean = 0.0;
    for rep in 0..3u64 {
        let mut c = config.clone();
        c.sampling.seed = rep + 1;
        let Ok(mut inst) = Instrument::new(&c) else {
            eprintln!("invalid default configuration");
            std::process::exit(1);
        };
        let Ok(drive) = SawtoothDrive::new(5.0, 1000.0, true, 0.1) else {
            eprintln!("invalid drive");
            std::process::exit(1);
        };
        let a = inst.perfect_amplitude_a();
        // The numpy script's staircase, a·((2k + 1)/N − 1) for k = 0 … N − 1, N = fs/f.
        let per_period = 200usize;
        let staircase: Vec<f64> = (0..per_period)
            .map(|k| a * ((2 * k + 1) as f64 / per_period as f64 - 1.0))
            .collect();
        let mut st = SawtoothDriveState::default();
        let mut k = 0usize;
        let t0 = Instant::now();
        let mut sum = 0.0;
        // Blocks of 4096 samples: the drive fills the commands, the instrument's block
        // interface computes the detector signal (bit-identical to stepping one by one).
        let mut cmds = vec![0.0f64; 4096];
        let mut out = vec![0.0f64; 4096];
        let mut done = 0u64;
        while done < n {
            let m = (n - done).min(4096) as usize;
            if full {
                for c in &mut cmds[..m] {
                    let tick = drive.tick(&mut st);
                    *c = drive.process(&mut st, (tick, a as f32, 0.0)) as f64;
                }
            } else {
                // Whole runs of the staircase, copied.
                let mut filled = 0;
                while filled < m {
                    let run = (per_period - k).min(m - filled);
                    cmds[filled..filled + run].copy_from_slice(&staircase[k..k + run]);
                    filled += run;
                    k = (k + run) % per_period;
                }
            }
            inst.run_block_physical(&cmds[..m], &mut out[..m]);
            sum += out[..m].iter().sum::<f64>();
            done += m as u64;
        }
        let dt = t0.elapsed().as_secs_f64();
        best = best.min(dt);
        mean = sum / n as f64;
    }
    println!(
        "{{\"samples\": {n}, \"instrument\": \"{}\", \"seconds\": {best}, \"ns_per_sample\": {}, \"samples_per_s\": {}, \"mean_detector_a\": {mean}, \"peak_rss_kib\": {}}}",
        if full { "full" } else { "chain" },
        best / n as f64 * 1e9,
        n as f64 / best,
        peak_rss_kib()
            .map(|k| k.to_string())
            .unwrap_or_else(|| "null".into())
    );
}
