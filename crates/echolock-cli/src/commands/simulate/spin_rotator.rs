//! `echolock simulate` (the default): the spin-rotator closed loop; the summary, the
//! per-period and per-sample series, and the figures.

use crate::error::CliError;
use crate::files::{RunOutput, write_json};
use crate::format::num;
use crate::out::report;
use crate::plots;
use crate::progress::Progress;
use crate::table::CsvStream;
use echolock_core::ResponseModel;
use echolock_runs::Config;
use echolock_runs::closed_loop::{LoopPeriod, LoopSample, LoopSummary, Observer, run_closed_loop};
use serde_json::json;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The columns of `periods.csv`, one row per sawtooth period.
pub const PERIOD_COLUMNS: [&str; 17] = [
    "t_s",
    "amplitude_a",
    "centre_offset_a",
    "perfect_amplitude_a",
    "amplitude_estimate_a",
    "amplitude_uncertainty_rel",
    "amplitude_error",
    "error",
    "polarisation",
    "phase_rad",
    "offset_v",
    "tracking",
    "locked",
    "holding",
    "valid",
    "energy_mev",
    "nozzle_k",
];

/// A row of `periods.csv` ([`PERIOD_COLUMNS`]).
pub fn period_row(p: &LoopPeriod) -> [f64; PERIOD_COLUMNS.len()] {
    [
        p.t_s,
        p.amplitude_a,
        p.centre_offset_a,
        p.perfect_amplitude_a,
        p.amplitude_estimate_a,
        p.amplitude_uncertainty_rel,
        p.amplitude_error,
        p.error,
        p.polarisation,
        p.phase_rad,
        p.offset_v,
        p.tracking as u8 as f64,
        p.locked as u8 as f64,
        p.holding as u8 as f64,
        p.valid as u8 as f64,
        p.energy_mev,
        p.nozzle_k,
    ]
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
                if let Err(e) = c.row(&crate::table::sample_row(s)) {
                    self.error = Some((PathBuf::from("timeseries.csv"), e));
                }
            }
        }
        self.k += 1;
    }

    fn period(&mut self, p: &LoopPeriod) {
        if let Some(c) = self.periods_csv.as_mut() {
            if self.error.is_none() {
                if let Err(e) = c.row(&period_row(p)) {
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

/// Run the closed-loop simulation into `out`; `response` is a measured apparatus response
/// (from `response_file`) that replaces the configured one.
pub fn run(
    config: &Config,
    response: Option<(ResponseModel, &Path)>,
    out: &RunOutput,
) -> Result<(), CliError> {
    let series_path = out.dir.join("timeseries.csv");
    let periods_path = out.dir.join("periods.csv");
    let series = if !out.series {
        None
    } else {
        Some(crate::table::series_csv(&series_path)?)
    };
    let periods_csv = CsvStream::create(&periods_path, &PERIOD_COLUMNS)
        .map_err(|e| CliError::io(&periods_path, e))?;
    let window_len =
        (config.run.sample_rate_hz / config.controller.sawtooth_frequency_hz as f64) as usize * 3;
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
    let summary = run_closed_loop(config, response.map(|(r, _)| r), &mut rec)?;
    let wall = started.elapsed().as_secs_f64();
    rec.progress.finish();
    if let Some((name, e)) = rec.error.take() {
        return Err(CliError::io(&out.dir.join(name), e));
    }
    if let Some(c) = rec.series.take() {
        c.finish().map_err(|e| CliError::io(&series_path, e))?;
    }
    if let Some(c) = rec.periods_csv.take() {
        c.finish().map_err(|e| CliError::io(&periods_path, e))?;
    }
    let mut v = summary_json(&summary, wall, config);
    v["response"] = response_json(response, config);
    let none = summary.quarter_periods == 0;
    if none {
        // Nothing was measured (issue 18): refused, not |P| = 0 ± 0; no output is written.
        return Err(CliError::input(format!(
            "spin-rotator: no valid period in the last quarter of the run, so |P| and δ were not measured (lock {}, {} of {} samples saturated or invalid): run longer (the loop reads out once tracking) or keep the signal inside the ADC's range",
            summary
                .lock_time_s
                .map(|t| format!("after {t:.1} s"))
                .unwrap_or_else(|| "never".into()),
            summary.invalid_samples,
            summary.samples,
        )));
    }
    write_json(&out.dir.join("summary.json"), &v)?;
    let mut written = vec![out.dir.join("summary.json"), periods_path];
    if out.series {
        written.push(series_path);
    }
    if out.figures {
        let window: Vec<LoopSample> = rec.window.iter().copied().collect();
        written.extend(plots::closed_loop::closed_loop_figures(
            &rec.periods,
            &window,
            &summary,
            config,
            None,
            &out.dir,
        )?);
    }
    report(out.json, &v, &written, || {
        if none {
            return format!(
                "spin-rotator: no valid period in the last quarter of the run: |P| and δ not measured (lock {}, {} samples, {:.1} s simulated)",
                summary
                    .lock_time_s
                    .map(|t| format!("after {t:.1} s"))
                    .unwrap_or_else(|| "never".into()),
                summary.samples,
                summary.sim_seconds
            );
        }
        format!(
            "spin-rotator: lock {}{} · a = {:.4} A (a0 {:.4} A, jitter {:.2} %) · |P| = {:.4} ± {:.4} (true {:.4}) · δ = {:.4} ± {:.4} rad (true {:.4}) · {} samples, {:.1} s simulated in {:.3} s",
            summary
                .lock_time_s
                .map(|t| format!("after {t:.1} s"))
                .unwrap_or_else(|| "never".into()),
            summary
                .information_lock_time_s
                .map(|t| format!(" (information limit {t:.1} s)"))
                .unwrap_or_default(),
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
pub fn summary_json(s: &LoopSummary, wall_seconds: f64, config: &Config) -> serde_json::Value {
    let mut v = json!({
        "method": "spin-rotator",
        "error_detector": config.controller.error_detector.word(),
        "perfect_amplitude_a": s.perfect_amplitude_a,
        "final_amplitude_a": s.final_amplitude_a,
        "lock_time_s": num(s.lock_time_s),
        "controller_lock_time_s": num(s.controller_lock_time_s),
        "information_lock_time_s": num(s.information_lock_time_s),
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
    });
    // No valid period in the last quarter (issue 18): |P| and δ were not measured, not 0 ± 0.
    if s.quarter_periods == 0 {
        for k in [
            "polarisation",
            "polarisation_std",
            "phase_rad",
            "phase_std_rad",
        ] {
            v[k] = serde_json::Value::Null;
        }
        v["note"] = json!("no valid period in the last quarter of the run: |P| and δ not measured");
    }
    v
}

/// The summary's `response`: the measured response file's τ, f1, f2 (and its path), or the
/// configured `[controller] response` word.
pub fn response_json(
    response: Option<(ResponseModel, &Path)>,
    config: &Config,
) -> serde_json::Value {
    match response {
        Some((r, p)) => json!({
            "source": p.display().to_string(),
            "tau_s": r.tau_s, "f1_hz": r.f1_hz, "f2_hz": r.f2_hz,
        }),
        None => json!(config.controller.response.word()),
    }
}
