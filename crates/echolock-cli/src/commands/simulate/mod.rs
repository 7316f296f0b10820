//! `echolock simulate`: closed-loop spin-rotator runs (default, [`spin_rotator`]),
//! open-loop sawtooth runs ([`open_loop`]) and four-point runs ([`four_point`]).

pub mod four_point;
pub mod open_loop;
pub mod scan;
pub mod spin_rotator;

use crate::config_args::ConfigArgs;
use crate::error::CliError;
use crate::files::{RunOutput, prepare_dir};
use clap::Args;
use echolock_analysis::response::file::ResponseFileContents;
use echolock_core::ResponseModel;
use std::path::{Path, PathBuf};

/// Options of `echolock simulate`.
#[derive(Args, Debug)]
pub struct SimulateArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Measurement method: `spin-rotator` (the closed loop) or `four-point` (a calibration
    /// scan, then repeated four-point sets).
    #[arg(long, value_enum, default_value = "spin-rotator")]
    method: Method,
    /// Drive a fixed-amplitude sawtooth instead of closing the loop.
    #[arg(long)]
    open_loop: bool,
    /// Sawtooth amplitude for `--open-loop` (A); default: the perfect amplitude π/Ω0.
    #[arg(long, allow_negative_numbers = true, value_name = "A")]
    amplitude_a: Option<f64>,
    /// Measure a whole spin-echo scan (`[scan]`: the sample's ISF a·exp(−α t) + c at a list
    /// of spin-echo times, the beam time per point) with `--method`, and fit its ISF; writes
    /// `scan.csv`, `summary.json` and the figure `scan` (no time series).
    #[arg(long)]
    scan: bool,
    /// Simulated time (s); overrides `[run] duration_s`.
    #[arg(long, allow_negative_numbers = true, value_name = "T")]
    duration_s: Option<f64>,
    /// Random seed; overrides `[run] seed`.
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Output folder for the time series, the summary and the figures.
    #[arg(long, value_name = "DIR", default_value = "out/simulate")]
    out: PathBuf,
    /// Print the JSON summary to standard output (and nothing else).
    #[arg(long)]
    json: bool,
    /// Do not write the per-sample time series (the summary and figures are still written).
    #[arg(long)]
    no_series: bool,
    /// Do not draw figures.
    #[arg(long)]
    no_figures: bool,
    /// Apparatus response file (JSON, from `echolock response fit --out DIR`). The
    /// four-point method takes its settling time from it; for the spin-rotator its τ, f1 and
    /// f2 replace the configured response in the lag compensation and
    /// read-out correction.
    #[arg(long, value_name = "FILE.json")]
    response: Option<PathBuf>,
}

/// Measurement method of `echolock simulate`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// The spin-rotator controller, closed loop.
    SpinRotator,
    /// Calibration scan, then four-point sets.
    FourPoint,
}

/// `--duration-s` and `--seed` over the configuration's `[run]`, then the whole
/// configuration validated again.
pub fn apply_overrides(
    config: &mut echolock_runs::Config,
    duration_s: Option<f64>,
    seed: Option<u64>,
) -> Result<(), CliError> {
    if let Some(t) = duration_s {
        if !(t.is_finite() && t > 0.0 && t <= 1e7) {
            return Err(CliError::input(format!(
                "--duration-s = {t}: must be in (0, 1e7] s"
            )));
        }
        config.run.duration_s = t;
    }
    if let Some(s) = seed {
        config.run.seed = s;
    }
    config.validate()?;
    Ok(())
}

/// Run `echolock simulate`.
pub fn run(a: SimulateArgs) -> Result<(), CliError> {
    let mut config = a.config.load()?;
    apply_overrides(&mut config, a.duration_s, a.seed)?;
    if a.open_loop && a.response.is_some() {
        return Err(CliError::input(
            "--response is only used by the closed loop (the spin-rotator's lag compensation and read-out correction), not with --open-loop",
        ));
    }
    if a.scan {
        for (given, what) in [
            (a.open_loop, "--open-loop"),
            (a.amplitude_a.is_some(), "--amplitude-a"),
            (a.response.is_some(), "--response"),
            (
                a.duration_s.is_some(),
                "--duration-s (a scan lasts `[scan]` points × point_time_s)",
            ),
        ] {
            if given {
                return Err(CliError::input(format!("{what} does not apply to --scan")));
            }
        }
        prepare_dir(&a.out)?;
        let out = RunOutput {
            dir: a.out.clone(),
            json: a.json,
            series: false,
            figures: !a.no_figures,
        };
        let resolved = a.out.join("config.toml");
        crate::files::write(&resolved, echolock_runs::config_file::to_toml(&config))
            .map_err(|e| CliError::io(&resolved, e))?;
        let method = match a.method {
            Method::SpinRotator => echolock_runs::compare::Method::SpinRotator,
            Method::FourPoint => echolock_runs::compare::Method::FourPoint,
        };
        return scan::run(&config, method, &out);
    }
    let response = a.response.as_deref().map(read_response).transpose()?;
    let measured = match (a.response.as_deref(), &response) {
        (Some(path), Some(file)) => Some((controller_response(path, file)?, path)),
        _ => None,
    };
    output_size_check(&config, !a.no_series, &a.out)?;
    prepare_dir(&a.out)?;
    let out = RunOutput {
        dir: a.out.clone(),
        json: a.json,
        series: !a.no_series,
        figures: !a.no_figures,
    };
    let resolved = a.out.join("config.toml");
    crate::files::write(&resolved, echolock_runs::config_file::to_toml(&config))
        .map_err(|e| CliError::io(&resolved, e))?;
    if a.method == Method::FourPoint {
        if a.open_loop || a.amplitude_a.is_some() {
            return Err(CliError::input(
                "--open-loop and --amplitude-a drive a sawtooth; they do not apply to --method four-point",
            ));
        }
        let mut config = config;
        if let (Some(path), Some(file)) = (a.response.as_deref(), &response) {
            // The sequencer waits out the measured response after each current step: the
            // shortest wait after which its residual, averaged over the dwell, biases a point
            // by at most 1e-5 of the step, at the slow corner (2σ) of the fit's uncertainties.
            let dwell_s = echolock_runs::controller::wide(config.four_point.dwell_s);
            let settle_s = file
                .four_point_settling_s(dwell_s, 1e-5, 2.0)
                .map_err(|e| CliError::input(format!("{}: {e}", path.display())))?;
            config.four_point.settle_s = settle_s as f32;
        }
        four_point::run(&config, &out)
    } else if a.open_loop {
        open_loop::run(&config, a.amplitude_a, &out)
    } else {
        if a.amplitude_a.is_some() {
            return Err(CliError::input(
                "--amplitude-a is only used with --open-loop (the closed loop finds the amplitude itself; its start is `[controller] initial_amplitude_a`)",
            ));
        }
        spin_rotator::run(&config, measured, &out)
    }
}

