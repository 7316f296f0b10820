//! `echolock isf FILE...`: the intermediate scattering function of each file (a raw dy
//! measurement reduced here, or a processed ISF file), its fit, the Chudley–Elliott jump
//! model per temperature and the Arrhenius law across temperatures (issue 15). The
//! computing is `echolock_analysis::isf` and `echolock_facility::isf_files`; this module
//! reads, formats and writes.
//!
//! Exit codes: 0 every file analysed; 1 some files refused (each named on standard error
//! in one line, the others' results complete); 2 bad options, or no file could be analysed.

use crate::error::CliError;
use crate::format::num;
use crate::plots;
use crate::progress::Progress;
use clap::Args;
use echolock_analysis::isf::bounded::BoundState;
use echolock_analysis::isf::series::{ArrheniusStep, GroupJumpFit, SeriesResults};
use echolock_analysis::isf::{
    IsfData, IsfFitOptions, IsfModel, JumpGeometry, Lattice, ScanFit, SeriesOptions, SettingKind,
    Weighting, analyse_series, fit_scan,
};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// Options of `echolock isf`.
#[derive(Args, Debug)]
pub struct IsfArgs {
    /// ISF files: raw dy `.mat` files (`meas`), processed ISF `.mat` files (`data`), or CSV
    /// exports `<name>_raw.csv` (with `<name>.json` beside them).
    #[arg(value_name = "FILE", required = true)]
    files: Vec<PathBuf>,
    /// Leave out the first N points of each scan (default: 1 for raw files, the t = 0
    /// point; 0 for processed files, whose own cutoff applies).
    #[arg(long, value_name = "N")]
    skip_points: Option<usize>,
    /// Fit only points with t ≥ T (ps), in addition to a processed file's cutoff.
    #[arg(long, value_name = "T", allow_hyphen_values = true)]
    t_min_ps: Option<f64>,
    /// Fit a processed file's points at or below its `cutoff` too.
    #[arg(long)]
    ignore_cutoff: bool,
    /// ISF model: `exp` (a·exp(−αt) + c), `two-exp` (a1·exp(−α1 t) + a2·exp(−α2 t) + c) or
    /// `gaussian` (a·exp(−(αt)²/2) + c, ballistic).
    #[arg(long, value_name = "NAME", default_value = "exp")]
    model: String,
    /// Hold a parameter at a value: `c=0.3`, `alpha=0.01` (rates in ps⁻¹). Repeatable.
    #[arg(long, value_name = "NAME=VALUE", allow_hyphen_values = true)]
    fix: Vec<String>,
    /// Lower bound of a parameter (default a, c: 0; α: 0). Repeatable; `-inf` allowed.
    #[arg(long, value_name = "NAME=V", allow_hyphen_values = true)]
    lower: Vec<String>,
    /// Upper bound of a parameter (default a: 1, α: 0.5 ps⁻¹, c: 0.6). Repeatable; `inf`
    /// allowed.
    #[arg(long, value_name = "NAME=V", allow_hyphen_values = true)]
    upper: Vec<String>,
    /// Start of a parameter (default a 0.4, α 0.01 ps⁻¹, c the smallest P). Repeatable.
    #[arg(long, value_name = "NAME=V", allow_hyphen_values = true)]
    start: Vec<String>,
    /// `none` (every point alike, the published convention) or `sigma` (weights 1/σ², σ
    /// the counting uncertainty of P of raw files).
    #[arg(long, value_name = "none|sigma", default_value = "none")]
    weights: String,
    /// Lattice of the jump model: `hexagonal` (6 jumps) or `square` (4).
    #[arg(long, value_name = "NAME", default_value = "hexagonal")]
    lattice: String,
    /// Jump length of the jump model (Å).
    #[arg(
        long,
        value_name = "L",
        default_value_t = 2.72,
        allow_hyphen_values = true
    )]
    jump_length_angstrom: f64,
    /// Azimuth between ΔK and the first jump vector (degrees).
    #[arg(
        long,
        value_name = "θ",
        default_value_t = 30.0,
        allow_hyphen_values = true
    )]
    azimuth_deg: f64,
    /// Temperature (K) for files that store none (processed files): they then join that
    /// temperature's group. Without it they join no group.
    #[arg(long, value_name = "T", allow_hyphen_values = true)]
    assume_temperature_k: Option<f64>,
    /// The Arrhenius law at this ΔK (Å⁻¹), from the file nearest it (within 0.01 Å⁻¹) in
    /// each temperature group. Repeatable.
    #[arg(long, value_name = "DK", allow_hyphen_values = true)]
    arrhenius_dk: Vec<f64>,
    /// Print the results as one JSON object (and nothing else).
    #[arg(long)]
    json: bool,
    /// Write `isf.json`, `isf_fits.csv`, `isf_points.csv` and the figures `isf_fits_*`,
    /// `isf_rates` and `isf_arrhenius` here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

