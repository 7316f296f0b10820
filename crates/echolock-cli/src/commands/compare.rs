//! `echolock compare`: the four-point method against the spin-rotator at equal beam time, by
//! Monte Carlo (`echolock_runs::compare`): the JSON, the markdown table and the figure.

use crate::config_args::ConfigArgs;
use crate::error::CliError;
use crate::files::save;
use crate::progress::Progress;
use clap::Args;
use echolock_plot::{Figure, Mark, Panel, Reference, Series};
use echolock_runs::compare::{Case, Method, Row, compare};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

/// `--budget-s` when not given (s).
const DEFAULT_BUDGET_S: f64 = 1800.0;

/// Options of `echolock compare`.
#[derive(Args, Debug)]
pub struct CompareArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Total beam time per run and method (s); the four-point method spends
    /// `[calibration] duration_s` of it on its calibration scan.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "T",
        default_value_t = DEFAULT_BUDGET_S
    )]
    budget_s: f64,
    /// Monte Carlo runs per method and case.
    #[arg(long, value_name = "N", default_value_t = 24)]
    runs: usize,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Print the JSON result to standard output.
    #[arg(long)]
    json: bool,
    /// Write a markdown table, the JSON and a figure here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Only this method (repeatable; default: both).
    #[arg(long = "method", value_enum, value_name = "METHOD")]
    methods: Vec<MethodArg>,
    /// Only this case (repeatable; default: all three).
    #[arg(long = "case", value_enum, value_name = "CASE")]
    cases: Vec<CaseArg>,
    /// Sweep the true |P| at the detector over these values (comma-separated, each in
    /// (0, beam polarisation]); `[sample] polarisation` is set to |P| / `[beam]
    /// polarisation` for each. Default: the configuration's own.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "LIST",
        allow_negative_numbers = true
    )]
    polarisation: Vec<f64>,
    /// Sweep the sample phase δ over these values (rad, comma-separated). Default: the
    /// configuration's own.
    #[arg(
        long = "phase-rad",
        value_delimiter = ',',
        value_name = "LIST",
        allow_negative_numbers = true
    )]
    phase_rad: Vec<f64>,
    /// Compare the methods on a whole spin-echo scan (`[scan]`): the decay rate α of the
    /// ISF fit, its bias and spread, and whether its reported uncertainty matches the
    /// spread. The beam time is the scan's (`--budget-s`, `--case`, `--polarisation` and
    /// `--phase-rad` do not apply).
    #[arg(long)]
    scan: bool,
}

/// One point of a sweep: the configuration's true |P| and δ, and its rows.
pub struct Point {
    /// True |P| at the detector.
    pub polarisation: f64,
    /// Sample phase δ (rad).
    pub phase_rad: f64,
    /// The rows of the point (one per case and method).
    pub rows: Vec<Row>,
}

/// The three conditions (the command line's names).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CaseArg {
    /// Counting and electronic noise only.
    #[value(name = "white-noise")]
    White,
    /// Plus a slow beam-intensity drift (1 % rms, 60 s correlation).
    IntensityDrift,
    /// Plus a nozzle warming by 1.5 K over the run (beam energy +4 %, Ω0 −2 %).
    EnergyDrift,
}

impl From<CaseArg> for Case {
    fn from(c: CaseArg) -> Case {
        match c {
            CaseArg::White => Case::White,
            CaseArg::IntensityDrift => Case::IntensityDrift,
            CaseArg::EnergyDrift => Case::EnergyDrift,
        }
    }
}

/// The two methods (the command line's names).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// Calibration scan, then repeated four-point sets.
    FourPoint,
    /// The closed loop.
    SpinRotator,
}

impl From<MethodArg> for Method {
    fn from(m: MethodArg) -> Method {
        match m {
            MethodArg::FourPoint => Method::FourPoint,
            MethodArg::SpinRotator => Method::SpinRotator,
        }
    }
}

