//! `echolock compare`: the four-point method (with its calibration scan and settling dead
//! time) against the spin-rotator (with its lock-in time), each given the same total beam
//! time, by Monte Carlo over seeds, under three conditions: (a) white noise, (b) slow
//! beam-intensity drift, (c) beam-energy drift. For each method and case: the mean and
//! spread of the run estimates of |P| and δ, their bias against the truth, and the
//! efficiency, Cramér–Rao variance over observed variance, where the bound is that of a
//! perfect measurement using *all* the beam time (PHYSICS.md §7, Poisson counts at the
//! configured count rate): dead time, calibration and lock-in all cost efficiency.

use crate::ConfigArgs;
use crate::error::CliError;
use crate::progress::Progress;
use clap::Args;
use echolock_analysis::cramer_rao::{poisson_even, poisson_sawtooth};
use echolock_plot::{Figure, Mark, Panel, Reference, Series, save};
use echolock_sim::closed_loop::{LoopPeriod, Observer, Welford, run_closed_loop, wrap_rad};
use echolock_sim::config::{Config, ScheduleKind};
use echolock_sim::four_point_run::{Calibration, Discard as FpDiscard, run_four_point};
use rayon::prelude::*;
use serde_json::json;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Options of `echolock compare`.
#[derive(Args, Debug)]
pub struct CompareArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Total beam time per run and method (s); the four-point method spends
    /// `[four_point] calibration_duration_s` of it on its calibration scan.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "T",
        default_value_t = 1800.0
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
    methods: Vec<Method>,
    /// Only this case (repeatable; default: all three).
    #[arg(long = "case", value_enum, value_name = "CASE")]
    cases: Vec<Case>,
}

/// The three conditions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Case {
    /// Counting and electronic noise only.
    #[value(name = "white-noise")]
    White,
    /// Plus a slow beam-intensity drift (1 % rms, 60 s correlation).
    IntensityDrift,
    /// Plus a nozzle warming by 1.5 K over the run (beam energy +4 %, Ω0 −2 %).
    EnergyDrift,
}

impl Case {
    /// All cases.
    pub const ALL: [Case; 3] = [Case::White, Case::IntensityDrift, Case::EnergyDrift];

    /// The name in outputs.
    pub fn name(self) -> &'static str {
        match self {
            Case::White => "white-noise",
            Case::IntensityDrift => "intensity-drift",
            Case::EnergyDrift => "energy-drift",
        }
    }

    /// `base` with this case's conditions.
    pub fn apply(self, base: &Config) -> Config {
        let mut c = base.clone();
        c.noise.intensity_drift_rel = 0.0;
        c.beam.schedule.kind = ScheduleKind::Constant;
        match self {
            Case::White => {}
            Case::IntensityDrift => {
                c.noise.intensity_drift_rel = 0.01;
                c.noise.intensity_drift_time_s = 60.0;
            }
            Case::EnergyDrift => {
                c.beam.schedule.kind = ScheduleKind::NozzleRamp;
                c.beam.schedule.start_s = 0.0;
                c.beam.schedule.shape = echolock_sim::config::RampShape::Linear;
                c.beam.schedule.nozzle_end_k =
                    echolock_physics::nozzle_k_from_energy_mev(c.beam.energy_mev) + 1.5;
            }
        }
        c
    }
}

/// The two methods.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// Calibration scan, then repeated four-point sets.
    FourPoint,
    /// The closed loop.
    SpinRotator,
}

impl Method {
    /// The name in outputs.
    pub fn name(self) -> &'static str {
        match self {
            Method::FourPoint => "four-point",
            Method::SpinRotator => "spin-rotator",
        }
    }
}

/// One run's estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunEstimate {
    /// |P| over the run.
    pub polarisation: f64,
    /// δ over the run (rad).
    pub phase_rad: f64,
    /// The truth.
    pub true_polarisation: f64,
    /// The truth (rad).
    pub true_phase_rad: f64,
    /// Beam time the estimate is made from (s): the averaged periods of the spin-rotator,
    /// the counting (dwell) time of the four-point sets.
    pub measurement_s: f64,
}

/// Mean |P| and δ over the valid, locked, non-holding periods of a spin-rotator run.
struct Averages {
    p: Welford,
    d: Welford,
    reference: Option<f64>,
}

impl Observer for Averages {
    fn wants_samples(&self) -> bool {
        false
    }
    fn period(&mut self, q: &LoopPeriod) {
        if q.valid && q.locked && !q.holding {
            self.p.push(q.polarisation);
            let r = *self.reference.get_or_insert(q.phase_rad);
            self.d.push(r + wrap_rad(q.phase_rad - r));
        }
    }
}