fn name_value(option: &str, s: &str) -> Result<(String, f64), CliError> {
    let bad = || {
        CliError::input(format!(
            "--{option} {s:?}: expected NAME=VALUE, e.g. --{option} c=0.3"
        ))
    };
    let (n, v) = s.split_once('=').ok_or_else(bad)?;
    let v: f64 = v.trim().parse().map_err(|_| bad())?;
    Ok((n.trim().to_string(), v))
}

fn options(a: &IsfArgs) -> Result<SeriesOptions, CliError> {
    let model = IsfModel::from_name(&a.model).ok_or_else(|| {
        CliError::input(format!(
            "--model {:?}: must be exp, two-exp or gaussian",
            a.model
        ))
    })?;
    let mut fit = IsfFitOptions::new(model);
    fit.weighting = match a.weights.as_str() {
        "none" => Weighting::None,
        "sigma" => Weighting::Sigma,
        other => {
            return Err(CliError::input(format!(
                "--weights {other:?}: must be none or sigma"
            )));
        }
    };
    for (option, kind, list) in [
        ("fix", SettingKind::Fixed, &a.fix),
        ("lower", SettingKind::Lower, &a.lower),
        ("upper", SettingKind::Upper, &a.upper),
        ("start", SettingKind::Start, &a.start),
    ] {
        for s in list {
            let (n, v) = name_value(option, s)?;
            fit.set(kind, &n, v)
                .map_err(|e| CliError::input(format!("--{option} {s}: {e}")))?;
        }
    }
    fit.check().map_err(CliError::input)?;
    let lattice = Lattice::from_name(&a.lattice).ok_or_else(|| {
        CliError::input(format!(
            "--lattice {:?}: must be hexagonal or square",
            a.lattice
        ))
    })?;
    if !(a.jump_length_angstrom.is_finite() && a.jump_length_angstrom > 0.0) {
        return Err(CliError::input(format!(
            "--jump-length-angstrom {}: must be finite and > 0 (Å)",
            a.jump_length_angstrom
        )));
    }
    if !a.azimuth_deg.is_finite() {
        return Err(CliError::input(format!(
            "--azimuth-deg {}: must be finite (degrees)",
            a.azimuth_deg
        )));
    }
    if let Some(t) = a.t_min_ps.filter(|t| !t.is_finite()) {
        return Err(CliError::input(format!(
            "--t-min-ps {t}: must be finite (ps)"
        )));
    }
    if let Some(t) = a
        .assume_temperature_k
        .filter(|t| !(t.is_finite() && *t > 0.0))
    {
        return Err(CliError::input(format!(
            "--assume-temperature-k {t}: must be finite and > 0 (K)"
        )));
    }
    if let Some(d) = a.arrhenius_dk.iter().find(|d| !d.is_finite()) {
        return Err(CliError::input(format!(
            "--arrhenius-dk {d}: must be finite (Å⁻¹)"
        )));
    }
    let mut o = SeriesOptions::new(fit);
    o.selection.skip_points = a.skip_points;
    o.selection.t_min_ps = a.t_min_ps;
    o.selection.ignore_cutoff = a.ignore_cutoff;
    o.geometry = JumpGeometry {
        lattice,
        jump_length_angstrom: a.jump_length_angstrom,
        azimuth_deg: a.azimuth_deg,
    };
    o.assumed_temperature_k = a.assume_temperature_k;
    o.arrhenius_dk_per_angstrom = a.arrhenius_dk.clone();
    Ok(o)
}

