//! `echolock simulate --open-loop`: a fixed-amplitude sawtooth drives the instrument
//! (`fig:figure3`); the harmonics of the detector signal, the time series and the figure.

use crate::error::CliError;
use crate::files::{RunOutput, write_json};
use crate::out::report;
use crate::plots;
use crate::progress::Progress;
use echolock_runs::Config;
use echolock_runs::open_loop::run_open_loop;
use serde_json::json;
use std::time::Instant;

/// Run the open-loop simulation into `out`; `amplitude_a` is the sawtooth's (default: π/Ω0).
pub fn run(config: &Config, amplitude_a: Option<f64>, out: &RunOutput) -> Result<(), CliError> {
    let a0 = config.new_instrument()?.perfect_amplitude_a();
    let amplitude = amplitude_a.unwrap_or(a0);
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
    let series_path = out.dir.join("timeseries.csv");
    let mut csv = if !out.series {
        None
    } else {
        Some(crate::table::series_csv(&series_path)?)
    };
    let keep =
        (5.0 * config.run.sample_rate_hz / config.controller.sawtooth_frequency_hz as f64) as usize;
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
    write_json(&out.dir.join("summary.json"), &v)?;
    let mut written = vec![out.dir.join("summary.json")];
    if out.series {
        written.push(series_path);
    }
    if out.figures {
        written.extend(plots::closed_loop::figure3(
            &window,
            amplitude,
            summary.perfect_amplitude_a,
            &out.dir,
        )?);
    }
    report(out.json, &v, &written, || {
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
