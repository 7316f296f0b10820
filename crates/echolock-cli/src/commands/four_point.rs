//! `echolock fourpoint`: reduce a facility dy measurement the facility's way (from its CSV
//! export with the JSON sidecar, or straight from the MATLAB `.mat` file), with
//! uncertainties, and compare with the facility's own results when the file carries them.

use crate::error::CliError;
use crate::table::CsvStream;
use clap::Args;
use echolock_facility::reduction::{self, DyMeasurement, NoiseChoice, Reduction};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Options of `echolock fourpoint`.
#[derive(Args, Debug)]
pub struct FourpointArgs {
    /// A dy file read directly: MATLAB v5 `.mat` (e.g. `../shared/data/cambridge/mat/dy019253.mat`).
    #[arg(value_name = "FILE.mat")]
    mat: Option<PathBuf>,
    /// The raw readings of a CSV export (`dy/<name>_raw.csv`); needs `--meta`.
    #[arg(long, value_name = "FILE_raw.csv")]
    raw: Option<PathBuf>,
    /// The export's JSON sidecar (`dy/<name>.json`).
    #[arg(long, value_name = "FILE.json")]
    meta: Option<PathBuf>,
    /// Write one row per loop and point here (CSV); the loop means go beside it, to
    /// `<stem>_mean.csv`.
    #[arg(long, value_name = "RESULTS.csv")]
    out: Option<PathBuf>,
    /// Print a JSON summary (and nothing else).
    #[arg(long)]
    json: bool,
    /// Noise per reading for the uncertainties: `pooled` (white, from the residuals of the
    /// whole file), `pooled-shot` (variance ∝ mean reading, scale from the residuals),
    /// `per-set` (each set's own residual: one degree of freedom) or a level in A.
    #[arg(long, value_name = "MODEL", default_value = "pooled")]
    noise: String,
}

fn noise_choice(s: &str) -> Result<NoiseChoice, CliError> {
    match s {
        "pooled" => Ok(NoiseChoice::Pooled),
        "pooled-shot" => Ok(NoiseChoice::PooledShot),
        "per-set" => Ok(NoiseChoice::PerSet),
        other => match other.parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 => Ok(NoiseChoice::Given(v)),
            _ => Err(CliError::input(format!(
                "--noise = {other:?}: must be pooled, pooled-shot, per-set or a noise level > 0 in A"
            ))),
        },
    }
}

fn read(a: &FourpointArgs) -> Result<(DyMeasurement, PathBuf, &'static str), CliError> {
    match (&a.mat, &a.raw, &a.meta) {
        (Some(m), None, None) => {
            let is_csv = m.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv"));
            if is_csv {
                return Err(CliError::input(format!(
                    "{}: a CSV export is read with --raw FILE_raw.csv --meta FILE.json",
                    m.display()
                )));
            }
            let d = echolock_facility::dy_mat::read_dy_mat(m).map_err(CliError::input)?;
            Ok((d, m.clone(), "mat"))
        }
        (None, Some(r), Some(j)) => {
            let d = echolock_facility::export::read_dy_export(r, j).map_err(CliError::input)?;
            Ok((d, r.clone(), "csv"))
        }
        (None, Some(_), None) => Err(CliError::input(
            "--raw needs --meta FILE.json (the export's sidecar with the calibrations)",
        )),
        (None, None, Some(_)) => Err(CliError::input(
            "--meta needs --raw FILE_raw.csv (the export's readings)",
        )),
        (Some(_), _, _) => Err(CliError::input(
            "give either a .mat file or --raw with --meta, not both",
        )),
        (None, None, None) => Err(CliError::input(
            "nothing to reduce: give FILE.mat, or --raw FILE_raw.csv --meta FILE.json",
        )),
    }
}

fn mean_path(out: &Path) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "results".into());
    out.with_file_name(format!("{stem}_mean.csv"))
}

