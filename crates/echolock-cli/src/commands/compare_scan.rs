//! `echolock compare --scan`: both methods measure the spin-echo scan of `[scan]` at equal
//! beam time, over many seeds (`echolock_runs::scan::scan_monte_carlo`): how well each gives
//! the ISF's decay rate α back — bias against the standard error of the mean, spread, and
//! whether the fit's reported half-widths match the spread. The JSON and a markdown table.

use crate::error::CliError;
use crate::format::num;
use echolock_runs::compare::Method;
use echolock_runs::scan::{ScanRow, scan_monte_carlo};
use serde_json::{Value, json};

fn row_json(r: &ScanRow) -> Value {
    let n = |x: f64| num(Some(x));
    json!({
        "method": r.method.name(),
        "runs": r.runs,
        "failed": r.failed,
        "alpha_mean_per_ps": n(r.alpha_mean_per_ps),
        "alpha_std_per_ps": n(r.alpha_std_per_ps),
        "alpha_bias_per_ps": n(r.alpha_bias_per_ps),
        "alpha_bias_in_se": n(r.alpha_bias_in_se),
        "alpha_err_rms_per_ps": n(r.alpha_err_rms_per_ps),
        "alpha_err_over_std": n(r.alpha_err_over_std),
        "a_mean": n(r.a[0]),
        "a_std": n(r.a[1]),
        "a_bias": n(r.a[2]),
        "c_mean": n(r.c[0]),
        "c_std": n(r.c[1]),
        "c_bias": n(r.c[2]),
        "point_z_rms": n(r.point_z_rms),
        "point_z_mean": n(r.point_z_mean),
        "missing_points": r.missing_points,
        "beam_time_s": n(r.beam_time_s),
    })
}

/// The markdown table.
pub fn table(rows: &[ScanRow], config: &echolock_runs::Config) -> String {
    let s = &config.scan;
    let mut t = format!(
        "Spin-echo scan of I(t) = {}·exp(−{} t) + {} at {} spin-echo times ({}–{} ps), {} s of beam per point for either method ({} s per scan; the four-point method spends {} s of it on its calibration scan). α from the ISF fit of |P| weighted by the points' uncertainties. Bias in standard errors of the mean (spread/√runs); reported/spread = rms of the fit's 68 % half-widths over the spread of α (±{:.0} % from the number of runs).\n\n| method | runs | α mean (ps⁻¹) | α spread (ps⁻¹) | α bias (ps⁻¹) | bias / SE | reported / spread | a spread | c spread | point z rms | failed fits |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        s.amplitude,
        s.rate_per_ps,
        s.offset,
        s.spin_echo_times_ps.len(),
        s.spin_echo_times_ps
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min),
        s.spin_echo_times_ps.iter().copied().fold(0.0, f64::max),
        s.point_time_s,
        s.point_time_s * s.spin_echo_times_ps.len() as f64,
        config.calibration.duration_s,
        100.0 / (2.0 * (rows.first().map_or(2, |r| r.runs).max(2) as f64 - 1.0)).sqrt()
    );
    for r in rows {
        t.push_str(&format!(
            "| {} | {} | {:.6e} | {:.3e} | {:+.2e} | {:+.2} | {:.3} | {:.2e} | {:.2e} | {:.3} | {} |\n",
            r.method.name(),
            r.runs,
            r.alpha_mean_per_ps,
            r.alpha_std_per_ps,
            r.alpha_bias_per_ps,
            r.alpha_bias_in_se,
            r.alpha_err_over_std,
            r.a[1],
            r.c[1],
            r.point_z_rms,
            r.failed
        ));
    }
    if let [a, b] = rows {
        t.push_str(&format!(
            "\nα spread, {} / {}: {:.2} (the variance ratio {:.2} is the beam time one method needs over the other's for the same precision).\n",
            a.method.name(),
            b.method.name(),
            a.alpha_std_per_ps / b.alpha_std_per_ps,
            (a.alpha_std_per_ps / b.alpha_std_per_ps).powi(2)
        ));
    }
    t
}

/// Run the scan comparison; returns the rows and the JSON.
pub fn comparison(
    base: &echolock_runs::Config,
    methods: &[Method],
    runs: usize,
    threads: usize,
    progress: &(dyn Fn(f64) + Sync),
) -> Result<(Vec<ScanRow>, Value), CliError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(CliError::failure)?;
    let started = std::time::Instant::now();
    let rows = pool.install(|| scan_monte_carlo(base, methods, runs, progress))?;
    let s = &base.scan;
    let v = json!({
        "scan": {
            "spin_echo_times_ps": s.spin_echo_times_ps,
            "amplitude": s.amplitude,
            "rate_per_ps": s.rate_per_ps,
            "offset": s.offset,
            "point_time_s": s.point_time_s,
            "settle_s": s.settle_s,
        },
        "runs": runs,
        "threads": threads,
        "calibration_s": base.calibration.duration_s,
        "count_rate_per_s": base.noise.count_rate_per_s,
        "wall_seconds": started.elapsed().as_secs_f64(),
        "methods": rows.iter().map(row_json).collect::<Vec<_>>(),
    });
    Ok((rows, v))
}