fn row_json(r: &Row) -> serde_json::Value {
    let num = |x: f64| crate::format::num(Some(x));
    json!({
        "true_polarisation": num(r.polarisation_mean - r.polarisation_bias),
        "polarisation_bias_sigma": num(r.polarisation_bias / r.polarisation_bound_std),
        "phase_bias_sigma": num(r.phase_bias_rad / r.phase_bound_std_rad),
        "method": r.method.name(),
        "case": r.case.name(),
        "runs": r.runs,
        "polarisation_mean": num(r.polarisation_mean),
        "polarisation_std": num(r.polarisation_std),
        "polarisation_bias": num(r.polarisation_bias),
        "phase_mean_rad": num(r.phase_mean_rad),
        "phase_std_rad": num(r.phase_std_rad),
        "phase_bias_rad": num(r.phase_bias_rad),
        "polarisation_bound_std": num(r.polarisation_bound_std),
        "phase_bound_std_rad": num(r.phase_bound_std_rad),
        "polarisation_efficiency": num(r.polarisation_efficiency),
        "phase_efficiency": num(r.phase_efficiency),
        "measurement_s": num(r.measurement_s),
        "polarisation_steady_efficiency": num(r.polarisation_steady_efficiency),
        "phase_steady_efficiency": num(r.phase_steady_efficiency),
    })
}

/// The markdown table of a sweep: one line per point, case and method, with the biases
/// also in units of the Cramér–Rao σ of the whole beam time.
pub fn sweep_table(points: &[Point], budget_s: f64, runs: usize) -> String {
    let mut t = format!(
        "Equal beam time per run: {budget_s} s ({runs} runs per cell); bias in units of the Cramér–Rao σ for the whole beam time (its own Monte Carlo error ±{:.2}); efficiency ± ≈ {:.0} %.\n\n| true \\|P\\| | δ (rad) | case | method | \\|P\\| spread | \\|P\\| bias | \\|P\\| bias / σ | δ spread (rad) | δ bias (rad) | δ bias / σ | \\|P\\| efficiency | δ efficiency |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        1.0 / (runs.max(1) as f64).sqrt(),
        100.0 * (2.0 / (runs.max(2) as f64 - 1.0)).sqrt()
    );
    for p in points {
        for r in &p.rows {
            t.push_str(&format!(
                "| {:.4} | {:.2} | {} | {} | {:.2e} | {:+.2e} | {:+.2} | {:.2e} | {:+.2e} | {:+.2} | {:.3} | {:.3} |\n",
                p.polarisation,
                p.phase_rad,
                r.case.name(),
                r.method.name(),
                r.polarisation_std,
                r.polarisation_bias,
                r.polarisation_bias / r.polarisation_bound_std,
                r.phase_std_rad,
                r.phase_bias_rad,
                r.phase_bias_rad / r.phase_bound_std_rad,
                r.polarisation_efficiency,
                r.phase_efficiency,
            ));
        }
    }
    t
}

/// The markdown table.
pub fn table(rows: &[Row], budget_s: f64, runs: usize, calibration_s: f64) -> String {
    let mut t = format!(
        "Equal beam time per run: {budget_s} s ({runs} runs per cell). The four-point method spends {calibration_s} s of it on its calibration scan; the spin-rotator's includes its lock-in. Efficiency = Cramér–Rao variance for the whole beam time / observed variance; steady-state efficiency = the same for the beam time the estimate is made from (the spin-rotator's locked periods, with Ω0 an unknown found from the same counts; the four-point sets' dwell time, with Ω0 from the calibration); both ± ≈ {:.0} % from the number of runs.\n\n| case | method | \\|P\\| spread | \\|P\\| bias | δ spread (rad) | δ bias (rad) | \\|P\\| efficiency | δ efficiency | measuring time (s) | \\|P\\| steady-state eff. | δ steady-state eff. |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        100.0 * (2.0 / (runs.max(2) as f64 - 1.0)).sqrt()
    );
    for r in rows {
        t.push_str(&format!(
            "| {} | {} | {:.2e} | {:+.2e} | {:.2e} | {:+.2e} | {:.3} | {:.3} | {:.0} | {:.3} | {:.3} |\n",
            r.case.name(),
            r.method.name(),
            r.polarisation_std,
            r.polarisation_bias,
            r.phase_std_rad,
            r.phase_bias_rad,
            r.polarisation_efficiency,
            r.phase_efficiency,
            r.measurement_s,
            r.polarisation_steady_efficiency,
            r.phase_steady_efficiency
        ));
    }
    if let Some(r) = rows.first() {
        t.push_str(&format!(
            "\nCramér–Rao limit for the whole beam time: σ(|P|) = {:.2e}, σ(δ) = {:.2e} rad.\n",
            r.polarisation_bound_std, r.phase_bound_std_rad
        ));
    }
    t
}

