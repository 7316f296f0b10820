//! `echolock harmonics`: the 1f, 2f and 3f components of the detector signal against the
//! sawtooth amplitude (`fig:perfectampcomponents`), with the 2f zero crossing found by root
//! bracketing.

use crate::config_args::ConfigArgs;
use crate::error::CliError;
use crate::progress::Progress;
use crate::table::CsvStream;
use clap::Args;
use echolock_runs::open_loop::harmonic_sweep;
use serde_json::json;
use std::path::PathBuf;

/// Options of `echolock harmonics`.
#[derive(Args, Debug)]
pub struct HarmonicsArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Smallest amplitude, as a fraction of the perfect amplitude a0.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "RATIO",
        default_value_t = 0.1
    )]
    from: f64,
    /// Largest amplitude, as a fraction of a0 (capped at the driver's current limit).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "RATIO",
        default_value_t = 1.9
    )]
    to: f64,
    /// Amplitudes on the grid.
    #[arg(long, default_value_t = 91)]
    points: usize,
    /// Keep the configured noise (default: noise off, the steady-state components).
    #[arg(long)]
    with_noise: bool,
    /// Print the JSON result to standard output.
    #[arg(long)]
    json: bool,
    /// Output folder for the CSV, the JSON and the figure.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// Run `echolock harmonics`.
pub fn run(a: HarmonicsArgs) -> Result<(), CliError> {
    let mut config = a.config.load()?;
    if !config.noise.enabled || !a.with_noise {
        config.noise.enabled = false;
    }
    if !(a.from.is_finite() && a.from > 0.0) {
        return Err(CliError::input(format!("--from = {}: must be > 0", a.from)));
    }
    if !(a.to.is_finite() && a.to > a.from) {
        return Err(CliError::input(format!(
            "--to = {}: must be > --from ({})",
            a.to, a.from
        )));
    }
    if !(3..=10_000).contains(&a.points) {
        return Err(CliError::input(format!(
            "--points = {}: must be in [3, 10000]",
            a.points
        )));
    }
    let a0 = config.new_instrument()?.perfect_amplitude_a();
    let limit = config.coil_driver.current_limit_a;
    let lo = a.from * a0;
    let hi = (a.to * a0).min(limit);
    if hi <= lo {
        return Err(CliError::input(format!(
            "--from = {} gives {lo:.4} A, at or above the driver's current limit {limit} A",
            a.from
        )));
    }
    let progress = Progress::new("harmonics");
    let sweep = harmonic_sweep(&config, lo, hi, a.points, |f| progress.set(f))?;
    progress.finish();
    let rows: Vec<serde_json::Value> = sweep
        .rows
        .iter()
        .map(|r| json!({"amplitude_a": r.amplitude_a, "h1": r.h1, "h2": r.h2, "h3": r.h3}))
        .collect();
    let zero = sweep.zero_crossing_2f_a;
    let v = json!({
        "perfect_amplitude_a": sweep.perfect_amplitude_a,
        "zero_crossing_2f_a": crate::format::num(zero),
        "zero_crossing_relative_offset": crate::format::num(zero.map(|z| z / sweep.perfect_amplitude_a - 1.0)),
        "units": "h1, h2, h3 in A of detector current; h2 = Re(c2 conj(c1) e^{-iΔ})/|c1| with Δ the apparatus' 1f→2f lag",
        "noise": a.with_noise && config.noise.enabled,
        "rows": rows,
    });
    let mut written = Vec::new();
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))?;
        let csv_path = dir.join("harmonics.csv");
        let mut csv = CsvStream::create(&csv_path, &["amplitude_a", "h1_a", "h2_a", "h3_a"])
            .map_err(|e| CliError::io(&csv_path, e))?;
        for r in &sweep.rows {
            csv.row(&[r.amplitude_a, r.h1, r.h2, r.h3])
                .map_err(|e| CliError::io(&csv_path, e))?;
        }
        written.push(csv.finish().map_err(|e| CliError::io(&csv_path, e))?);
        let json_path = dir.join("harmonics.json");
        crate::files::write(
            &json_path,
            serde_json::to_string_pretty(&v).unwrap_or_default() + "\n",
        )
        .map_err(|e| CliError::io(&json_path, e))?;
        written.push(json_path);
        written.extend(crate::plots::harmonics::perfect_amp_components(
            &sweep, dir,
        )?);
    }
    if a.json {
        say!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        match zero {
            Some(z) => say!(
                "perfect amplitude a0 = π/Ω0 = {:.6} A; 2f zero crossing at {:.6} A ({:+.4} % of a0)",
                sweep.perfect_amplitude_a,
                z,
                100.0 * (z / sweep.perfect_amplitude_a - 1.0)
            ),
            None => say!(
                "perfect amplitude a0 = π/Ω0 = {:.6} A; the signed 2f component does not change sign on the grid",
                sweep.perfect_amplitude_a
            ),
        }
        for p in written {
            say!("  wrote {}", p.display());
        }
    }
    Ok(())
}