/// `alpha_per_ps` → `alpha_err_per_ps`, `a` → `a_err`.
fn err_key(key: &str) -> String {
    match key.find("_per_") {
        Some(i) => format!("{}_err{}", &key[..i], &key[i..]),
        None => format!("{key}_err"),
    }
}

/// One fit's JSON object (`fits[i]` of `--json`; also `echolock simulate --scan`'s `fit`).
pub(crate) fn fit_json(f: &ScanFit) -> Value {
    let mut m = serde_json::Map::new();
    m.insert("file".into(), json!(f.name));
    m.insert("dk_per_angstrom".into(), json!(f.dk_per_angstrom));
    m.insert("temperature_k".into(), num(f.temperature_k));
    m.insert("temperature_assumed".into(), json!(f.temperature_assumed));
    m.insert("points".into(), json!(f.fit.points));
    m.insert("model".into(), json!(f.fit.model.name()));
    for p in &f.fit.parameters {
        m.insert(p.key.into(), num(Some(p.value)));
        m.insert(err_key(p.key), num(p.half_width));
    }
    m.insert("r_squared".into(), num(Some(f.fit.r_squared)));
    m.insert("at_bound".into(), json!(f.fit.at_bound()));
    let fixed: Vec<&str> = f
        .fit
        .parameters
        .iter()
        .filter(|p| p.state == BoundState::Fixed)
        .map(|p| p.name)
        .collect();
    m.insert("fixed".into(), json!(fixed));
    m.insert("dof".into(), json!(f.fit.dof));
    m.insert("t_quantile".into(), num(Some(f.fit.t_quantile)));
    m.insert("chi2".into(), num(Some(f.fit.chi2)));
    m.insert("gradient_cosine".into(), num(Some(f.fit.gradient_cosine)));
    Value::Object(m)
}

fn jump_json(g: &GroupJumpFit) -> Option<Value> {
    let f = g.result.as_ref().ok()?;
    Some(json!({
        "temperature_k": g.temperature_k,
        "lattice": f.geometry.lattice.name(),
        "jump_length_angstrom": f.geometry.jump_length_angstrom,
        "azimuth_deg": f.geometry.azimuth_deg,
        "tau_ps": num(Some(f.tau_ps)),
        "tau_err_ps": num(Some(f.tau_err_ps)),
        "diffusion_m2_per_s": num(Some(f.diffusion_m2_per_s)),
        "diffusion_err_m2_per_s": num(Some(f.diffusion_err_m2_per_s)),
        "published_tau_ps": num(Some(f.published_tau_ps)),
        "chi2": num(Some(f.chi2)),
        "files": g.files,
        "excluded": g.excluded.iter().map(|(n, _)| n).collect::<Vec<_>>(),
    }))
}

fn arrhenius_json(s: &ArrheniusStep) -> Value {
    let temps: Vec<f64> = s.chosen.iter().map(|c| c.temperature_k).collect();
    let files: Vec<&str> = s.chosen.iter().map(|c| c.name.as_str()).collect();
    let dks: Vec<f64> = s.chosen.iter().map(|c| c.dk_per_angstrom).collect();
    match &s.result {
        Ok(f) => json!({
            "dk_per_angstrom": s.dk_per_angstrom,
            "temperatures_k": temps,
            "files": files,
            "file_dk_per_angstrom": dks,
            "activation_energy_mev": num(Some(f.activation_energy_mev)),
            "activation_energy_err_mev": num(Some(f.activation_energy_err_mev)),
            "prefactor_per_ps": num(Some(f.prefactor_per_ps)),
            "prefactor_err_per_ps": num(Some(f.prefactor_err_per_ps)),
            "note": Value::Null,
        }),
        Err(e) => json!({
            "dk_per_angstrom": s.dk_per_angstrom,
            "temperatures_k": temps,
            "files": files,
            "file_dk_per_angstrom": dks,
            "activation_energy_mev": Value::Null,
            "activation_energy_err_mev": Value::Null,
            "prefactor_per_ps": Value::Null,
            "prefactor_err_per_ps": Value::Null,
            "note": e.to_string(),
        }),
    }
}