/// A table as named columns, in order.
pub type Columns = Vec<(&'static str, Vec<f64>)>;

/// The per-set table (`--out RESULTS.csv`): one row per loop and point.
pub fn set_columns(r: &Reduction) -> Columns {
    let col = |f: &dyn Fn(&reduction::SetResult) -> f64| r.sets.iter().map(f).collect::<Vec<f64>>();
    vec![
        ("loop", col(&|s| s.loop_number as f64)),
        ("point", col(&|s| s.point as f64)),
        ("A", col(&|s| s.estimate.a)),
        ("B", col(&|s| s.estimate.b)),
        ("C", col(&|s| s.estimate.c)),
        ("Preal", col(&|s| s.estimate.p_re)),
        ("Pimag", col(&|s| s.estimate.p_im)),
        ("Pmag", col(&|s| s.estimate.p_mag)),
        ("A_err", col(&|s| s.estimate.a_err)),
        ("B_err", col(&|s| s.estimate.b_err)),
        ("C_err", col(&|s| s.estimate.c_err)),
        ("Preal_err", col(&|s| s.estimate.p_re_err)),
        ("Pimag_err", col(&|s| s.estimate.p_im_err)),
        ("Pmag_err", col(&|s| s.estimate.p_mag_err)),
        ("deltaPhase_rad", col(&|s| s.estimate.phase_rad)),
        ("deltaPhase_err_rad", col(&|s| s.estimate.phase_err_rad)),
        ("I0_A", col(&|s| s.reference_a)),
        ("bkg_A", col(&|s| s.background_a)),
    ]
}

/// The loop means (`<stem>_mean.csv`): one row per point; the loop-scatter columns only
/// when every point has them.
pub fn mean_columns(r: &Reduction) -> Columns {
    let col =
        |f: &dyn Fn(&reduction::MeanResult) -> f64| r.means.iter().map(f).collect::<Vec<f64>>();
    let mut columns = vec![
        ("point", col(&|m| m.point as f64)),
        ("ibase_A", col(&|m| m.ibase_a)),
        ("loops", col(&|m| m.loops as f64)),
        ("A", col(&|m| m.a)),
        ("B", col(&|m| m.b)),
        ("C", col(&|m| m.c)),
        ("Preal", col(&|m| m.preal)),
        ("Pimag", col(&|m| m.pimag)),
        ("Pmag", col(&|m| m.pmag)),
    ];
    for (k, name) in [
        "A_err",
        "B_err",
        "C_err",
        "Preal_err",
        "Pimag_err",
        "Pmag_err",
    ]
    .into_iter()
    .enumerate()
    {
        columns.push((name, col(&|m| m.err[k])));
    }
    if r.means.iter().all(|m| m.scatter_err.is_some()) {
        for (k, name) in ["Preal_scatter_err", "Pimag_scatter_err"]
            .into_iter()
            .enumerate()
        {
            columns.push((name, col(&|m| m.scatter_err.map_or(f64::NAN, |s| s[k]))));
        }
    }
    columns
}

/// Write a table of columns as CSV.
fn write_columns(path: &Path, columns: &Columns) -> Result<(), CliError> {
    let header: Vec<&str> = columns.iter().map(|(n, _)| *n).collect();
    let mut c = CsvStream::create(path, &header).map_err(|e| CliError::io(path, e))?;
    let rows = columns.first().map_or(0, |(_, v)| v.len());
    let mut row = Vec::with_capacity(columns.len());
    for k in 0..rows {
        row.clear();
        row.extend(columns.iter().map(|(_, v)| v[k]));
        c.row(&row).map_err(|e| CliError::io(path, e))?;
    }
    c.finish().map_err(|e| CliError::io(path, e))?;
    Ok(())
}

fn write_results(r: &Reduction, out: &Path) -> Result<Vec<PathBuf>, CliError> {
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| CliError::io(parent, e))?;
    }
    write_columns(out, &set_columns(r))?;
    let mp = mean_path(out);
    write_columns(&mp, &mean_columns(r))?;
    Ok(vec![out.to_path_buf(), mp])
}

/// What `echolock fourpoint` reduces: the measurement read as the options say, its
/// reduction, the file named in messages and the format read (`mat` or `csv`).
pub fn reduce(
    a: &FourpointArgs,
) -> Result<(DyMeasurement, Reduction, PathBuf, &'static str), CliError> {
    let noise = noise_choice(&a.noise)?;
    let (m, file, source) = read(a)?;
    let r = reduction::reduce(&m, noise)
        .map_err(|e| CliError::input(format!("{}: {e}", file.display())))?;
    Ok((m, r, file, source))
}

