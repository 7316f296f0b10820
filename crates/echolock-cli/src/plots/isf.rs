//! Figures of `echolock isf`: the ISF of every file with its fit (log time axis, panels of
//! up to six files per figure: `isf_fits_1`, `isf_fits_2`, …), the decay rate against |ΔK|
//! with the jump model per temperature (`isf_rates`), and the Arrhenius plot
//! (`isf_arrhenius`, when a fit exists).

use crate::error::CliError;
use crate::files::save;
use echolock_analysis::isf::series::SeriesResults;
use echolock_analysis::isf::{IsfData, ScanFit, SeriesOptions};
use echolock_plot::{Figure, Mark, Panel, Series};
use std::path::{Path, PathBuf};

/// Files per figure of `isf_fits_*` (the plot crate stacks panels in one column).
const PER_FIGURE: usize = 6;

fn log_grid(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let (a, b) = (lo.ln(), hi.ln());
    (0..=n)
        .map(|k| (a + (b - a) * k as f64 / n as f64).exp())
        .collect()
}

fn one_panel(d: &IsfData, f: &ScanFit) -> Panel {
    let fitted: Vec<usize> = f.points.clone();
    let pts = |idx: &[usize]| -> Vec<(f64, f64)> {
        idx.iter()
            .map(|&i| (d.times_ps[i], d.polarisation[i]))
            .collect()
    };
    let others: Vec<usize> = (0..d.times_ps.len())
        .filter(|i| !fitted.contains(i))
        .collect();
    let data = match &d.sigma_counts {
        Some(s) => Series {
            label: "P (fitted), ±σ from the counts".into(),
            points: pts(&fitted),
            mark: Mark::ErrorBars(fitted.iter().map(|&i| s[i]).collect()),
            color: 0,
        },
        None => Series::points("P (fitted)", pts(&fitted), 0),
    };
    let lo = fitted
        .iter()
        .map(|&i| d.times_ps[i])
        .filter(|t| *t > 0.0)
        .fold(f64::INFINITY, f64::min);
    let hi = fitted.iter().map(|&i| d.times_ps[i]).fold(0.0f64, f64::max);
    let curve: Vec<(f64, f64)> = if lo.is_finite() && hi > lo {
        log_grid(lo, hi, 300)
            .into_iter()
            .map(|t| (t, f.fit.value_at(t)))
            .collect()
    } else {
        Vec::new()
    };
    let rate = f.fit.rate();
    let rate_text = match rate.half_width {
        Some(e) => crate::format::pm(rate.value, e),
        None => format!("{:.5} (on a bound)", rate.value),
    };
    let mut series = vec![data];
    if others
        .iter()
        .any(|&i| d.times_ps.get(i).is_some_and(|t| *t > 0.0))
    {
        series.push(Series::points("not fitted", pts(&others), 5));
    }
    series.push(Series::line(
        &format!(
            "{} ({}): {} = {rate_text} ps⁻¹",
            f.name,
            f.fit.model.name(),
            rate.name
        ),
        curve,
        1,
    ));
    Panel {
        x_label: "spin-echo time (ps)".into(),
        y_label: format!("|P|, ΔK = {:+.3} Å⁻¹", f.dk_per_angstrom),
        series,
        log_x: true,
        ..Default::default()
    }
}

/// `scan`: a simulated scan's |P| with its fit and the truth (`echolock simulate --scan`).
pub fn scan(
    data: &IsfData,
    fit: &ScanFit,
    run: &echolock_runs::scan::ScanRun,
    dir: &Path,
) -> Result<Vec<PathBuf>, CliError> {
    let mut panel = one_panel(data, fit);
    panel.y_label = "|P|".into();
    let (lo, hi) = data
        .times_ps
        .iter()
        .filter(|t| **t > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(a, b), &t| (a.min(t), b.max(t)));
    if lo.is_finite() && hi > lo {
        let t = run.truth;
        panel.series.push(Series::line(
            &format!("truth: {:.4}·exp(−{} t) + {:.4}", t.a, t.alpha_per_ps, t.c),
            log_grid(lo, hi, 300)
                .into_iter()
                .map(|x| (x, t.a * (-t.alpha_per_ps * x).exp() + t.c))
                .collect(),
            3,
        ));
    }
    let fig = Figure::new(
        &format!(
            "Simulated spin-echo scan, {}: {} points, {:.0} s of beam",
            run.method.name(),
            run.points.len(),
            run.beam_time_s
        ),
        vec![panel],
    );
    Ok(save(&fig, dir, "scan")?)
}

/// `isf_fits_N`: P(t) of each file with its fit, six files per figure.
pub fn fits(scans: &[(IsfData, ScanFit)], dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    let mut written = Vec::new();
    let pages = scans.len().div_ceil(PER_FIGURE);
    for (k, chunk) in scans.chunks(PER_FIGURE).enumerate() {
        let panels: Vec<Panel> = chunk.iter().map(|(d, f)| one_panel(d, f)).collect();
        let fig = Figure::new(
            &format!(
                "ISF fits {} of {pages}: {}",
                k + 1,
                chunk
                    .first()
                    .map(|(_, f)| f.fit.model.formula())
                    .unwrap_or_default()
            ),
            panels,
        );
        written.extend(save(&fig, dir, &format!("isf_fits_{}", k + 1))?);
    }
    Ok(written)
}