/// One run of `method` on `config` with a total beam time `budget_s`.
pub fn run_once(config: &Config, method: Method, budget_s: f64) -> Result<RunEstimate, CliError> {
    let mut c = config.clone();
    match method {
        Method::SpinRotator => {
            c.run.duration_s = budget_s;
            if c.beam.schedule.kind == ScheduleKind::NozzleRamp {
                c.beam.schedule.duration_s = budget_s;
            }
            let mut o = Averages {
                p: Welford::default(),
                d: Welford::default(),
                reference: None,
            };
            let s = run_closed_loop(&c, None, &mut o)?;
            Ok(RunEstimate {
                polarisation: o.p.mean(),
                phase_rad: wrap_rad(o.d.mean()),
                true_polarisation: s.true_polarisation,
                true_phase_rad: s.true_phase_rad,
                measurement_s: o.p.count() as f64 / c.controller.sawtooth_frequency_hz,
            })
        }
        Method::FourPoint => {
            let cal = c.four_point.calibration_duration_s;
            if !(budget_s > cal + 30.0) {
                return Err(CliError::input(format!(
                    "--budget-s = {budget_s}: the four-point method needs more than its calibration scan (`[four_point] calibration_duration_s` = {cal} s) plus 30 s of sets"
                )));
            }
            c.run.duration_s = budget_s - cal;
            if c.beam.schedule.kind == ScheduleKind::NozzleRamp {
                c.beam.schedule.duration_s = budget_s;
            }
            let s = run_four_point(&c, Calibration::Scan, &mut FpDiscard)?;
            Ok(RunEstimate {
                polarisation: s.polarisation,
                phase_rad: s.phase_rad,
                true_polarisation: s.true_polarisation,
                true_phase_rad: s.true_phase_rad,
                measurement_s: s.sets.len() as f64 * s.currents_a.len() as f64 * s.dwell_s,
            })
        }
    }
}

/// Statistics of one method under one case.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// Method.
    pub method: Method,
    /// Case.
    pub case: Case,
    /// Runs.
    pub runs: usize,
    /// Mean of the run estimates of |P|.
    pub polarisation_mean: f64,
    /// Spread (standard deviation) of the run estimates of |P|.
    pub polarisation_std: f64,
    /// Mean − truth.
    pub polarisation_bias: f64,
    /// Mean of the run estimates of δ (rad).
    pub phase_mean_rad: f64,
    /// Spread of the run estimates of δ (rad).
    pub phase_std_rad: f64,
    /// Mean − truth (rad).
    pub phase_bias_rad: f64,
    /// Cramér–Rao standard deviation of |P| for the whole beam time.
    pub polarisation_bound_std: f64,
    /// Cramér–Rao standard deviation of δ (rad).
    pub phase_bound_std_rad: f64,
    /// Bound variance / observed variance, |P|.
    pub polarisation_efficiency: f64,
    /// Bound variance / observed variance, δ.
    pub phase_efficiency: f64,
    /// Mean beam time the estimates are made from (s).
    pub measurement_s: f64,
    /// Steady-state efficiency of |P|: the bound for `measurement_s` (the method's own
    /// measuring time, without lock-in, calibration or settling) / observed variance; for the
    /// spin-rotator the bound with Ω0 found from the same counts
    /// ([`poisson_sawtooth`] with the rotation unknown).
    pub polarisation_steady_efficiency: f64,
    /// Steady-state efficiency of δ.
    pub phase_steady_efficiency: f64,
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let s = if v.len() > 1 {
        (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        f64::NAN
    };
    (m, s)
}

/// The statistics of a set of run estimates, against the Cramér–Rao bound of `n_total`
/// expected counts (the whole beam time) and of the counts in the measuring time, at
/// `count_rate_per_s`.
pub fn row(
    method: Method,
    case: Case,
    est: &[RunEstimate],
    n_total: f64,
    count_rate_per_s: f64,
) -> Row {
    let p: Vec<f64> = est.iter().map(|e| e.polarisation).collect();
    let reference = est.first().map(|e| e.true_phase_rad).unwrap_or(0.0);
    let d: Vec<f64> = est
        .iter()
        .map(|e| reference + wrap_rad(e.phase_rad - reference))
        .collect();
    let (pm, ps) = mean_std(&p);
    let (dm, ds) = mean_std(&d);
    let truth_p = est.first().map(|e| e.true_polarisation).unwrap_or(f64::NAN);
    let [var_p, var_d] = poisson_even(n_total, truth_p);
    let (measurement_s, _) = mean_std(&est.iter().map(|e| e.measurement_s).collect::<Vec<_>>());
    // Steady state: the bound for the measuring time. The spin-rotator finds Ω0 from the
    // same counts (the rotation is a fourth unknown); the four-point method has it from its
    // calibration scan, which the measuring time already leaves out.
    let n_meas = count_rate_per_s * measurement_s;
    let [steady_p, steady_d] = match method {
        Method::SpinRotator => poisson_sawtooth(n_meas, truth_p, reference, false),
        Method::FourPoint => poisson_even(n_meas, truth_p),
    };
    Row {
        method,
        case,
        runs: est.len(),
        polarisation_mean: pm,
        polarisation_std: ps,
        polarisation_bias: pm - truth_p,
        phase_mean_rad: wrap_rad(dm),
        phase_std_rad: ds,
        phase_bias_rad: wrap_rad(dm - reference),
        polarisation_bound_std: var_p.sqrt(),
        phase_bound_std_rad: var_d.sqrt(),
        polarisation_efficiency: var_p / (ps * ps),
        phase_efficiency: var_d / (ds * ds),
        measurement_s,
        polarisation_steady_efficiency: steady_p / (ps * ps),
        phase_steady_efficiency: steady_d / (ds * ds),
    }
}

