//! Figures of the paper, from run results (named by the paper's LaTeX labels).

use crate::error::CliError;
use crate::files::save;
use echolock_plot::{Figure, Mark, Panel, Reference, Series};
use echolock_runs::closed_loop::{LoopPeriod, LoopSample, LoopSummary};
use std::path::{Path, PathBuf};

/// Least-squares fit of `y = c + a cos(2πf t) + b sin(2πf t)`; returns `(c, a, b)`.
pub fn fit_sine(points: &[(f64, f64)], f_hz: f64) -> Option<(f64, f64, f64)> {
    let mut m = [[0.0f64; 3]; 3];
    let mut r = [0.0f64; 3];
    for &(t, y) in points {
        let w = core::f64::consts::TAU * f_hz * t;
        let basis = [1.0, w.cos(), w.sin()];
        for i in 0..3 {
            r[i] += basis[i] * y;
            for j in 0..3 {
                m[i][j] += basis[i] * basis[j];
            }
        }
    }
    // Gaussian elimination with partial pivoting.
    for col in 0..3 {
        let piv = (col..3).max_by(|&x, &y| m[x][col].abs().total_cmp(&m[y][col].abs()))?;
        if m[piv][col].abs() < 1e-12 {
            return None;
        }
        m.swap(col, piv);
        r.swap(col, piv);
        let pivot_row = m[col];
        let pivot_r = r[col];
        for row in 0..3 {
            if row != col {
                let f = m[row][col] / pivot_row[col];
                for (x, p) in m[row].iter_mut().zip(pivot_row.iter()) {
                    *x -= f * p;
                }
                r[row] -= f * pivot_r;
            }
        }
    }
    Some((r[0] / m[0][0], r[1] / m[1][1], r[2] / m[2][2]))
}

/// `fig:figure3`: sawtooth current in the phase coil and the detector signal.
pub fn figure3(
    window: &[(f64, f64, f64)],
    amplitude_a: f64,
    a0: f64,
    dir: &Path,
) -> Result<Vec<PathBuf>, CliError> {
    let coil: Vec<(f64, f64)> = window.iter().map(|w| (w.0, w.1)).collect();
    let det: Vec<(f64, f64)> = window.iter().map(|w| (w.0, w.2 * 1e9)).collect();
    let fig = Figure::new(
        &format!(
            "Sawtooth drive and detector signal (a = {amplitude_a:.4} A, a/a0 = {:.3})",
            amplitude_a / a0
        ),
        vec![
            Panel {
                x_label: "time (s)".into(),
                y_label: "phase-coil current (A)".into(),
                series: vec![Series::line("coil current", coil, 0)],
                ..Default::default()
            },
            Panel {
                x_label: "time (s)".into(),
                y_label: "detector current (nA)".into(),
                series: vec![Series::line("detector", det, 1)],
                ..Default::default()
            },
        ],
    );
    Ok(save(&fig, dir, "figure3")?)
}