/// Run `echolock fourpoint`.
pub fn run(a: FourpointArgs) -> Result<(), CliError> {
    if let Some(out) = &a.out {
        // Neither the results nor their loop means may overwrite an input, its sidecar or
        // a device (`--out in.mat`, `--out /dev/null`).
        let inputs: Vec<&Path> = [&a.mat, &a.raw, &a.meta]
            .into_iter()
            .flatten()
            .map(|p| p.as_path())
            .collect();
        crate::files::refuse_overwriting_inputs(out, &inputs)?;
        crate::files::refuse_overwriting_inputs(&mean_path(out), &inputs)?;
    }
    let started = Instant::now();
    let (m, r, file, source) = reduce(&a)?;
    let agreement = match &m.facility {
        Some(f) => Some(
            reduction::compare(&r, f)
                .map_err(|e| CliError::input(format!("{}: {e}", file.display())))?,
        ),
        None => None,
    };
    let written = match &a.out {
        Some(out) => write_results(&r, out)?,
        None => Vec::new(),
    };
    let wall = started.elapsed().as_secs_f64();
    let sets = r.sets.len();
    let mean_pmag = r.sets.iter().map(|s| s.estimate.p_mag).sum::<f64>() / sets.max(1) as f64;
    // Loop-to-loop scatter against the white-noise prediction, per loop (rms over points).
    let (mut obs, mut pred, mut n) = ([0.0f64; 2], [0.0f64; 2], 0usize);
    for mean in &r.means {
        if let Some(sem) = mean.scatter_err {
            let k = mean.loops as f64;
            for q in 0..2 {
                obs[q] += sem[q] * sem[q] * k;
                pred[q] += mean.err[3 + q] * mean.err[3 + q] * k;
            }
            n += 1;
        }
    }
    let scatter = (n > 0).then(|| {
        let f = |x: f64| (x / n as f64).sqrt();
        json!({
            "preal_sd_obs": f(obs[0]),
            "preal_sd_pred": f(pred[0]),
            "pimag_sd_obs": f(obs[1]),
            "pimag_sd_pred": f(pred[1]),
        })
    });
    let v = json!({
        "file": file.display().to_string(),
        "source": source,
        "name": m.name,
        "psu": m.psu,
        "tilt_deg": m.tilt_deg,
        "loops": m.loops.len(),
        "points": m.ibase_a.len(),
        "sets": sets,
        "points_per_set": m.loops.first().and_then(|l| l.sets.first()).map(|s| s.currents_a.len()),
        "omegap_rad_per_a": r.omegap_rad_per_a,
        "sigmap_a": r.sigmap_a,
        "noise": a.noise,
        "noise_a": r.noise_a,
        "mean_pmag": mean_pmag,
        "loop_scatter": scatter,
        "facility_agreement": agreement.map(|g| json!({
            "compared": g.compared,
            "A": g.a.value, "B": g.b.value, "C": g.c.value,
            "Preal": g.preal.value, "Pimag": g.pimag.value, "Pmag": g.pmag.value,
            "max": g.max(),
            "normalisation": "A, B by the facility's |A+iB|; C by |C|; Preal, Pimag, Pmag by the facility's Pmag",
        })),
        "wrote": written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "wall_seconds": wall,
    });
    if a.json {
        say!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        say!(
            "{} ({}, tilt {}°): {} loops × {} points = {} sets; Ωp = {:.6} rad/A, σp = {:.3} A; σn = {:.3e} A ({}); mean |P| = {:.4}",
            file.display(),
            m.psu,
            m.tilt_deg,
            m.loops.len(),
            m.ibase_a.len(),
            sets,
            r.omegap_rad_per_a,
            r.sigmap_a,
            r.noise_a,
            a.noise,
            mean_pmag
        );
        if let Some(g) = agreement {
            say!(
                "  agreement with the facility's results ({} sets, max normalised difference): A {:.1e}, B {:.1e}, C {:.1e}, Preal {:.1e}, Pimag {:.1e}, Pmag {:.1e}",
                g.compared,
                g.a.value,
                g.b.value,
                g.c.value,
                g.preal.value,
                g.pimag.value,
                g.pmag.value
            );
        }
        for p in &written {
            say!("  wrote {}", p.display());
        }
    }
    Ok(())
}
