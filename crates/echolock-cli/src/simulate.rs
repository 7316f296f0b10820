//! `echolock simulate`: closed-loop spin-rotator runs (default) and open-loop sawtooth runs.

use crate::ConfigArgs;
use crate::error::CliError;
use crate::figs;
use crate::progress::Progress;
use clap::Args;
use echolock_io::table::CsvStream;
use echolock_sim::closed_loop::{LoopPeriod, LoopSample, LoopSummary, Observer, run_closed_loop};
use echolock_sim::open_loop::run_open_loop;
use serde_json::json;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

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
    /// Calibration scan, then four-point sets (`simulate_four_point.rs`).
    FourPoint,
}

fn prepare_out(dir: &Path) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))
}

fn write_json(path: &Path, v: &serde_json::Value) -> Result<(), CliError> {
    let text = serde_json::to_string_pretty(v).map_err(CliError::failure)?;
    std::fs::write(path, text + "\n").map_err(|e| CliError::io(path, e))
}

/// `Option<f64>` as JSON (null for None or non-finite).
pub fn num(x: Option<f64>) -> serde_json::Value {
    match x {
        Some(v) if v.is_finite() => json!(v),
        _ => serde_json::Value::Null,
    }
}

/// Run `echolock simulate`.
pub fn run(a: SimulateArgs) -> Result<(), CliError> {
    let mut config = a.config.load()?;
    if let Some(t) = a.duration_s {
        if !(t.is_finite() && t > 0.0 && t <= 1e7) {
            return Err(CliError::input(format!(
                "--duration-s = {t}: must be in (0, 1e7] s"
            )));
        }
        config.run.duration_s = t;
    }
    if let Some(s) = a.seed {
        config.run.seed = s;
    }
    config.validate()?;
    if a.open_loop && a.response.is_some() {
        return Err(CliError::input(
            "--response is only used by the closed loop (the spin-rotator's lag compensation and read-out correction), not with --open-loop",
        ));
    }
    let response = a
        .response
        .as_deref()
        .map(crate::response_file::load)
        .transpose()?;
    prepare_out(&a.out)?;
    let resolved = a.out.join("config.toml");
    std::fs::write(&resolved, echolock_io::config_file::to_toml(&config))
        .map_err(|e| CliError::io(&resolved, e))?;
    if a.method == Method::FourPoint {
        if a.open_loop || a.amplitude_a.is_some() {
            return Err(CliError::input(
                "--open-loop and --amplitude-a drive a sawtooth; they do not apply to --method four-point",
            ));
        }
        let mut config = config;
        if let Some(path) = a.response.as_deref() {
            // The sequencer waits out the measured response after each current step.
            config.four_point.settle_s =
                crate::response_file::four_point_settle_s(path, config.four_point.dwell_s)?;
        }
        crate::simulate_four_point::run(&config, &a.out, a.json, a.no_series, a.no_figures)
    } else if a.open_loop {
        open_loop(&a, &config)
    } else {
        if a.amplitude_a.is_some() {
            return Err(CliError::input(
                "--amplitude-a is only used with --open-loop (the closed loop finds the amplitude itself; its start is `[controller] initial_amplitude_a`)",
            ));
        }
        closed_loop(&a, &config, response)
    }
}