/// The Monte Carlo comparison of `a` (configuration `base`, loaded by the caller) and its JSON
/// (`--json`): what `echolock compare` computes, one [`Point`] per swept |P| and δ (one point
/// without a sweep). `progress` gets the fraction done.
pub fn comparison(
    a: &CompareArgs,
    base: &echolock_runs::Config,
    progress: &(dyn Fn(f64) + Sync),
) -> Result<(Vec<Point>, serde_json::Value), CliError> {
    if !(a.budget_s.is_finite() && a.budget_s > 0.0 && a.budget_s <= 1e6) {
        return Err(CliError::input(format!(
            "--budget-s = {}: must be in (0, 1e6] s",
            a.budget_s
        )));
    }
    let (methods, threads) = a.runs_methods_threads()?;
    let cases = if a.cases.is_empty() {
        Case::ALL.to_vec()
    } else {
        dedup(&a.cases.iter().map(|&c| c.into()).collect::<Vec<Case>>())
    };
    let cal = base.calibration.duration_s;
    if methods.contains(&Method::FourPoint) && !(a.budget_s > cal + 30.0) {
        return Err(CliError::input(format!(
            "--budget-s = {}: must exceed the four-point calibration scan (`[calibration] duration_s` = {cal} s) by at least 30 s",
            a.budget_s
        )));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(CliError::failure)?;
    let beam = base.beam.polarisation;
    for &p in &a.polarisation {
        if !(p > 0.0 && p <= beam) {
            return Err(CliError::input(format!(
                "--polarisation = {p}: each value must be in (0, {beam}] (the true |P| at the detector, at most `[beam] polarisation`)"
            )));
        }
    }
    for &d in &a.phase_rad {
        if !d.is_finite() || d.abs() > 100.0 {
            return Err(CliError::input(format!(
                "--phase-rad = {d}: each value must be finite and within ±100 rad"
            )));
        }
    }
    let truth_p: Vec<Option<f64>> = if a.polarisation.is_empty() {
        vec![None]
    } else {
        a.polarisation.iter().map(|&p| Some(p)).collect()
    };
    let truth_d: Vec<Option<f64>> = if a.phase_rad.is_empty() {
        vec![None]
    } else {
        a.phase_rad.iter().map(|&d| Some(d)).collect()
    };
    let grid: Vec<(Option<f64>, Option<f64>)> = truth_p
        .iter()
        .flat_map(|&p| truth_d.iter().map(move |&d| (p, d)))
        .collect();
    let started = Instant::now();
    let mut points = Vec::with_capacity(grid.len());
    for (i, &(p, d)) in grid.iter().enumerate() {
        let mut c = base.clone();
        if let Some(p) = p {
            c.sample.polarisation = p / beam;
        }
        if let Some(d) = d {
            c.sample.phase_rad = d;
        }
        let n = grid.len() as f64;
        let rows = pool.install(|| {
            compare(&c, a.budget_s, a.runs, &methods, &cases, &|f| {
                progress((i as f64 + f) / n)
            })
        })?;
        let truth = rows
            .first()
            .map(|r| r.polarisation_mean - r.polarisation_bias)
            .unwrap_or(f64::NAN);
        points.push(Point {
            polarisation: truth,
            phase_rad: c.sample.phase_rad,
            rows,
        });
    }
    let wall = started.elapsed().as_secs_f64();
    let rows: Vec<Row> = points.iter().flat_map(|p| p.rows.iter().copied()).collect();
    let v = json!({
        "budget_s": a.budget_s,
        "runs": a.runs,
        "threads": threads,
        "calibration_s": cal,
        "count_rate_per_s": base.noise.count_rate_per_s,
        "wall_seconds": wall,
        "methods": rows.iter().map(row_json).collect::<Vec<_>>(),
    });
    Ok((points, v))
}

/// The configuration `echolock compare` starts from (`--config`, `--preset`).
pub fn config(a: &CompareArgs) -> Result<echolock_runs::Config, CliError> {
    a.config.load()
}

/// Run `echolock compare`.
pub fn run(a: CompareArgs) -> Result<(), CliError> {
    let base = config(&a)?;
    if a.scan {
        return run_scan(&a, &base);
    }
    let progress = Progress::new("compare");
    let result = comparison(&a, &base, &|f| progress.set(f));
    progress.finish();
    let (points, v) = result?;
    let sweeping = !a.polarisation.is_empty() || !a.phase_rad.is_empty();
    let rows: Vec<Row> = points.iter().flat_map(|p| p.rows.iter().copied()).collect();
    let cal = base.calibration.duration_s;
    let threads = v["threads"].as_u64().unwrap_or(1);
    let wall = v["wall_seconds"].as_f64().unwrap_or(f64::NAN);
    let md = if sweeping {
        sweep_table(&points, a.budget_s, a.runs)
    } else {
        table(&rows, a.budget_s, a.runs, cal)
    };
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))?;
        let p = dir.join("compare.json");
        crate::files::write(
            &p,
            serde_json::to_string_pretty(&v).unwrap_or_default() + "\n",
        )
        .map_err(|e| CliError::io(&p, e))?;
        let p = dir.join("compare.md");
        crate::files::write(&p, &md).map_err(|e| CliError::io(&p, e))?;
        if sweeping {
            sweep_figure(&points, dir)?;
        } else {
            figure(&rows, dir)?;
        }
    }
    if a.json {
        say!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        crate::out::text(&md);
        say!(
            "({} runs in {wall:.1} s on {threads} threads)",
            rows.len() * a.runs
        );
    }
    Ok(())
}

