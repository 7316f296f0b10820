//! The four-point method (with its calibration scan and settling dead time) against the
//! spin-rotator (with its lock-in time), each given the same total beam time, by Monte Carlo
//! over seeds, under three conditions: (a) white noise, (b) slow beam-intensity drift, (c)
//! beam-energy drift. For each method and case: the mean and spread of the run estimates of
//! |P| and δ, their bias against the truth, and the efficiency, Cramér–Rao variance over
//! observed variance, where the bound is that of a perfect measurement using *all* the beam
//! time (PHYSICS.md §7, Poisson counts at the configured count rate): dead time, calibration
//! and lock-in all cost efficiency. The runs are spread over rayon's threads; the results do
//! not depend on how many.

use crate::closed_loop::{LoopPeriod, Observer, run_closed_loop, wrap_rad};
use crate::config::{Config, ConfigError};
use crate::controller::wide;
use crate::four_point::{Calibration, Discard as FpDiscard, run_four_point};
use echolock_analysis::cramer_rao::{poisson_even, poisson_sawtooth};
use echolock_core::Window;
use echolock_sim::config::{RampShape, ScheduleKind};
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The three conditions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Case {
    /// Counting and electronic noise only.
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
                c.beam.schedule.shape = RampShape::Linear;
                c.beam.schedule.nozzle_end_k =
                    echolock_physics::nozzle_k_from_energy_mev(c.beam.energy_mev) + 1.5;
            }
        }
        c
    }
}

/// The two methods.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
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

/// The window read-out of a spin-rotator run: every period the controller marks usable
/// (tracking, its estimate to better than 1 %; never selected by its own |P|).
struct Averages {
    window: Window,
}

impl Observer for Averages {
    fn wants_samples(&self) -> bool {
        false
    }
    fn period(&mut self, q: &LoopPeriod) {
        self.window.add(&q.statistics, &q.model);
    }
}

/// One run of `method` on `config` with a total beam time `budget_s`.
pub fn run_once(
    config: &Config,
    method: Method,
    budget_s: f64,
) -> Result<RunEstimate, ConfigError> {
    let mut c = config.clone();
    match method {
        Method::SpinRotator => {
            c.run.duration_s = budget_s;
            if c.beam.schedule.kind == ScheduleKind::NozzleRamp {
                c.beam.schedule.duration_s = budget_s;
            }
            let mut o = Averages {
                window: Window::new(),
            };
            let s = run_closed_loop(&c, None, &mut o)?;
            let (p, d) = o
                .window
                .estimate()
                .map_or((f64::NAN, f64::NAN), |w| (w.polarisation, w.phase_rad));
            Ok(RunEstimate {
                polarisation: p,
                phase_rad: wrap_rad(d),
                true_polarisation: s.true_polarisation,
                true_phase_rad: s.true_phase_rad,
                measurement_s: o.window.periods() as f64 / wide(c.controller.sawtooth_frequency_hz),
            })
        }
        Method::FourPoint => {
            let cal = c.calibration.duration_s;
            if !(budget_s > cal + 30.0) {
                return Err(ConfigError::new(
                    "budget_s",
                    budget_s,
                    format!(
                        "the four-point method needs more than its calibration scan (`[calibration] duration_s` = {cal} s) plus 30 s of sets"
                    ),
                ));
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
#[derive(Clone, Copy, Debug, PartialEq)]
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
) -> Result<Vec<Row>, ConfigError> {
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
    let results: Vec<Result<(Case, Method, RunEstimate), ConfigError>> = jobs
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
