//! `echolock simulate --scan`: a whole spin-echo scan of a sample with a decaying ISF
//! (`[scan]`) on the simulated instrument, with either method (`echolock_runs::scan`), and
//! its ISF fit; `scan.csv` (one row per point), `summary.json` and the figure `scan`.

use crate::error::CliError;
use crate::files::{RunOutput, write_json};
use crate::format::num;
use crate::progress::Progress;
use echolock_runs::Config;
use echolock_runs::compare::Method;
use echolock_runs::scan::{ScanRun, fit_scan_run, run_scan};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Run the scan into `output`.
pub fn run(config: &Config, method: Method, output: &RunOutput) -> Result<(), CliError> {
    let out = output.dir.as_path();
    let progress = Progress::new(&format!("scan ({})", method.name()));
    let started = Instant::now();
    let bar = progress.clone();
    let r = run_scan(config, method, Box::new(move |f| bar.set(f)))?;
    progress.finish();
    let wall = started.elapsed().as_secs_f64();
    let missing: Vec<String> = r
        .points
        .iter()
        .enumerate()
        .filter(|(_, p)| !p.polarisation.is_finite())
        .map(|(k, p)| format!("{} ({} ps)", k + 1, p.spin_echo_time_ps))
        .collect();
    let (data, fit) = fit_scan_run(&r).map_err(|e| {
        CliError::failure(format!(
            "the scan's ISF fit failed: {e}{}",
            if missing.is_empty() {
                String::new()
            } else {
                format!(
                    " (points without an estimate: {}; the spin-rotator had not locked yet, or `[scan] point_time_s` leaves too little time per point)",
                    missing.join(", ")
                )
            }
        ))
    })?;
    let mut written = vec![write_points(&r, out)?];
    let v = json!({
        "method": method.name(),
        "points": r.points.len(),
        "points_without_estimate": missing,
        "beam_time_s": r.beam_time_s,
        "calibration_s": r.calibration_s,
        "point_time_s": r.point_time_s,
        "settle_s": config.scan.settle_s,
        "lock_time_s": num(r.lock_time_s),
        "truth": {
            "a": r.truth.a,
            "alpha_per_ps": r.truth.alpha_per_ps,
            "c": r.truth.c,
            "isf_to_polarisation": r.truth.factor,
        },
        "fit": crate::commands::isf::fit_json(&fit),
        "seed": config.run.seed,
        "wall_s": wall,
    });
    let summary = out.join("summary.json");
    write_json(&summary, &v)?;
    written.insert(0, summary);
    if output.figures {
        written.extend(crate::plots::isf::scan(&data, &fit, &r, out)?);
    }
    let rate = fit.fit.rate();
    crate::out::report(output.json, &v, &written, || {
        let rate_text = match rate.half_width {
            Some(e) => crate::format::pm(rate.value, e),
            None => format!("{:.6} (on a bound)", rate.value),
        };
        let lock = match (method, r.lock_time_s) {
            (Method::SpinRotator, Some(t)) => format!(" · locked at {t:.1} s"),
            (Method::SpinRotator, None) => " · never locked".into(),
            (Method::FourPoint, _) => format!(" · calibration {:.0} s", r.calibration_s),
        };
        format!(
            "scan ({}): {} points, {:.0} s of beam{lock} · α = {rate_text} ps⁻¹ (true {}) · a = {} (true {:.4}) · c = {} (true {:.4}) · {:.2} s",
            method.name(),
            r.points.len(),
            r.beam_time_s,
            r.truth.alpha_per_ps,
            param(&fit.fit, "a"),
            r.truth.a,
            param(&fit.fit, "c"),
            r.truth.c,
            wall
        )
    });
    Ok(())
}

fn param(f: &echolock_analysis::isf::IsfFit, name: &str) -> String {
    match f.get(name) {
        Some(p) => match p.half_width {
            Some(e) => crate::format::pm(p.value, e),
            None => format!("{:.5} (on a bound)", p.value),
        },
        None => "—".into(),
    }
}

fn write_points(r: &ScanRun, out: &Path) -> Result<PathBuf, CliError> {
    let p = out.join("scan.csv");
    let mut c = crate::table::CsvStream::create(
        &p,
        &[
            "spin_echo_time_ps",
            "isf",
            "true_polarisation",
            "polarisation",
            "polarisation_err",
            "true_phase_rad",
            "phase_rad",
            "phase_err_rad",
            "measurement_s",
            "blocks",
        ],
    )
    .map_err(|e| CliError::io(&p, e))?;
    for q in &r.points {
        c.row(&[
            q.spin_echo_time_ps,
            q.isf,
            q.true_polarisation,
            q.polarisation,
            q.polarisation_err,
            q.true_phase_rad,
            q.phase_rad,
            q.phase_err_rad,
            q.measurement_s,
            q.blocks as f64,
        ])
        .map_err(|e| CliError::io(&p, e))?;
    }
    c.finish().map_err(|e| CliError::io(&p, e))
}