/// Run the comparison of `methods` under `cases`; `progress` gets the fraction done. Run
/// `k` of every cell has the seed `base.run.seed + 1000 k + 17`, so that the cells of one
/// run number see the same random numbers where they can.
pub fn compare(
    base: &Config,
    budget_s: f64,
    runs: usize,
    methods: &[Method],
    cases: &[Case],
    progress: &(dyn Fn(f64) + Sync),
) -> Result<Vec<Row>, CliError> {
    let jobs: Vec<(Case, Method, u64)> = cases
        .iter()
        .flat_map(|&case| {
            methods
                .iter()
                .flat_map(move |&m| (0..runs as u64).map(move |k| (case, m, k)))
        })
        .collect();
    let done = AtomicUsize::new(0);
    let total = jobs.len();
    let results: Vec<Result<(Case, Method, RunEstimate), CliError>> = jobs
        .par_iter()
        .map(|&(case, method, k)| {
            let mut c = case.apply(base);
            c.run.seed = base.run.seed.wrapping_add(1000 * k + 17);
            let r = run_once(&c, method, budget_s).map(|e| (case, method, e));
            let n = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress(n as f64 / total as f64);
            r
        })
        .collect();
    let mut all = Vec::with_capacity(results.len());
    for r in results {
        all.push(r?);
    }
    let rate = base.noise.count_rate_per_s;
    let n_total = rate * budget_s;
    let mut rows = Vec::new();
    for &case in cases {
        for &method in methods {
            let est: Vec<RunEstimate> = all
                .iter()
                .filter(|(c, m, _)| *c == case && *m == method)
                .map(|(_, _, e)| *e)
                .collect();
            rows.push(row(method, case, &est, n_total, rate));
        }
    }
    Ok(rows)
}

fn row_json(r: &Row) -> serde_json::Value {
    let num = |x: f64| crate::simulate::num(Some(x));
    json!({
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

/// Run `echolock compare`.
pub fn run(a: CompareArgs) -> Result<(), CliError> {
    let base = a.config.load()?;
    if !(a.budget_s.is_finite() && a.budget_s > 0.0 && a.budget_s <= 1e6) {
        return Err(CliError::input(format!(
            "--budget-s = {}: must be in (0, 1e6] s",
            a.budget_s
        )));
    }
    if !(2..=100_000).contains(&a.runs) {
        return Err(CliError::input(format!(
            "--runs = {}: must be in [2, 100000]",
            a.runs
        )));
    }
    let methods = if a.methods.is_empty() {
        vec![Method::FourPoint, Method::SpinRotator]
    } else {
        dedup(&a.methods)
    };
    let cases = if a.cases.is_empty() {
        Case::ALL.to_vec()
    } else {
        dedup(&a.cases)
    };
    let cal = base.four_point.calibration_duration_s;
    if methods.contains(&Method::FourPoint) && !(a.budget_s > cal + 30.0) {
        return Err(CliError::input(format!(
            "--budget-s = {}: must exceed the four-point calibration scan (`[four_point] calibration_duration_s` = {cal} s) by at least 30 s",
            a.budget_s
        )));
    }
    let threads = match a.threads {
        Some(0) => return Err(CliError::input("--threads = 0: must be ≥ 1")),
        Some(n) => n,
        None => std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(CliError::failure)?;
    let progress = Progress::new("compare");
    let started = Instant::now();
    let rows = pool.install(|| {
        compare(&base, a.budget_s, a.runs, &methods, &cases, &|f| {
            progress.set(f)
        })
    })?;
    progress.finish();
    let wall = started.elapsed().as_secs_f64();
    let v = json!({
        "budget_s": a.budget_s,
        "runs": a.runs,
        "threads": threads,
        "calibration_s": cal,
        "count_rate_per_s": base.noise.count_rate_per_s,
        "wall_seconds": wall,
        "methods": rows.iter().map(row_json).collect::<Vec<_>>(),
    });
    let md = table(&rows, a.budget_s, a.runs, cal);
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))?;
        let p = dir.join("compare.json");
        std::fs::write(
            &p,
            serde_json::to_string_pretty(&v).unwrap_or_default() + "\n",
        )
        .map_err(|e| CliError::io(&p, e))?;
        let p = dir.join("compare.md");
        std::fs::write(&p, &md).map_err(|e| CliError::io(&p, e))?;
        figure(&rows, dir)?;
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
