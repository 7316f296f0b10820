//! `fig:perfectampcomponents`: the 1f, 2f and 3f components of the detector signal against
//! the sawtooth amplitude.

use crate::error::CliError;
use crate::files::save;
use echolock_plot::{Figure, Panel, Reference, Series};
use echolock_runs::open_loop::HarmonicSweep;
use std::path::{Path, PathBuf};

/// `fig:perfectampcomponents`: 1f, 2f (signed) and 3f components against amplitude.
pub fn perfect_amp_components(sweep: &HarmonicSweep, dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    let pick = |f: &dyn Fn(&echolock_runs::open_loop::HarmonicRow) -> f64| {
        sweep
            .rows
            .iter()
            .map(|r| (r.amplitude_a, f(r) * 1e9))
            .collect::<Vec<_>>()
    };
    let mut vlines = vec![Reference {
        value: sweep.perfect_amplitude_a,
        label: format!("a0 = π/Ω0 = {:.4} A", sweep.perfect_amplitude_a),
    }];
    if let Some(z) = sweep.zero_crossing_2f_a {
        vlines.push(Reference {
            value: z,
            label: format!("2f zero = {z:.4} A"),
        });
    }
    let fig = Figure::new(
        "Harmonic content of the detector signal against sawtooth amplitude",
        vec![Panel {
            x_label: "sawtooth amplitude a (A)".into(),
            y_label: "Fourier component (nA)".into(),
            series: vec![
                Series::line("1f |c1|", pick(&|r| r.h1), 0),
                Series::line("2f (signed, on the 1f phase)", pick(&|r| r.h2), 1),
                Series::line("3f |c3|", pick(&|r| r.h3), 2),
            ],
            hlines: vec![Reference {
                value: 0.0,
                label: String::new(),
            }],
            vlines,
            ..Default::default()
        }],
    );
    Ok(save(&fig, dir, "perfectampcomponents")?)
}