/// The closed-loop figures: `fig:imperfectresponse`, `fig:polandphasereal`,
/// `fig:inputoutputreal` and, when the beam energy changes, `fig:changepol`.
pub fn closed_loop_figures(
    periods: &[LoopPeriod],
    window: &[LoopSample],
    summary: &LoopSummary,
    config: &echolock_runs::Config,
    board: Option<&[(f64, f64)]>,
    dir: &Path,
) -> Result<Vec<PathBuf>, CliError> {
    let mut out = Vec::new();
    let amp: Vec<(f64, f64)> = periods.iter().map(|p| (p.t_s, p.amplitude_a)).collect();
    let a0: Vec<(f64, f64)> = periods
        .iter()
        .map(|p| (p.t_s, p.perfect_amplitude_a))
        .collect();
    let constant = config.beam.schedule.kind == echolock_sim::config::ScheduleKind::Constant;
    let mut panel = Panel {
        x_label: "time (s)".into(),
        y_label: "sawtooth amplitude (A)".into(),
        series: vec![Series::line("amplitude (simulated model)", amp.clone(), 0)],
        ..Default::default()
    };
    if let Some(b) = board {
        panel.series.push(Series::line(
            "amplitude (virtual board: firmware logic, telemetry frames)",
            b.to_vec(),
            3,
        ));
    }
    if constant {
        panel.hlines.push(Reference {
            value: summary.perfect_amplitude_a,
            label: format!(
                "perfect amplitude π/Ω0 = {:.4} A",
                summary.perfect_amplitude_a
            ),
        });
    } else {
        panel.series.push(Series {
            label: "perfect amplitude π/Ω0(t)".into(),
            points: a0.clone(),
            mark: Mark::Dashed,
            color: 6,
        });
    }
    let title = match summary.lock_time_s {
        Some(t) => format!("Closed-loop response: locked within 1 % after {t:.1} s"),
        None => "Closed-loop response: not locked within 1 %".to_string(),
    };
    out.extend(save(
        &Figure::new(&title, vec![panel]),
        dir,
        "imperfectresponse",
    )?);

    let valid: Vec<&LoopPeriod> = periods.iter().filter(|p| p.valid).collect();
    let pol: Vec<(f64, f64)> = valid.iter().map(|p| (p.t_s, p.polarisation)).collect();
    let phase: Vec<(f64, f64)> = valid.iter().map(|p| (p.t_s, p.phase_rad)).collect();
    let fig = Figure::new(
        &format!(
            "Polarisation and phase read-out: |P| = {:.4} ± {:.4}, δ = {:.4} ± {:.4} rad (last quarter)",
            summary.polarisation,
            summary.polarisation_std,
            summary.phase_rad,
            summary.phase_std_rad
        ),
        vec![
            Panel {
                x_label: "time (s)".into(),
                y_label: "|P|".into(),
                series: vec![Series::line("|P| per period", pol, 0)],
                hlines: vec![Reference {
                    value: summary.true_polarisation,
                    label: format!("true |P| = {:.4}", summary.true_polarisation),
                }],
                ..Default::default()
            },
            Panel {
                x_label: "time (s)".into(),
                y_label: "phase δ (rad)".into(),
                series: vec![Series::line("δ per period", phase, 1)],
                hlines: vec![Reference {
                    value: summary.true_phase_rad,
                    label: format!("true δ = {:.4} rad", summary.true_phase_rad),
                }],
                ..Default::default()
            },
        ],
    );
    out.extend(save(&fig, dir, "polandphasereal")?);

    if !window.is_empty() {
        let t0 = window[0].t_s;
        let coil: Vec<(f64, f64)> = window.iter().map(|s| (s.t_s - t0, s.coil_a)).collect();
        // The detector sample is taken at the end of its interval.
        let dt = 1.0 / config.run.sample_rate_hz;
        let det: Vec<(f64, f64)> = window
            .iter()
            .map(|s| (s.t_s + dt - t0, s.detector_a * 1e9))
            .collect();
        let f = echolock_runs::controller::wide(config.controller.sawtooth_frequency_hz);
        let mut det_panel = Panel {
            x_label: "time (s)".into(),
            y_label: "detector current (nA)".into(),
            series: vec![Series::line("detector", det.clone(), 0)],
            ..Default::default()
        };
        if let Some((c, a, b)) = fit_sine(&det, f) {
            let fit: Vec<(f64, f64)> = det
                .iter()
                .map(|&(t, _)| {
                    let w = core::f64::consts::TAU * f * t;
                    (t, c + a * w.cos() + b * w.sin())
                })
                .collect();
            det_panel.series.push(Series::line(
                &format!("sine fit at {f} Hz (amplitude {:.4} nA)", a.hypot(b)),
                fit,
                1,
            ));
        }
        let fig = Figure::new(
            &format!("Phase-coil and detector currents at the end of the run (t ≥ {t0:.1} s)"),
            vec![
                Panel {
                    x_label: "time (s)".into(),
                    y_label: "phase-coil current (A)".into(),
                    series: vec![Series::line("coil current", coil, 0)],
                    ..Default::default()
                },
                det_panel,
            ],
        );
        out.extend(save(&fig, dir, "inputoutputreal")?);
    }

    if !constant {
        let nozzle: Vec<(f64, f64)> = periods.iter().map(|p| (p.t_s, p.nozzle_k)).collect();
        let fig = Figure::new(
            "Tracking a change of the beam energy",
            vec![
                Panel {
                    x_label: "time (s)".into(),
                    y_label: "sawtooth amplitude (A)".into(),
                    series: vec![
                        Series::line("amplitude", amp, 0),
                        Series {
                            label: "perfect amplitude π/Ω0(t)".into(),
                            points: a0,
                            mark: Mark::Dashed,
                            color: 6,
                        },
                    ],
                    ..Default::default()
                },
                Panel {
                    x_label: "time (s)".into(),
                    y_label: "nozzle temperature (K)".into(),
                    series: vec![Series::line("nozzle temperature", nozzle, 1)],
                    ..Default::default()
                },
                Panel {
                    x_label: "nozzle temperature (K)".into(),
                    y_label: "amplitude / perfect amplitude".into(),
                    series: vec![Series::points(
                        "a / a0 per period, once locked",
                        periods
                            .iter()
                            .filter(|p| p.locked)
                            .map(|p| (p.nozzle_k, p.amplitude_a / p.perfect_amplitude_a))
                            .collect(),
                        0,
                    )],
                    hlines: vec![Reference {
                        value: 1.0,
                        label: String::new(),
                    }],
                    ..Default::default()
                },
            ],
        );
        out.extend(save(&fig, dir, "changepol")?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sine_fit_recovers_a_sine() {
        let pts: Vec<(f64, f64)> = (0..400)
            .map(|k| {
                let t = k as f64 * 1e-3;
                (
                    t,
                    2.0 + 0.3 * (31.4159265 * t).cos() - 0.1 * (31.4159265 * t).sin(),
                )
            })
            .collect();
        let (c, a, b) = fit_sine(&pts, 5.0).unwrap();
        assert!((c - 2.0).abs() < 1e-6 && (a - 0.3).abs() < 1e-6 && (b + 0.1).abs() < 1e-6);
    }
}