/// Notes on what could not be done after the fits (said plainly; they do not fail the run).
fn notes(fits: &[ScanFit], s: &SeriesResults) -> Vec<String> {
    let mut out = Vec::new();
    if !s.without_temperature.is_empty() {
        let names: Vec<&str> = s
            .without_temperature
            .iter()
            .map(|&i| fits[i].name.as_str())
            .collect();
        out.push(format!(
            "{} file(s) store no sample temperature ({}): they join no temperature group and no jump-model fit (give --assume-temperature-k T to group them)",
            names.len(),
            names.join(", ")
        ));
    }
    for g in &s.jump {
        for (n, why) in &g.excluded {
            out.push(format!(
                "{:.1} K jump-model fit: {n}: {why}",
                g.temperature_k
            ));
        }
        if let Err(e) = &g.result {
            out.push(format!(
                "{:.1} K group: no jump-model fit: {e}",
                g.temperature_k
            ));
        }
    }
    for a in &s.arrhenius {
        for (t, why) in &a.skipped {
            out.push(format!(
                "--arrhenius-dk {}: {t:.1} K group left out: {why}",
                a.dk_per_angstrom
            ));
        }
        if let Err(e) = &a.result {
            let groups: Vec<String> = s
                .groups
                .iter()
                .map(|g| format!("{:.1} K", g.temperature_k))
                .collect();
            out.push(format!(
                "--arrhenius-dk {}: not fitted: {e} (temperature groups: {})",
                a.dk_per_angstrom,
                if groups.is_empty() {
                    "none".into()
                } else {
                    groups.join(", ")
                }
            ));
        }
    }
    out
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn csv_num(x: Option<f64>) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:?}"),
        _ => String::new(),
    }
}

fn fits_csv(fits: &[ScanFit]) -> String {
    let Some(first) = fits.first() else {
        return String::new();
    };
    let mut header = vec![
        "file".to_string(),
        "dk_per_angstrom".into(),
        "temperature_k".into(),
        "points".into(),
    ];
    for p in &first.fit.parameters {
        header.push(p.key.to_string());
        header.push(err_key(p.key));
    }
    header.extend(["r_squared".into(), "at_bound".into(), "dof".into()]);
    let mut out = header.join(",") + "\n";
    for f in fits {
        let mut row = vec![
            csv_field(&f.name),
            csv_num(Some(f.dk_per_angstrom)),
            csv_num(f.temperature_k),
            f.fit.points.to_string(),
        ];
        for p in &f.fit.parameters {
            row.push(csv_num(Some(p.value)));
            row.push(csv_num(p.half_width));
        }
        row.push(csv_num(Some(f.fit.r_squared)));
        row.push(f.fit.at_bound().join(";"));
        row.push(f.fit.dof.to_string());
        out += &(row.join(",") + "\n");
    }
    out
}

fn points_csv(scans: &[(IsfData, ScanFit)]) -> String {
    let mut out = String::from("file,point,t_ps,p,p_err_counts,p_err_scatter,fitted,model_p\n");
    for (d, f) in scans {
        for i in 0..d.times_ps.len() {
            let fitted = f.points.contains(&i);
            let at = |v: &Option<Vec<f64>>| v.as_ref().and_then(|s| s.get(i).copied());
            out += &format!(
                "{},{},{},{},{},{},{},{}\n",
                csv_field(&d.name),
                i + 1,
                csv_num(Some(d.times_ps[i])),
                csv_num(Some(d.polarisation[i])),
                csv_num(at(&d.sigma_counts)),
                csv_num(at(&d.sigma_scatter)),
                u8::from(fitted),
                csv_num(Some(f.fit.value_at(d.times_ps[i]))),
            );
        }
    }
    out
}