fn open_loop(a: &SimulateArgs, config: &echolock_sim::Config) -> Result<(), CliError> {
    let a0 = echolock_sim::Instrument::new(config)?.perfect_amplitude_a();
    let amplitude = a.amplitude_a.unwrap_or(a0);
    if !(amplitude.is_finite() && amplitude > 0.0) {
        return Err(CliError::input(format!(
            "--amplitude-a = {amplitude}: must be > 0 (A)"
        )));
    }
    let limit = config.coil_driver.current_limit_a;
    if amplitude > limit {
        return Err(CliError::input(format!(
            "--amplitude-a = {amplitude}: must not exceed the driver's current limit `[coil_driver] current_limit_a` = {limit} A"
        )));
    }
    let duration = config.run.duration_s;
    let series_path = a.out.join("timeseries.csv");
    let mut csv = if a.no_series {
        None
    } else {
        Some(crate::simulate::series_csv(&series_path)?)
    };
    let keep = (5.0 * config.run.sample_rate_hz / config.controller.sawtooth_frequency_hz) as usize;
    let mut window: Vec<(f64, f64, f64)> = Vec::with_capacity(keep);
    let every = config.run.record_every as u64;
    let mut k = 0u64;
    let mut write_err: Option<std::io::Error> = None;
    let progress = Progress::new("simulate");
    let started = Instant::now();
    let summary = run_open_loop(
        config,
        amplitude,
        duration,
        |s| {
            if window.len() < keep {
                window.push((s.t_s, s.coil_a, s.detector_a));
            }
            if let Some(c) = csv.as_mut() {
                if k % every == 0 && write_err.is_none() {
                    if let Err(e) = c.row(&[
                        s.t_s,
                        s.coil_a,
                        s.detector_a,
                        s.command_a,
                        s.dac_code as f64,
                        s.adc_code as f64,
                    ]) {
                        write_err = Some(e);
                    }
                }
            }
            k += 1;
        },
        |f| progress.set(f),
    )?;
    progress.finish();
    let wall = started.elapsed().as_secs_f64();
    if let Some(e) = write_err {
        return Err(CliError::io(&series_path, e));
    }
    if let Some(c) = csv {
        c.finish().map_err(|e| CliError::io(&series_path, e))?;
    }
    let h = summary.harmonics;
    let c1 = h[1];
    let signed2 = if c1.norm() > 0.0 {
        (h[2] * c1.conj()).re / c1.norm()
    } else {
        0.0
    };
    let v = json!({
        "method": "open-loop",
        "amplitude_a": summary.amplitude_a,
        "perfect_amplitude_a": summary.perfect_amplitude_a,
        "amplitude_ratio": summary.amplitude_a / summary.perfect_amplitude_a,
        "mean_detector_a": 0.5 * h[0].re,
        "h1_a": h[1].norm(),
        "h2_a": h[2].norm(),
        "h2_projected_a": signed2,
        "h3_a": h[3].norm(),
        "phase_1f_rad": -h[1].arg(),
        "samples": summary.samples,
        "sim_seconds": summary.sim_seconds,
        "wall_seconds": wall,
    });
    write_json(&a.out.join("summary.json"), &v)?;
    let mut written = vec![a.out.join("summary.json")];
    if !a.no_series {
        written.push(series_path);
    }
    if !a.no_figures {
        written.extend(figs::figure3(
            &window,
            amplitude,
            summary.perfect_amplitude_a,
            &a.out,
        )?);
    }
    report(a.json, &v, &written, || {
        format!(
            "open-loop sawtooth: a = {:.4} A (a/a0 = {:.4}); 1f {:.3e} A, 2f {:.3e} A, 3f {:.3e} A; {} samples in {:.3} s wall",
            summary.amplitude_a,
            summary.amplitude_a / summary.perfect_amplitude_a,
            h[1].norm(),
            h[2].norm(),
            h[3].norm(),
            summary.samples,
            wall
        )
    });
    Ok(())
}

fn report(
    json_out: bool,
    v: &serde_json::Value,
    written: &[PathBuf],
    line: impl FnOnce() -> String,
) {
    if json_out {
        say!("{}", serde_json::to_string_pretty(v).unwrap_or_default());
    } else {
        say!("{}", line());
        for p in written {
            say!("  wrote {}", p.display());
        }
    }
}

/// Keeps what the figures need, bounded, and streams the CSV files.
struct Recorder {
    series: Option<CsvStream>,
    periods_csv: Option<CsvStream>,
    every: u64,
    k: u64,
    periods: Vec<LoopPeriod>,
    stride: usize,
    seen_periods: usize,
    window: VecDeque<LoopSample>,
    window_len: usize,
    error: Option<(PathBuf, std::io::Error)>,
    progress: Progress,
}

const MAX_KEPT_PERIODS: usize = 20_000;

impl Observer for Recorder {
    fn sample(&mut self, s: &LoopSample) {
        if self.window.len() == self.window_len {
            self.window.pop_front();
        }
        self.window.push_back(*s);
        if let Some(c) = self.series.as_mut() {
            if self.k % self.every == 0 && self.error.is_none() {
                let row = [
                    s.t_s,
                    s.coil_a,
                    s.detector_a,
                    s.command_a,
                    s.dac_code as f64,
                    s.adc_code as f64,
                ];
                if let Err(e) = c.row(&row) {
                    self.error = Some((PathBuf::from("timeseries.csv"), e));
                }
            }
        }
        self.k += 1;
    }

    fn period(&mut self, p: &LoopPeriod) {
        if let Some(c) = self.periods_csv.as_mut() {
            if self.error.is_none() {
                let row = [
                    p.t_s,
                    p.amplitude_a,
                    p.perfect_amplitude_a,
                    p.error,
                    p.polarisation,
                    p.phase_rad,
                    p.offset_v,
                    p.locked as u8 as f64,
                    p.holding as u8 as f64,
                    p.valid as u8 as f64,
                    p.energy_mev,
                    p.nozzle_k,
                ];
                if let Err(e) = c.row(&row) {
                    self.error = Some((PathBuf::from("periods.csv"), e));
                }
            }
        }
        // Keep a bounded, evenly thinned record for the figures.
        if self.seen_periods % self.stride == 0 {
            self.periods.push(*p);
            if self.periods.len() >= MAX_KEPT_PERIODS {
                let thinned: Vec<LoopPeriod> = self.periods.iter().step_by(2).copied().collect();
                self.periods = thinned;
                self.stride *= 2;
            }
        }
        self.seen_periods += 1;
    }

    fn progress(&mut self, fraction: f64) {
        self.progress.set(fraction);
    }
}

