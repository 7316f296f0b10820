//! `fig:bodeplot`: the measured apparatus response (gain and phase against frequency, with
//! error bars) and the fitted H(s).

use crate::error::CliError;
use crate::files::save;
use crate::format::pm;
use echolock_analysis::response::fit::wrap_rad;
use echolock_analysis::response::{BodeData, ResponseFit};
use echolock_plot::{Figure, Mark, Panel, Series};
use std::path::{Path, PathBuf};

/// Draw `bodeplot.png` and `bodeplot.svg` in `dir`.
pub fn bode_plot(
    b: &BodeData,
    f: &ResponseFit,
    unit: &str,
    dir: &Path,
) -> Result<Vec<PathBuf>, CliError> {
    let r = &f.response;
    let unit = if unit.is_empty() {
        "detector unit/A".to_string()
    } else {
        format!("{unit}/A")
    };
    let deg = 180.0 / core::f64::consts::PI;
    let lo = b.points.first().map(|p| p.frequency_hz).unwrap_or(1.0) * 0.7;
    let hi = b.points.last().map(|p| p.frequency_hz).unwrap_or(10.0) * 1.3;
    let curve: Vec<f64> = (0..=400)
        .map(|i| lo * (hi / lo).powf(i as f64 / 400.0))
        .collect();
    let model_gain: Vec<(f64, f64)> = curve.iter().map(|&x| (x, r.gain(x))).collect();
    let model_phase: Vec<(f64, f64)> = curve.iter().map(|&x| (x, r.phase_rad(x) * deg)).collect();
    let unwrap = |x: f64, at: f64| {
        let m = r.phase_rad(at);
        m + wrap_rad(x - m)
    };
    let mut gain_panel = Panel {
        x_label: "frequency (Hz)".into(),
        y_label: format!("gain |H| ({unit})"),
        log_x: true,
        log_y: true,
        x_range: Some((lo, hi)),
        ..Panel::default()
    };
    let mut phase_panel = Panel {
        x_label: "frequency (Hz)".into(),
        y_label: "phase arg H (°)".into(),
        log_x: true,
        x_range: Some((lo, hi)),
        ..Panel::default()
    };
    for (used, color, label) in [(true, 0, "measured"), (false, 5, "not fitted (SNR)")] {
        let pts: Vec<_> = b.points.iter().filter(|p| p.used == used).collect();
        if pts.is_empty() {
            continue;
        }
        gain_panel.series.push(Series {
            label: label.into(),
            points: pts.iter().map(|p| (p.frequency_hz, p.gain)).collect(),
            mark: Mark::ErrorBars(pts.iter().map(|p| p.gain_err).collect()),
            color,
        });
        phase_panel.series.push(Series {
            label: label.into(),
            points: pts
                .iter()
                .map(|p| (p.frequency_hz, unwrap(p.phase_rad, p.frequency_hz) * deg))
                .collect(),
            mark: Mark::ErrorBars(pts.iter().map(|p| p.phase_err_rad * deg).collect()),
            color,
        });
    }
    gain_panel.series.push(Series::line(
        &format!(
            "fit: G = {} {unit}, f1 = {} Hz, f2 = {} Hz",
            pm(r.dc_gain, f.dc_gain_err),
            pm(r.f1_hz, f.f1_hz_err),
            pm(r.f2_hz, f.f2_hz_err),
        ),
        model_gain,
        1,
    ));
    phase_panel.series.push(Series::line(
        &format!("fit: τ = {} ms", pm(r.tau_s * 1e3, f.tau_s_err * 1e3)),
        model_phase,
        1,
    ));
    let title = format!(
        "Apparatus response: {} fit of H(s) = G e^(−sτ)/((s/2πf1 + 1)(s/2πf2 + 1)), χ²/dof = {:.2}",
        f.method.name(),
        f.chi2_per_dof()
    );
    let mut fig = Figure::new(&title, vec![gain_panel, phase_panel]);
    fig.width = 1200;
    Ok(save(&fig, dir, "bodeplot")?)
}