impl CompareArgs {
    /// `--scan`: the comparison is [`scan_comparison`]'s, not [`comparison`]'s.
    pub fn is_scan(&self) -> bool {
        self.scan
    }

    /// `--runs` checked, the methods (`--method`, default both) and the worker threads
    /// (`--threads`, default all cores), as both comparisons take them.
    fn runs_methods_threads(&self) -> Result<(Vec<Method>, usize), CliError> {
        if !(2..=100_000).contains(&self.runs) {
            return Err(CliError::input(format!(
                "--runs = {}: must be in [2, 100000]",
                self.runs
            )));
        }
        let methods = if self.methods.is_empty() {
            vec![Method::FourPoint, Method::SpinRotator]
        } else {
            dedup(
                &self
                    .methods
                    .iter()
                    .map(|&m| m.into())
                    .collect::<Vec<Method>>(),
            )
        };
        let threads = match self.threads {
            Some(0) => return Err(CliError::input("--threads = 0: must be ≥ 1")),
            Some(n) => n,
            None => std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
        };
        Ok((methods, threads))
    }
}

/// The Monte Carlo of `echolock compare --scan` (configuration `base`, loaded by the caller)
/// and its JSON; the options that do not apply to a scan are refused.
pub fn scan_comparison(
    a: &CompareArgs,
    base: &echolock_runs::Config,
    progress: &(dyn Fn(f64) + Sync),
) -> Result<(Vec<echolock_runs::scan::ScanRow>, serde_json::Value), CliError> {
    let budget_given = a.budget_s != DEFAULT_BUDGET_S;
    for (given, what) in [
        (
            budget_given,
            "--budget-s (the beam time is the scan's: `[scan]` points × point_time_s)",
        ),
        (!a.cases.is_empty(), "--case"),
        (
            !a.polarisation.is_empty(),
            "--polarisation (the scan's ISF sets |P|)",
        ),
        (!a.phase_rad.is_empty(), "--phase-rad"),
    ] {
        if given {
            return Err(CliError::input(format!("{what} does not apply to --scan")));
        }
    }
    let (methods, threads) = a.runs_methods_threads()?;
    super::compare_scan::comparison(base, &methods, a.runs, threads, progress)
}

/// `echolock compare --scan`.
fn run_scan(a: &CompareArgs, base: &echolock_runs::Config) -> Result<(), CliError> {
    let progress = Progress::new("compare --scan");
    let result = scan_comparison(a, base, &|f| progress.set(f));
    progress.finish();
    let (rows, v) = result?;
    let threads = v["threads"].as_u64().unwrap_or(1);
    let md = super::compare_scan::table(&rows, base);
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))?;
        let p = dir.join("compare_scan.json");
        crate::files::write(
            &p,
            serde_json::to_string_pretty(&v).unwrap_or_default() + "\n",
        )
        .map_err(|e| CliError::io(&p, e))?;
        let p = dir.join("compare_scan.md");
        crate::files::write(&p, &md).map_err(|e| CliError::io(&p, e))?;
    }
    if a.json {
        say!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        crate::out::text(&md);
        say!(
            "({} scans in {:.1} s on {threads} threads)",
            rows.len() * a.runs,
            v["wall_seconds"].as_f64().unwrap_or(f64::NAN)
        );
    }
    Ok(())
}

/// `v` without repeats, in first-seen order.
fn dedup<T: Copy + PartialEq>(v: &[T]) -> Vec<T> {
    let mut out = Vec::new();
    for &x in v {
        if !out.contains(&x) {
            out.push(x);
        }
    }
    out
}