fn closed_loop(
    a: &SimulateArgs,
    config: &echolock_sim::Config,
    response: Option<echolock_core::response::ResponseModel>,
) -> Result<(), CliError> {
    let series_path = a.out.join("timeseries.csv");
    let periods_path = a.out.join("periods.csv");
    let series = if a.no_series {
        None
    } else {
        Some(crate::simulate::series_csv(&series_path)?)
    };
    let periods_csv = CsvStream::create(
        &periods_path,
        &[
            "t_s",
            "amplitude_a",
            "perfect_amplitude_a",
            "error",
            "polarisation",
            "phase_rad",
            "offset_v",
            "locked",
            "holding",
            "valid",
            "energy_mev",
            "nozzle_k",
        ],
    )
    .map_err(|e| CliError::io(&periods_path, e))?;
    let window_len =
        (config.run.sample_rate_hz / config.controller.sawtooth_frequency_hz) as usize * 3;
    let mut rec = Recorder {
        series,
        periods_csv: Some(periods_csv),
        every: config.run.record_every as u64,
        k: 0,
        periods: Vec::new(),
        stride: 1,
        seen_periods: 0,
        window: VecDeque::with_capacity(window_len),
        window_len,
        error: None,
        progress: Progress::new("simulate"),
    };
    let started = Instant::now();
    let summary = run_closed_loop(config, response, &mut rec)?;
    let wall = started.elapsed().as_secs_f64();
    rec.progress.finish();
    if let Some((name, e)) = rec.error.take() {
        return Err(CliError::io(&a.out.join(name), e));
    }
    if let Some(c) = rec.series.take() {
        c.finish().map_err(|e| CliError::io(&series_path, e))?;
    }
    if let Some(c) = rec.periods_csv.take() {
        c.finish().map_err(|e| CliError::io(&periods_path, e))?;
    }
    let mut v = summary_json(&summary, wall, config);
    v["response"] = match (&a.response, response) {
        (Some(p), Some(r)) => json!({
            "source": p.display().to_string(),
            "tau_s": r.tau_s, "f1_hz": r.f1_hz, "f2_hz": r.f2_hz,
        }),
        _ => json!(match config.controller.response {
            echolock_sim::config::ResponseSource::Configured => "configured",
            echolock_sim::config::ResponseSource::None => "none",
        }),
    };
    write_json(&a.out.join("summary.json"), &v)?;
    let mut written = vec![a.out.join("summary.json"), periods_path];
    if !a.no_series {
        written.push(series_path);
    }
    if !a.no_figures {
        let window: Vec<LoopSample> = rec.window.iter().copied().collect();
        written.extend(figs::closed_loop_figures(
            &rec.periods,
            &window,
            &summary,
            config,
            None,
            &a.out,
        )?);
    }
    report(a.json, &v, &written, || {
        format!(
            "spin-rotator: lock {} · a = {:.4} A (a0 {:.4} A, jitter {:.2} %) · |P| = {:.4} ± {:.4} (true {:.4}) · δ = {:.4} ± {:.4} rad (true {:.4}) · {} samples, {:.1} s simulated in {:.3} s",
            summary
                .lock_time_s
                .map(|t| format!("after {t:.1} s"))
                .unwrap_or_else(|| "never".into()),
            summary.final_amplitude_a,
            summary.perfect_amplitude_a,
            100.0 * summary.amplitude_jitter,
            summary.polarisation,
            summary.polarisation_std,
            summary.true_polarisation,
            summary.phase_rad,
            summary.phase_std_rad,
            summary.true_phase_rad,
            summary.samples,
            summary.sim_seconds,
            wall
        )
    });
    Ok(())
}

/// The JSON summary of a closed-loop run.
pub fn summary_json(
    s: &LoopSummary,
    wall_seconds: f64,
    config: &echolock_sim::Config,
) -> serde_json::Value {
    json!({
        "method": "spin-rotator",
        "error_detector": match config.controller.error_detector {
            echolock_sim::config::DetectorKind::Paper => "paper",
            echolock_sim::config::DetectorKind::PhaseReferenced => "phase-referenced",
        },
        "perfect_amplitude_a": s.perfect_amplitude_a,
        "final_amplitude_a": s.final_amplitude_a,
        "lock_time_s": num(s.lock_time_s),
        "controller_lock_time_s": num(s.controller_lock_time_s),
        "amplitude_jitter": s.amplitude_jitter,
        "amplitude_bias": s.amplitude_bias,
        "max_amplitude_error_after_lock": s.max_amplitude_error,
        "polarisation": s.polarisation,
        "polarisation_std": s.polarisation_std,
        "phase_rad": s.phase_rad,
        "phase_std_rad": s.phase_std_rad,
        "true_polarisation": s.true_polarisation,
        "true_phase_rad": s.true_phase_rad,
        "readout_periods": s.quarter_periods,
        "samples": s.samples,
        "periods": s.periods,
        "invalid_samples": s.invalid_samples,
        "sim_seconds": s.sim_seconds,
        "wall_seconds": wall_seconds,
        "seed": config.run.seed,
    })
}

/// The per-sample time series of a simulated run, `timeseries.csv`: one row per sample,
/// streamed.
pub fn series_csv(path: &std::path::Path) -> Result<CsvStream, CliError> {
    CsvStream::create(
        path,
        &[
            "t_s",
            "coil_a",
            "detector_a",
            "command_a",
            "dac_code",
            "adc_code",
        ],
    )
    .map_err(|e| CliError::io(path, e))
}