/// The response file (`echolock response fit --out DIR` writes `DIR/response.json`); errors
/// name the file (exit code 2).
fn read_response(path: &Path) -> Result<ResponseFileContents, CliError> {
    echolock_analysis::response::file::read(path)
        .map_err(|e| CliError::input(format!("{}: {e}", path.display())))
}

/// The controller's response model (τ, f1, f2) from a response file; errors name the file
/// and the field (exit code 2).
fn controller_response(
    path: &Path,
    file: &ResponseFileContents,
) -> Result<ResponseModel, CliError> {
    echolock_runs::controller::measured_response(&file.response).map_err(|e| {
        CliError::input(format!(
            "{}: `{}` = {}: {}",
            path.display(),
            e.setting.trim_start_matches("response_"),
            e.value,
            e.allowed
        ))
    })
}

/// Bytes per row of `timeseries.csv` and `periods.csv` (measured on the default run: 78 and
/// 147; rounded up).
const SERIES_ROW_BYTES: f64 = 80.0;
const PERIOD_ROW_BYTES: f64 = 150.0;
/// Above this, a run says how much it will write before it starts.
const WARN_BYTES: f64 = 1e9;

/// Estimated sizes of the run's time series and period table (bytes).
fn estimated_output_bytes(config: &echolock_runs::Config, series: bool) -> (f64, f64) {
    let samples = config.run.duration_s * config.run.sample_rate_hz;
    let series_bytes = if series {
        samples / f64::from(config.run.record_every.max(1)) * SERIES_ROW_BYTES
    } else {
        0.0
    };
    let periods = config.run.duration_s * f64::from(config.controller.sawtooth_frequency_hz);
    (series_bytes, periods * PERIOD_ROW_BYTES)
}

/// Warn (standard error) when the run will write more than [`WARN_BYTES`], and refuse it
/// (exit code 2) when that is more than the output's file system has free.
fn output_size_check(
    config: &echolock_runs::Config,
    series: bool,
    out: &Path,
) -> Result<(), CliError> {
    let (series_bytes, period_bytes) = estimated_output_bytes(config, series);
    let total = series_bytes + period_bytes;
    let gb = |b: f64| format!("{:.1} GB", b / 1e9);
    let hint = if series {
        "; --no-series leaves out the time series, `[run] record_every` thins it"
    } else {
        ""
    };
    // The nearest folder that exists: where the outputs will go.
    let mut dir = out.to_path_buf();
    while !dir.exists() {
        if !dir.pop() {
            dir = PathBuf::from(".");
            break;
        }
    }
    if dir.as_os_str().is_empty() {
        dir = PathBuf::from(".");
    }
    let free = nix::sys::statvfs::statvfs(&dir)
        .ok()
        .map(|v| v.blocks_available() as f64 * v.fragment_size() as f64);
    if let Some(free) = free
        && total > free
    {
        return Err(CliError::input(format!(
            "this run would write about {} (timeseries.csv {}, periods.csv {}), more than the {} free in {}{hint}; or shorten --duration-s",
            gb(total),
            gb(series_bytes),
            gb(period_bytes),
            gb(free),
            dir.display()
        )));
    }
    if total > WARN_BYTES {
        eprintln!(
            "echolock: this run will write about {} (timeseries.csv {}, periods.csv {}){hint}",
            gb(total),
            gb(series_bytes),
            gb(period_bytes)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_largest_run_is_estimated_as_measured() {
        let mut c = echolock_runs::Config::default();
        c.run.duration_s = 1e7;
        let (series, periods) = estimated_output_bytes(&c, true);
        // The measurement: 7.5 GB of periods, 770 GB with the series.
        assert!((7e9..8e9).contains(&periods), "{periods}");
        assert!((7.5e11..8.5e11).contains(&(series + periods)), "{series}");
        assert_eq!(estimated_output_bytes(&c, false).0, 0.0);
    }
}
