//! Figures of the four-point method: a calibration scan with its fit and residuals, and the
//! polarisation and phase of a run of four-point sets against the simulator's truth.

use crate::error::CliError;
use crate::files::save;
use echolock_analysis::calibration::CalibrationFit;
use echolock_plot::{Figure, Mark, Panel, Reference, Series};
use echolock_runs::four_point::{FourPointSummary, SetRecord};
use std::path::{Path, PathBuf};

/// `calibration`: the scan, the fitted `C + A e^{−I²/2σ²} cos(ωI + φ)` and the residuals.
pub fn calibration(
    currents_a: &[f64],
    readings_a: &[f64],
    fit: &CalibrationFit,
    title: &str,
    dir: &Path,
) -> Result<Vec<PathBuf>, CliError> {
    // Currents in mA when the scan is small (solenoid trims), A otherwise.
    let span = currents_a.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let (xs, xunit) = if span < 0.5 { (1e3, "mA") } else { (1.0, "A") };
    let ys = 1e9;
    let data: Vec<(f64, f64)> = currents_a
        .iter()
        .zip(readings_a)
        .map(|(&i, &y)| (i * xs, y * ys))
        .collect();
    let lo = currents_a.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = currents_a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let n = 2000;
    let curve: Vec<(f64, f64)> = (0..=n)
        .map(|k| {
            let i = lo + (hi - lo) * k as f64 / n as f64;
            (i * xs, fit.model(i) * ys)
        })
        .collect();
    let resid: Vec<(f64, f64)> = currents_a
        .iter()
        .zip(readings_a)
        .map(|(&i, &y)| (i * xs, (y - fit.model(i)) * 1e12))
        .collect();
    let sigma = if fit.sigma_a.value.is_finite() {
        format!("σ = {:.5} ± {:.5} A", fit.sigma_a.value, fit.sigma_a.err)
    } else {
        "no envelope".to_string()
    };
    let fig = Figure::new(
        &format!(
            "{title}: ω = {:.4} ± {:.4} rad/A, {sigma}",
            fit.omega0_rad_per_a.value, fit.omega0_rad_per_a.err
        ),
        vec![
            Panel {
                x_label: format!("coil current ({xunit})"),
                y_label: "detector current (nA)".into(),
                series: vec![
                    Series::points("scan", data, 0),
                    Series::line("fit", curve, 1),
                ],
                ..Default::default()
            },
            Panel {
                x_label: format!("coil current ({xunit})"),
                y_label: "residual (pA)".into(),
                series: vec![Series::points(
                    &format!("data − fit (rms {:.3} pA)", fit.rms_residual * 1e12),
                    resid,
                    0,
                )],
                hlines: vec![Reference {
                    value: 0.0,
                    label: String::new(),
                }],
                ..Default::default()
            },
        ],
    );
    Ok(save(&fig, dir, "calibration")?)
}