/// Write every output, staged (`crate::files`): they appear complete or not at all.
fn write_outputs(
    dir: &Path,
    v: &Value,
    scans: &[(IsfData, ScanFit)],
    fits: &[ScanFit],
    series: &SeriesResults,
    options: &SeriesOptions,
) -> Result<Vec<PathBuf>, CliError> {
    // Staged like every command's outputs (`crate::files`): renamed into place together
    // when the command succeeds.
    crate::files::prepare_dir(dir)?;
    let mut written = Vec::new();
    let text = serde_json::to_string_pretty(v).map_err(CliError::failure)? + "\n";
    for (name, body) in [
        ("isf.json", text),
        ("isf_fits.csv", fits_csv(fits)),
        ("isf_points.csv", points_csv(scans)),
    ] {
        let p = dir.join(name);
        crate::files::write(&p, body).map_err(|e| CliError::io(&p, e))?;
        written.push(p);
    }
    written.extend(plots::isf::fits(scans, dir)?);
    written.extend(plots::isf::rates(fits, series, options, dir)?);
    written.extend(plots::isf::arrhenius(series, dir)?);
    Ok(written)
}

/// The files `echolock isf` read and fitted, those it refused (one line each, naming the
/// file), and the options they were fitted with.
pub struct IsfScans {
    /// Each file read and fitted, in the order given.
    pub scans: Vec<(IsfData, ScanFit)>,
    /// One line per refused file.
    pub refused: Vec<String>,
    /// The options (from the arguments).
    pub options: SeriesOptions,
}

/// Read and fit each file of `a`; `done(k, total)` after each.
pub fn fit_files(a: &IsfArgs, done: &mut dyn FnMut(usize, usize)) -> Result<IsfScans, CliError> {
    let options = options(a)?;
    let total = a.files.len();
    let mut scans: Vec<(IsfData, ScanFit)> = Vec::with_capacity(total);
    let mut refused: Vec<String> = Vec::new();
    for (k, path) in a.files.iter().enumerate() {
        let outcome = echolock_facility::isf_files::read_isf(path)
            .map_err(|e| e.to_string())
            .and_then(|d| match fit_scan(&d, &options) {
                Ok(f) => Ok((d, f)),
                Err(e) => Err(format!("{}: {e}", path.display())),
            });
        match outcome {
            Ok(x) => scans.push(x),
            Err(message) => refused.push(message.split_whitespace().collect::<Vec<_>>().join(" ")),
        }
        done(k + 1, total);
    }
    Ok(IsfScans {
        scans,
        refused,
        options,
    })
}

/// The error when no file could be analysed.
pub fn none_analysed(total: usize) -> CliError {
    CliError::input(format!(
        "none of the {total} file(s) could be analysed (each refused above)"
    ))
}

/// The series analysis of the fitted files (jump model, Arrhenius), its notes, and the
/// JSON of `echolock isf --json`.
pub fn results(a: &IsfArgs, s: &IsfScans) -> (Vec<ScanFit>, SeriesResults, Vec<String>, Value) {
    let options = &s.options;
    let fits: Vec<ScanFit> = s.scans.iter().map(|(_, f)| f.clone()).collect();
    let series = analyse_series(&fits, options);
    let notes = notes(&fits, &series);
    let v = json!({
        "model": options.fit.model.name(),
        "formula": options.fit.model.formula(),
        "weights": a.weights,
        "level": options.fit.level,
        "fits": fits.iter().map(fit_json).collect::<Vec<_>>(),
        "chudley_elliott": series.jump.iter().filter_map(jump_json).collect::<Vec<_>>(),
        "arrhenius": series.arrhenius.iter().map(arrhenius_json).collect::<Vec<_>>(),
        "failed_files": s.refused.len(),
        "notes": notes,
    });
    (fits, series, notes, v)
}

