//! `echolock simulate --method four-point`: a simulated calibration scan of the incoming
//! solenoid, then repeated four-point sets through the raw-code interface
//! (`echolock_runs::four_point`); the summary, the sets, the scan and the figures.

use crate::error::CliError;
use crate::files::{RunOutput, write_json};
use crate::format::num;
use crate::plots;
use crate::progress::Progress;
use crate::table::CsvStream;
use echolock_analysis::four_point::NoiseModel;
use echolock_runs::Config;
use echolock_runs::four_point::{
    Calibration, FourPointObserver, FourPointSample, FourPointSummary, Phase, run_four_point,
};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Streams the measurement's samples to the time series; keeps nothing else.
struct Recorder {
    series: Option<CsvStream>,
    every: u64,
    k: u64,
    error: Option<std::io::Error>,
    progress: Progress,
}

impl FourPointObserver for Recorder {
    fn sample(&mut self, s: &FourPointSample) {
        if s.phase != Phase::Measurement {
            return;
        }
        if let Some(c) = self.series.as_mut() {
            if self.k % self.every == 0 && self.error.is_none() {
                if let Err(e) = c.row(&[
                    s.t_s,
                    s.coil_a,
                    s.detector_a,
                    s.command_a,
                    s.dac_code as f64,
                    s.adc_code as f64,
                ]) {
                    self.error = Some(e);
                }
            }
        }
        self.k += 1;
    }

    fn progress(&mut self, fraction: f64) {
        self.progress.set(fraction);
    }
}

/// Run the four-point simulation into `out`.
pub fn run(config: &Config, output: &RunOutput) -> Result<(), CliError> {
    let out = output.dir.as_path();
    let json_out = output.json;
    let series_path = out.join("timeseries.csv");
    let series = if !output.series {
        None
    } else {
        Some(crate::table::series_csv(&series_path)?)
    };
    let mut rec = Recorder {
        series,
        every: config.run.record_every as u64,
        k: 0,
        error: None,
        progress: Progress::new("four-point"),
    };
    let started = Instant::now();
    let s = run_four_point(config, Calibration::Scan, &mut rec)?;
    let wall = started.elapsed().as_secs_f64();
    rec.progress.finish();
    if let Some(e) = rec.error.take() {
        return Err(CliError::io(&series_path, e));
    }
    let mut written = vec![out.join("summary.json")];
    if let Some(c) = rec.series.take() {
        c.finish().map_err(|e| CliError::io(&series_path, e))?;
        written.push(series_path);
    }
    written.push(write_sets(&s, out)?);
    if let Some(p) = write_scan(&s, out)? {
        written.push(p);
    }
    let v = summary_json(&s, wall, config);
    write_json(&out.join("summary.json"), &v)?;
    if output.figures {
        if let Some(cal) = &s.calibration {
            let i: Vec<f64> = cal.scan.iter().map(|p| p.incoming_a).collect();
            let y: Vec<f64> = cal.scan.iter().map(|p| p.detector_a).collect();
            written.extend(plots::four_point::calibration(
                &i,
                &y,
                &cal.fit,
                "Simulated calibration scan of the incoming solenoid",
                out,
            )?);
        }
        if !s.sets.is_empty() {
            written.extend(plots::four_point::sets(&s, out)?);
        }
    }
    if json_out {
        say!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        let cal = s
            .calibration
            .as_ref()
            .map(|c| {
                format!(
                    "calibration {:.0} s: ω_in = {:.3} ± {:.3} rad/A (true {:.3}), E0 = {:.4} meV · ",
                    c.duration_s,
                    c.fit.omega0_rad_per_a.value,
                    c.fit.omega0_rad_per_a.err,
                    c.true_omega_in_rad_per_a,
                    c.beam.e0_mev.value
                )
            })
            .unwrap_or_default();
        say!(
            "four-point: {cal}{} sets · |P| = {:.4} ± {:.4} (true {:.4}, bias {:+.4}) · δ = {:.4} ± {:.4} rad (true {:.4}) · efficiency vs the §7 limit {:.2} (counting) / {:.2} (incl. settling) · {} samples, {:.0} s simulated in {:.3} s",
            s.sets.len(),
            s.polarisation,
            s.polarisation_std,
            s.true_polarisation,
            s.polarisation_bias,
            s.phase_rad,
            s.phase_std_rad,
            s.true_phase_rad,
            s.efficiency.counting_polarisation,
            s.efficiency.total_polarisation,
            s.samples,
            s.sim_seconds,
            wall
        );
        for p in &written {
            say!("  wrote {}", p.display());
        }
    }
    Ok(())
}

fn write_sets(s: &FourPointSummary, out: &Path) -> Result<PathBuf, CliError> {
    let p = out.join("sets.csv");
    let mut c = CsvStream::create(
        &p,
        &[
            "t_start_s",
            "t_end_s",
            "energy_mev",
            "true_omega_p_rad_per_a",
            "A",
            "B",
            "C",
            "Preal",
            "Pimag",
            "Pmag",
            "phase_rad",
            "A_err",
            "B_err",
            "C_err",
            "Preal_err",
            "Pimag_err",
            "Pmag_err",
            "phase_err_rad",
            "onboard_pmag",
            "onboard_phase_rad",
            "valid",
        ],
    )
    .map_err(|e| CliError::io(&p, e))?;
    for r in &s.sets {
        let e = &r.estimate;
        c.row(&[
            r.t_start_s,
            r.t_end_s,
            r.energy_mev,
            r.true_omega_p_rad_per_a,
            e.a,
            e.b,
            e.c,
            e.p_re,
            e.p_im,
            e.p_mag,
            e.phase_rad,
            e.a_err,
            e.b_err,
            e.c_err,
            e.p_re_err,
            e.p_im_err,
            e.p_mag_err,
            e.phase_err_rad,
            r.onboard.polarisation as f64,
            r.onboard.phase_rad as f64,
            r.onboard.valid as u8 as f64,
        ])
        .map_err(|e| CliError::io(&p, e))?;
    }
    c.finish().map_err(|e| CliError::io(&p, e))?;
    Ok(p)
}