fn figure(rows: &[Row], dir: &std::path::Path) -> Result<Vec<PathBuf>, CliError> {
    let pick = |m: Method, f: &dyn Fn(&Row) -> f64| -> Vec<(f64, f64)> {
        rows.iter()
            .filter(|r| r.method == m)
            .map(|r| {
                let i = Case::ALL.iter().position(|&c| c == r.case).unwrap_or(0);
                (i as f64 + 1.0, f(r))
            })
            .collect()
    };
    let bound_p = rows
        .first()
        .map(|r| r.polarisation_bound_std)
        .unwrap_or(f64::NAN);
    let bound_d = rows
        .first()
        .map(|r| r.phase_bound_std_rad)
        .unwrap_or(f64::NAN);
    let panel = |y: &str, f: &dyn Fn(&Row) -> f64, bound: f64| Panel {
        x_label: "case: 1 white noise · 2 intensity drift · 3 energy drift".into(),
        y_label: y.into(),
        series: vec![
            Series {
                label: "four-point".into(),
                points: pick(Method::FourPoint, f),
                mark: Mark::Points,
                color: 1,
            },
            Series {
                label: "spin-rotator".into(),
                points: pick(Method::SpinRotator, f),
                mark: Mark::Points,
                color: 0,
            },
        ],
        hlines: vec![Reference {
            value: bound,
            label: "Cramér–Rao limit, whole beam time".into(),
        }],
        x_range: Some((0.5, 3.5)),
        log_y: true,
        ..Default::default()
    };
    let fig = Figure::new(
        "Accuracy at equal beam time: rms error of the run estimates against the truth",
        vec![
            panel(
                "rms error of |P| (spread and bias)",
                &|r| r.polarisation_std.hypot(r.polarisation_bias),
                bound_p,
            ),
            panel(
                "rms error of δ (rad)",
                &|r| r.phase_std_rad.hypot(r.phase_bias_rad),
                bound_d,
            ),
        ],
    );
    Ok(save(&fig, dir, "compare")?)
}

/// The sweep's figure: efficiency and bias (in Cramér–Rao σ) of both methods against the
/// true |P| (the white-noise case; the first phase of the sweep where there are several:
/// each phase is its own series).
fn sweep_figure(points: &[Point], dir: &std::path::Path) -> Result<Vec<PathBuf>, CliError> {
    let mut phases: Vec<f64> = Vec::new();
    for p in points {
        if !phases.iter().any(|&d| (d - p.phase_rad).abs() < 1e-12) {
            phases.push(p.phase_rad);
        }
    }
    let series = |f: &dyn Fn(&Row) -> f64| -> Vec<Series> {
        let mut out = Vec::new();
        for (m, name) in [
            (Method::FourPoint, "four-point"),
            (Method::SpinRotator, "spin-rotator"),
        ] {
            for (k, &d) in phases.iter().enumerate() {
                let pts: Vec<(f64, f64)> = points
                    .iter()
                    .filter(|p| (p.phase_rad - d).abs() < 1e-12)
                    .flat_map(|p| {
                        p.rows
                            .iter()
                            .filter(|r| r.method == m && r.case == Case::White)
                            .map(|r| (p.polarisation, f(r)))
                    })
                    .collect();
                if pts.is_empty() {
                    continue;
                }
                out.push(Series {
                    label: format!("{name}, δ = {d:.2} rad"),
                    points: pts,
                    mark: Mark::Points,
                    color: if m == Method::SpinRotator {
                        k
                    } else {
                        k + phases.len()
                    },
                });
            }
        }
        out
    };
    let fig = Figure::new(
        "Against the true |P| at equal beam time (white noise)",
        vec![
            Panel {
                x_label: "true |P|".into(),
                y_label: "|P| efficiency (Cramér–Rao variance / observed)".into(),
                series: series(&|r| r.polarisation_efficiency),
                hlines: vec![Reference {
                    value: 1.0,
                    label: "the bound".into(),
                }],
                ..Default::default()
            },
            Panel {
                x_label: "true |P|".into(),
                y_label: "|P| bias / Cramér–Rao σ".into(),
                series: series(&|r| r.polarisation_bias / r.polarisation_bound_std),
                hlines: vec![Reference {
                    value: 0.0,
                    label: "unbiased".into(),
                }],
                ..Default::default()
            },
            Panel {
                x_label: "true |P|".into(),
                y_label: "δ bias / Cramér–Rao σ".into(),
                series: series(&|r| r.phase_bias_rad / r.phase_bound_std_rad),
                hlines: vec![Reference {
                    value: 0.0,
                    label: "unbiased".into(),
                }],
                ..Default::default()
            },
        ],
    );
    Ok(save(&fig, dir, "compare")?)
}