/// `isf_rates`: α against |ΔK| per temperature group with the jump model's curve; files
/// without a temperature in grey.
pub fn rates(
    fits: &[ScanFit],
    series: &SeriesResults,
    options: &SeriesOptions,
    dir: &Path,
) -> Result<Vec<PathBuf>, CliError> {
    let mut out = Vec::new();
    let dk_max = fits
        .iter()
        .map(|f| f.dk_per_angstrom.abs())
        .fold(0.0f64, f64::max)
        .max(0.1);
    let point = |f: &ScanFit| {
        let r = f.fit.rate();
        (
            (f.dk_per_angstrom.abs(), r.value),
            r.half_width.unwrap_or(0.0),
        )
    };
    for (k, g) in series.groups.iter().enumerate() {
        let (pts, errs): (Vec<_>, Vec<_>) = g.members.iter().map(|&i| point(&fits[i])).unzip();
        let color = k % 5;
        out.push(Series {
            label: format!("α, {:.1} K", g.temperature_k),
            points: pts,
            mark: Mark::ErrorBars(errs),
            color,
        });
        if let Some(Ok(c)) = series.jump.get(k).map(|j| &j.result) {
            let curve = (0..=400)
                .map(|n| {
                    let dk = dk_max * 1.05 * n as f64 / 400.0;
                    (dk, c.geometry.rate_per_ps(dk, c.tau_ps))
                })
                .collect();
            out.push(Series::line(
                &format!(
                    "Chudley–Elliott {:.1} K: τ = {} ps",
                    g.temperature_k,
                    crate::format::pm(c.tau_ps, c.tau_err_ps)
                ),
                curve,
                color,
            ));
        }
    }
    if !series.without_temperature.is_empty() {
        let (pts, errs): (Vec<_>, Vec<_>) = series
            .without_temperature
            .iter()
            .map(|&i| point(&fits[i]))
            .unzip();
        out.push(Series {
            label: "α, temperature not stored".into(),
            points: pts,
            mark: Mark::ErrorBars(errs),
            color: 5,
        });
    }
    let g = options.geometry;
    let fig = Figure::new(
        &format!(
            "Decay rate against momentum transfer; jump model: {}, l = {} Å, θ = {}°",
            g.lattice.name(),
            g.jump_length_angstrom,
            g.azimuth_deg
        ),
        vec![Panel {
            x_label: "|ΔK| (Å⁻¹)".into(),
            y_label: "α (ps⁻¹)".into(),
            series: out,
            ..Default::default()
        }],
    );
    Ok(save(&fig, dir, "isf_rates")?)
}

/// `isf_arrhenius`: α against 1000/T (log α) with each Arrhenius fit; nothing when no fit
/// exists.
pub fn arrhenius(series: &SeriesResults, dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    let mut out = Vec::new();
    for (k, s) in series.arrhenius.iter().enumerate() {
        let Ok(f) = &s.result else { continue };
        let pts = f
            .points
            .iter()
            .map(|p| (1000.0 / p.temperature_k, p.alpha_per_ps))
            .collect();
        let errs = f.points.iter().map(|p| p.alpha_err_per_ps).collect();
        out.push(Series {
            label: format!("α at ΔK ≈ {} Å⁻¹", s.dk_per_angstrom),
            points: pts,
            mark: Mark::ErrorBars(errs),
            color: k % 5,
        });
        let (t_lo, t_hi) = f.points.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| {
            (a.min(p.temperature_k), b.max(p.temperature_k))
        });
        let kb = echolock_analysis::isf::arrhenius::boltzmann_mev_per_k();
        let line = (0..=100)
            .map(|n| {
                let t = t_lo + (t_hi - t_lo) * n as f64 / 100.0;
                (
                    1000.0 / t,
                    f.prefactor_per_ps * (-f.activation_energy_mev / (kb * t)).exp(),
                )
            })
            .collect();
        out.push(Series::line(
            &format!(
                "Ea = {} meV, α0 = {} ps⁻¹",
                crate::format::pm(f.activation_energy_mev, f.activation_energy_err_mev),
                crate::format::pm(f.prefactor_per_ps, f.prefactor_err_per_ps)
            ),
            line,
            k % 5,
        ));
    }
    if out.is_empty() {
        return Ok(Vec::new());
    }
    let fig = Figure::new(
        "Arrhenius plot: α = α0 exp(−Ea/kT)",
        vec![Panel {
            x_label: "1000/T (K⁻¹)".into(),
            y_label: "α (ps⁻¹)".into(),
            series: out,
            log_y: true,
            ..Default::default()
        }],
    );
    Ok(save(&fig, dir, "isf_arrhenius")?)
}