fn write_scan(s: &FourPointSummary, out: &Path) -> Result<Option<PathBuf>, CliError> {
    let Some(cal) = &s.calibration else {
        return Ok(None);
    };
    let p = out.join("calibration.csv");
    let mut c = CsvStream::create(&p, &["I_A", "detector_A", "fit_A", "residual_A"])
        .map_err(|e| CliError::io(&p, e))?;
    for pt in &cal.scan {
        let f = cal.fit.model(pt.incoming_a);
        c.row(&[pt.incoming_a, pt.detector_a, f, pt.detector_a - f])
            .map_err(|e| CliError::io(&p, e))?;
    }
    c.finish().map_err(|e| CliError::io(&p, e))?;
    Ok(Some(p))
}

/// The JSON summary of a four-point run: the spin-rotator's fields plus the calibration,
/// the bias against the truth and the Cramér–Rao bounds.
pub fn summary_json(s: &FourPointSummary, wall_seconds: f64, config: &Config) -> serde_json::Value {
    let cal = s.calibration.as_ref().map(|c| {
        let f = &c.fit;
        json!({
            "duration_s": c.duration_s,
            "points": f.points,
            "omega0_rad_per_a": f.omega0_rad_per_a.value,
            "omega0_rad_per_a_err": f.omega0_rad_per_a.err,
            "sigma_a": num(Some(f.sigma_a.value)),
            "sigma_a_err": num(Some(f.sigma_a.err)),
            "amplitude": f.amplitude.value,
            "amplitude_err": f.amplitude.err,
            "offset": f.offset.value,
            "offset_err": f.offset.err,
            "phase_rad": f.phase_rad.value,
            "phase_rad_err": f.phase_rad.err,
            "e0_mev": c.beam.e0_mev.value,
            "e0_mev_err": c.beam.e0_mev.err,
            "fwhm_mev": num(Some(c.beam.fwhm_mev.value)),
            "fwhm_mev_err": num(Some(c.beam.fwhm_mev.err)),
            "field_integral_ratio": c.field_integral_ratio,
            "true_omega0_rad_per_a": c.true_omega_in_rad_per_a,
            "true_sigma_a": c.true_sigma_in_a,
            "true_e0_mev": c.true_e0_mev,
        })
    });
    let e = &s.efficiency;
    let (noise_model, kappa) = match s.noise_model {
        NoiseModel::White(_) => ("white", None),
        NoiseModel::Shot(k) => ("shot", Some(k)),
    };
    let mut v = json!({
        "method": "four-point",
        "polarisation": s.polarisation,
        "polarisation_std": s.polarisation_std,
        "phase_rad": s.phase_rad,
        "phase_std_rad": s.phase_std_rad,
        "true_polarisation": s.true_polarisation,
        "true_phase_rad": s.true_phase_rad,
        "polarisation_bias": s.polarisation_bias,
        "phase_bias_rad": s.phase_bias_rad,
        "max_segment_polarisation_bias": s.max_segment_polarisation_bias,
        "max_segment_phase_bias_rad": s.max_segment_phase_bias_rad,
        "reported_polarisation_err": s.reported_polarisation_err,
        "reported_phase_err_rad": s.reported_phase_err_rad,
        "sets": s.sets.len(),
        "points": s.currents_a.len(),
        "currents_a": s.currents_a,
        "settle_s": s.settle_s,
        "dwell_s": s.dwell_s,
        "set_duration_s": s.set_duration_s,
        "omega_p_rad_per_a": s.omega_p_rad_per_a,
        "sigma_p_a": s.sigma_p_a,
        "true_omega_p_rad_per_a_start": s.true_omega_p_rad_per_a.0,
        "true_omega_p_rad_per_a_end": s.true_omega_p_rad_per_a.1,
        "energy_mev_start": s.energy_mev.0,
        "energy_mev_end": s.energy_mev.1,
        "noise_model": noise_model,
        "noise_kappa": num(kappa),
        "noise_a": s.noise_a,
        "onboard_max_polarisation_diff": s.onboard_max_polarisation_diff,
    });
    let more = json!({
        "calibration": cal,
        "cramer_rao": {
            "design_polarisation_std": e.design_polarisation_std,
            "design_phase_std_rad": e.design_phase_std_rad,
            "limit_counting_polarisation_std": e.limit_counting_polarisation_std,
            "limit_counting_phase_std_rad": e.limit_counting_phase_std_rad,
            "limit_total_polarisation_std": e.limit_total_polarisation_std,
            "limit_total_phase_std_rad": e.limit_total_phase_std_rad,
            "efficiency_design_polarisation": e.design_polarisation,
            "efficiency_design_phase": e.design_phase,
            "efficiency_counting_polarisation": e.counting_polarisation,
            "efficiency_counting_phase": e.counting_phase,
            "efficiency_total_polarisation": e.total_polarisation,
            "efficiency_total_phase": e.total_phase,
        },
        "invalid_samples": s.invalid_samples,
        "samples": s.samples,
        "sim_seconds": s.sim_seconds,
        "wall_seconds": wall_seconds,
        "seed": config.run.seed,
    });
    if let (Some(a), serde_json::Value::Object(b)) = (v.as_object_mut(), more) {
        a.extend(b);
    }
    v
}