/// `fourpointsets`: |P| and δ of every set with their uncertainties and the truth, and,
/// when the beam energy changes, Ω_p(t)/Ω_p(calibration).
pub fn sets(s: &FourPointSummary, dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    let t = |r: &echolock_runs::four_point::SetRecord| 0.5 * (r.t_start_s + r.t_end_s);
    let pol: Vec<(f64, f64)> = s.sets.iter().map(|r| (t(r), r.estimate.p_mag)).collect();
    let pol_err: Vec<f64> = s.sets.iter().map(|r| r.estimate.p_mag_err).collect();
    let ph: Vec<(f64, f64)> = s
        .sets
        .iter()
        .map(|r| (t(r), r.estimate.phase_rad))
        .collect();
    let ph_err: Vec<f64> = s.sets.iter().map(|r| r.estimate.phase_err_rad).collect();
    let mut panels = vec![
        Panel {
            x_label: "time (s)".into(),
            y_label: "|P|".into(),
            series: vec![Series {
                label: "|P| per four-point set".into(),
                points: pol,
                mark: Mark::ErrorBars(pol_err),
                color: 0,
            }],
            hlines: vec![Reference {
                value: s.true_polarisation,
                label: format!("true |P| = {:.4}", s.true_polarisation),
            }],
            ..Default::default()
        },
        Panel {
            x_label: "time (s)".into(),
            y_label: "phase δ (rad)".into(),
            series: vec![Series {
                label: "δ per four-point set".into(),
                points: ph,
                mark: Mark::ErrorBars(ph_err),
                color: 1,
            }],
            hlines: vec![Reference {
                value: s.true_phase_rad,
                label: format!("true δ = {:.4} rad", s.true_phase_rad),
            }],
            ..Default::default()
        },
    ];
    if s.energy_mev.0 != s.energy_mev.1 {
        panels.push(Panel {
            x_label: "time (s)".into(),
            y_label: "Ω_p(t) / Ω_p used".into(),
            series: vec![Series::line(
                "true rotation constant / calibrated",
                s.sets
                    .iter()
                    .map(|r| (t(r), r.true_omega_p_rad_per_a / s.omega_p_rad_per_a))
                    .collect(),
                2,
            )],
            hlines: vec![Reference {
                value: 1.0,
                label: String::new(),
            }],
            ..Default::default()
        });
    }
    let fig = Figure::new(
        &format!(
            "Four-point method: |P| = {:.4} ± {:.4} (true {:.4}), δ = {:.4} ± {:.4} rad (true {:.4})",
            s.polarisation,
            s.polarisation_std,
            s.true_polarisation,
            s.phase_rad,
            s.phase_std_rad,
            s.true_phase_rad
        ),
        panels,
    );
    Ok(save(&fig, dir, "fourpointsets")?)
}

/// `FourPoint` (paper `fig:FourPoint`): the settled means of one set at its phase-coil
/// currents on the noiseless echo curve of `inst` (detector current against coil current),
/// with the set's fitted `e^{−I²/2σ²}[A cos ΩI + B sin ΩI] + C`.
pub fn echo_points(
    inst: &echolock_sim::Instrument,
    set: &SetRecord,
    s: &FourPointSummary,
    dir: &Path,
) -> Result<Vec<PathBuf>, CliError> {
    let n = set.onboard.points as usize;
    let volts_per_a = inst.electrometer_v_per_a();
    let pts: Vec<(f64, f64)> = set.onboard.currents_a[..n]
        .iter()
        .zip(&set.onboard.means[..n])
        .map(|(&i, &v)| (i as f64, v as f64 / volts_per_a * 1e9))
        .collect();
    let lo = pts.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let hi = pts.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let period = core::f64::consts::TAU / s.omega_p_rad_per_a.abs();
    let (a, b) = (lo - 0.75 * period, hi + 0.75 * period);
    let m = 1000;
    let grid: Vec<f64> = (0..=m).map(|k| a + (b - a) * k as f64 / m as f64).collect();
    let truth: Vec<(f64, f64)> = grid
        .iter()
        .map(|&i| (i, inst.noiseless_intensity_a(i) * 1e9))
        .collect();
    let (w, f) = (s.omega_p_rad_per_a, &set.fit);
    let sigma = s.sigma_p_a;
    let fitted: Vec<(f64, f64)> = grid
        .iter()
        .map(|&i| {
            let env = if sigma.is_finite() {
                (-0.5 * (i / sigma).powi(2)).exp()
            } else {
                1.0
            };
            (
                i,
                (env * (f.a * (w * i).cos() + f.b * (w * i).sin()) + f.c) * 1e9,
            )
        })
        .collect();
    let fig = Figure::new(
        &format!(
            "Four-point method: one set of {n} points a quarter period apart (Ω_p = {:.4} rad/A)",
            s.omega_p_rad_per_a
        ),
        vec![Panel {
            x_label: "phase-coil current (A)".into(),
            y_label: "detector current (nA)".into(),
            series: vec![
                Series::line("echo curve (noiseless model)", truth, 0),
                Series {
                    label: "the set's fitted sinusoid".into(),
                    points: fitted,
                    mark: Mark::Dashed,
                    color: 1,
                },
                Series::points("settled means of the set", pts, 3),
            ],
            ..Default::default()
        }],
    );
    Ok(save(&fig, dir, "FourPoint")?)
}