/// Run `echolock isf`.
pub fn run(a: IsfArgs) -> Result<(), CliError> {
    // Bad options are refused before the progress bar appears.
    options(&a)?;
    let total = a.files.len();
    let progress = (total > 4).then(|| Progress::new("isf"));
    let fitted = fit_files(&a, &mut |k, total| {
        if let Some(p) = &progress {
            p.set(k as f64 / total as f64);
        }
    })?;
    if let Some(p) = &progress {
        p.finish();
    }
    // Refusals are printed when the bar is gone (one line per file).
    for m in &fitted.refused {
        eprintln!("echolock: {m}");
    }
    let failed = fitted.refused.len();
    if fitted.scans.is_empty() {
        return Err(none_analysed(total));
    }
    let (fits, series, notes, v) = results(&a, &fitted);
    let (scans, options) = (&fitted.scans, &fitted.options);
    let written = match &a.out {
        Some(dir) => write_outputs(dir, &v, scans, &fits, &series, options)?,
        None => Vec::new(),
    };
    if a.json {
        say!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        print_summary(&fits, &series);
        for p in &written {
            say!("  wrote {}", p.display());
        }
    }
    for n in &notes {
        eprintln!("echolock: note: {n}");
    }
    if failed > 0 {
        return Err(CliError::failure(format!(
            "{failed} of {total} files could not be analysed (each refused above); the results of the other {} are complete",
            total - failed
        )));
    }
    Ok(())
}

/// `v ± e`, or `v` alone in scientific notation when e is not positive.
fn pm(v: f64, e: f64) -> String {
    if e > 0.0 {
        crate::format::pm(v, e)
    } else {
        format!("{v:.6e} ± {e}")
    }
}

fn print_summary(fits: &[ScanFit], series: &SeriesResults) {
    let pm_param = |p: &echolock_analysis::isf::fit::FittedParameter| match p.half_width {
        Some(e) => pm(p.value, e),
        None => format!("{:.6} ({:?})", p.value, p.state),
    };
    for f in fits {
        let params: Vec<String> = f
            .fit
            .parameters
            .iter()
            .map(|p| format!("{} = {}", p.key, pm_param(p)))
            .collect();
        say!(
            "{}: ΔK = {:+.4} Å⁻¹, T = {}, {} points: {}, R² = {:.4}",
            f.name,
            f.dk_per_angstrom,
            f.temperature_k
                .map(|t| format!(
                    "{t} K{}",
                    if f.temperature_assumed {
                        " (assumed)"
                    } else {
                        ""
                    }
                ))
                .unwrap_or_else(|| "not stored".into()),
            f.fit.points,
            params.join(", "),
            f.fit.r_squared
        );
    }
    for g in &series.jump {
        if let Ok(c) = &g.result {
            say!(
                "Chudley–Elliott, {:.1} K ({}, l = {} Å, θ = {}°, {} files): τ = {} ps, D = {} m²/s (the published script's τ, without 1/N: {:.1} ps)",
                g.temperature_k,
                c.geometry.lattice.name(),
                c.geometry.jump_length_angstrom,
                c.geometry.azimuth_deg,
                c.points,
                pm(c.tau_ps, c.tau_err_ps),
                pm(c.diffusion_m2_per_s, c.diffusion_err_m2_per_s),
                c.published_tau_ps
            );
        }
    }
    for s in &series.arrhenius {
        if let Ok(f) = &s.result {
            let t: Vec<String> = s
                .chosen
                .iter()
                .map(|c| format!("{:.1} K", c.temperature_k))
                .collect();
            say!(
                "Arrhenius at ΔK = {} Å⁻¹ ({}): Ea = {} meV, α0 = {} ps⁻¹",
                s.dk_per_angstrom,
                t.join(", "),
                pm(f.activation_energy_mev, f.activation_energy_err_mev),
                pm(f.prefactor_per_ps, f.prefactor_err_per_ps)
            );
        }
    }
}
