//! A spin-echo scan on the simulated instrument (`echolock simulate --scan`, issue 15): the
//! sample's intermediate scattering function is `I(t) = a·exp(−α t) + c` (`[scan]`), the
//! scan measures |P| at each spin-echo time of its list in turn with either method, in one
//! continuous run, and the ISF fit of `echolock-analysis` gives α back.
//!
//! What is simulated, and what is not:
//!
//! * the sample factor changes from one point to the next at once
//!   ([`echolock_sim::Instrument::set_sample_schedule`], phase `[sample] phase_rad`); the
//!   instrument's own fields stay as configured, so that the measured |P| is the beam's
//!   polarisation (times the solenoids' envelope) × I(t). A real scan sets t_SE with the
//!   solenoid currents; their settling is what `[scan] settle_s` leaves out after each
//!   change (and at least the period or set in which the sample changed);
//! * **equal beam time**: the scan takes `points × point_time_s` with either method. The
//!   spin-rotator runs closed loop through the whole scan (it locks at the first point and
//!   follows from point to point); the four-point method spends `[calibration] duration_s`
//!   of that time on its calibration scan (on the configured `[sample]`) and shares the rest
//!   equally among the points;
//! * per point, the spin-rotator's |P| and δ are the window read-out
//!   ([`echolock_core::Window`]) of the point's usable periods, the four-point method's the
//!   modulus and argument of the mean complex P of the point's sets, with the uncertainty of
//!   the run's pooled noise model; the truth is that of the instrument at the point's sample.
//!
//! Units: times of the scan in ps, rates in ps⁻¹, beam times in s; |P| has none.

use crate::closed_loop::{LoopPeriod, Observer, run_closed_loop_with_sample, wrap_rad};
use crate::compare::Method;
use crate::config::{Config, ConfigError};
use crate::controller::wide;
use crate::four_point::{Calibration, run_four_point_with_sample};
pub use crate::scan_config::{MAX_POINTS, ScanConfig};
use echolock_analysis::isf::{
    IsfData, IsfError, IsfFitOptions, IsfModel, IsfSource, PointSelection, ScanFit, SeriesOptions,
    Weighting, fit_scan,
};
use echolock_core::Window;
use echolock_physics::Complex64;
use echolock_sim::config::ScheduleKind;

/// One point of a scan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanPoint {
    /// Spin-echo time (ps).
    pub spin_echo_time_ps: f64,
    /// I(t) of the sample.
    pub isf: f64,
    /// The |P| the read-out should give.
    pub true_polarisation: f64,
    /// The δ it should give (rad).
    pub true_phase_rad: f64,
    /// Measured |P|; NaN when the point has no usable period or set.
    pub polarisation: f64,
    /// Its standard uncertainty.
    pub polarisation_err: f64,
    /// Measured δ (rad).
    pub phase_rad: f64,
    /// Its standard uncertainty (rad).
    pub phase_err_rad: f64,
    /// Beam time the estimate is made from (s).
    pub measurement_s: f64,
    /// Periods (spin-rotator) or sets (four-point) used.
    pub blocks: u64,
}

/// A measured scan.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanRun {
    /// Method.
    pub method: Method,
    /// The points, in the order measured.
    pub points: Vec<ScanPoint>,
    /// Total beam time (s): points × `point_time_s`.
    pub beam_time_s: f64,
    /// Of it, the four-point method's calibration scan (s; 0 for the spin-rotator).
    pub calibration_s: f64,
    /// Beam time of each point (s), from the change of sample to the next.
    pub point_time_s: f64,
    /// When the spin-rotator first declared lock (s; None if it never did, and for the
    /// four-point method). Before it, the first point has no usable period.
    pub lock_time_s: Option<f64>,
    /// The true ISF: a, α, c, and the factor from I(t) to |P| (the beam's polarisation and
    /// the solenoids' envelope), so that the fit of |P| should give a·factor, α, c·factor.
    pub truth: ScanTruth,
}

/// What a fit of a scan's |P| should give.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanTruth {
    /// a × factor.
    pub a: f64,
    /// α (ps⁻¹).
    pub alpha_per_ps: f64,
    /// c × factor.
    pub c: f64,
    /// |P| / I(t).
    pub factor: f64,
}

/// Periods of a closed-loop run sorted into the scan's points.
struct PointWindows {
    windows: Vec<Window>,
    /// Start of each point's usable time (s) and its end.
    bounds: Vec<(f64, f64)>,
    period_start_s: f64,
    first_locked_s: Option<f64>,
    progress: Box<dyn FnMut(f64)>,
}

impl Observer for PointWindows {
    fn wants_samples(&self) -> bool {
        false
    }
    fn period(&mut self, q: &LoopPeriod) {
        let (start, end) = (self.period_start_s, q.t_s);
        self.period_start_s = end;
        if q.locked && self.first_locked_s.is_none() {
            self.first_locked_s = Some(end);
        }
        // The point whose usable time holds the whole period (none for the periods in
        // which the sample changed, or in the settling time after it).
        let eps = 1e-9;
        if let Some(k) = self
            .bounds
            .iter()
            .position(|&(a, b)| start + eps >= a && end <= b + eps)
        {
            self.windows[k].add(&q.statistics, &q.model);
        }
    }
    fn progress(&mut self, fraction: f64) {
        (self.progress)(fraction);
    }
}

/// The sample schedule of a scan whose points start at `starts_s`.
fn schedule(scan: &ScanConfig, phase_rad: f64, starts_s: &[f64]) -> Vec<(f64, Complex64)> {
    scan.spin_echo_times_ps
        .iter()
        .zip(starts_s)
        .map(|(&t, &s)| (s, Complex64::from_polar(scan.isf(t), phase_rad)))
        .collect()
}

/// Measure the scan `config.scan` with `method` (`config.run.duration_s` is not used: the
/// scan's length is its points × `point_time_s`); `progress` gets the fraction done.
pub fn run_scan(
    config: &Config,
    method: Method,
    progress: Box<dyn FnMut(f64)>,
) -> Result<ScanRun, ConfigError> {
    let scan = &config.scan;
    scan.validate()?;
    if config.beam.schedule.kind != ScheduleKind::Constant {
        return Err(ConfigError::new(
            "beam.schedule.kind",
            format!("{:?}", config.beam.schedule.kind),
            "constant for a scan (the truth of each point is taken at the configured energy)",
        ));
    }
    if config.sample.vanish_start_s.is_some() {
        return Err(ConfigError::new(
            "sample.vanish_start_s",
            config.sample.vanish_start_s.unwrap_or_default(),
            "not set for a scan (the scan sets the sample)",
        ));
    }
    let n = scan.spin_echo_times_ps.len();
    let beam_time_s = scan.point_time_s * n as f64;
    let phase = config.sample.phase_rad;
    let probe = config.new_instrument()?;
    let factor = probe
        .true_polarisation_with(Complex64::from_polar(1.0, phase))
        .norm();
    let truth_of =
        |t_ps: f64| probe.true_polarisation_with(Complex64::from_polar(scan.isf(t_ps), phase));
    let truth = ScanTruth {
        a: scan.amplitude * factor,
        alpha_per_ps: scan.rate_per_ps,
        c: scan.offset * factor,
        factor,
    };
    let (calibration_s, point_time_s) = match method {
        Method::SpinRotator => (0.0, scan.point_time_s),
        Method::FourPoint => {
            let cal = config.calibration.duration_s;
            let each = (beam_time_s - cal) / n as f64;
            (cal, each)
        }
    };
    let starts: Vec<f64> = (0..n)
        .map(|k| calibration_s + k as f64 * point_time_s)
        .collect();
    let bounds: Vec<(f64, f64)> = starts
        .iter()
        .map(|&s| (s + scan.settle_s, s + point_time_s))
        .collect();
    let steps = schedule(scan, phase, &starts);
    let mut c = config.clone();
    let mut lock_time_s = None;
    let estimates: Vec<(f64, f64, f64, f64, f64, u64)> = match method {
        Method::SpinRotator => {
            if !c.controller.correct_readout {
                return Err(ConfigError::new(
                    "controller.correct_readout",
                    false,
                    "true for a scan (the ISF fit needs the sample's |P|, not the uncorrected 1f)",
                ));
            }
            c.run.duration_s = beam_time_s;
            let mut o = PointWindows {
                windows: vec![Window::new(); n],
                bounds: bounds.clone(),
                period_start_s: 0.0,
                first_locked_s: None,
                progress,
            };
            run_closed_loop_with_sample(&c, None, &steps, &mut o)?;
            lock_time_s = o.first_locked_s;
            let period_s = 1.0 / wide(c.controller.sawtooth_frequency_hz);
            o.windows
                .iter()
                .map(|w| match w.estimate() {
                    Some(e) => (
                        e.polarisation,
                        e.polarisation_std,
                        wrap_rad(e.phase_rad),
                        e.phase_std_rad,
                        e.periods as f64 * period_s,
                        e.periods,
                    ),
                    None => (f64::NAN, f64::NAN, f64::NAN, f64::NAN, 0.0, 0),
                })
                .collect()
        }
        Method::FourPoint => {
            // A set's length, from the sequencer of the nominal Ω_p and σ_p (the
            // calibration's values differ from them by far less than a sample).
            let set_s = {
                let w = echolock_physics::precession_constant_rad_per_a(
                    c.phase_coil.field_integral_t_m_per_a,
                    c.beam.energy_mev,
                );
                let sigma =
                    echolock_physics::envelope_width_a(w, c.beam.wavelength_spread_rel.max(1e-6));
                let seq = crate::controller::four_point_sequencer(&c, w, sigma)?;
                seq.config.samples_per_set() as f64 / c.run.sample_rate_hz
            };
            if !(point_time_s >= scan.settle_s + 2.0 * set_s) {
                return Err(ConfigError::new(
                    "scan.point_time_s",
                    scan.point_time_s,
                    format!(
                        "long enough for the four-point method's calibration scan (`[calibration] duration_s` = {calibration_s} s) and, per point, `settle_s` plus two sets of {set_s} s: at least {:.6} s",
                        (calibration_s / n as f64) + scan.settle_s + 2.0 * set_s
                    ),
                ));
            }
            c.run.duration_s = beam_time_s - calibration_s;
            let mut o = ProgressOnly(progress);
            let s = run_four_point_with_sample(&c, Calibration::Scan, &steps, &mut o)?;
            bounds
                .iter()
                .map(|&(a, b)| {
                    let sets: Vec<_> = s
                        .sets
                        .iter()
                        .filter(|r| r.t_start_s + 1e-9 >= a && r.t_end_s <= b + 1e-9)
                        .collect();
                    mean_of_sets(&sets, s.dwell_s * s.currents_a.len() as f64)
                })
                .collect()
        }
    };
    let points = scan
        .spin_echo_times_ps
        .iter()
        .zip(estimates)
        .map(|(&t, (p, pe, d, de, m, blocks))| {
            let tr = truth_of(t);
            ScanPoint {
                spin_echo_time_ps: t,
                isf: scan.isf(t),
                true_polarisation: tr.norm(),
                true_phase_rad: tr.arg(),
                polarisation: p,
                polarisation_err: pe,
                phase_rad: d,
                phase_err_rad: de,
                measurement_s: m,
                blocks,
            }
        })
        .collect();
    Ok(ScanRun {
        method,
        points,
        beam_time_s,
        calibration_s,
        point_time_s,
        lock_time_s,
        truth,
    })
}

/// A four-point observer that reports progress only.
struct ProgressOnly(Box<dyn FnMut(f64)>);
impl crate::four_point::FourPointObserver for ProgressOnly {
    fn progress(&mut self, fraction: f64) {
        (self.0)(fraction);
    }
}

/// |P|, σ, δ, σ_δ, counting time and count of the mean complex P of `sets` (each with the
/// pooled uncertainties): the modulus of the mean, not the mean of the moduli.
fn mean_of_sets(
    sets: &[&crate::four_point::SetRecord],
    counting_s: f64,
) -> (f64, f64, f64, f64, f64, u64) {
    let n = sets.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, f64::NAN, f64::NAN, 0.0, 0);
    }
    let nf = n as f64;
    let (mut re, mut im) = (0.0, 0.0);
    let mut cov = [[0.0f64; 2]; 2];
    for s in sets {
        re += s.estimate.p_re;
        im += s.estimate.p_im;
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += s.estimate.cov_p[i][j];
            }
        }
    }
    let (re, im) = (re / nf, im / nf);
    for row in cov.iter_mut() {
        for v in row.iter_mut() {
            *v /= nf * nf;
        }
    }
    let m = re.hypot(im);
    let (u, v) = (re / m, im / m);
    // Radial and tangential directions of the mean.
    let var_r = u * u * cov[0][0] + 2.0 * u * v * cov[0][1] + v * v * cov[1][1];
    let var_t = v * v * cov[0][0] - 2.0 * u * v * cov[0][1] + u * u * cov[1][1];
    (
        m,
        var_r.sqrt(),
        im.atan2(re),
        var_t.sqrt() / m,
        nf * counting_s,
        n as u64,
    )
}

/// The ISF fit of a measured scan: `exp` (a·exp(−α t) + c, the published bounds and
/// starts), weighted by the points' uncertainties, every point with an estimate (a point
/// without one is left out and named in the error if fewer than four remain).
pub fn fit_scan_run(run: &ScanRun) -> Result<(IsfData, ScanFit), IsfError> {
    let usable: Vec<&ScanPoint> = run
        .points
        .iter()
        .filter(|p| p.polarisation.is_finite() && p.polarisation_err > 0.0)
        .collect();
    let data = IsfData {
        name: format!("simulated scan ({})", run.method.name()),
        source: IsfSource::Raw,
        dk_per_angstrom: f64::NAN,
        temperature_k: None,
        times_ps: usable.iter().map(|p| p.spin_echo_time_ps).collect(),
        polarisation: usable.iter().map(|p| p.polarisation).collect(),
        sigma_counts: Some(usable.iter().map(|p| p.polarisation_err).collect()),
        sigma_scatter: None,
        cutoff_ps: None,
    };
    let mut fit = IsfFitOptions::new(IsfModel::Exp);
    fit.weighting = Weighting::Sigma;
    let mut options = SeriesOptions::new(fit);
    options.selection = PointSelection {
        skip_points: Some(0),
        ..PointSelection::default()
    };
    let f = fit_scan(&data, &options)?;
    Ok((data, f))
}

/// One method's Monte Carlo of a scan: how well it gives the ISF's parameters back.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanRow {
    /// Method.
    pub method: Method,
    /// Runs (seeds).
    pub runs: usize,
    /// Of them, runs whose fit failed or left α on a bound (not in the statistics).
    pub failed: usize,
    /// Mean of the fitted α (ps⁻¹).
    pub alpha_mean_per_ps: f64,
    /// Their spread (standard deviation, ps⁻¹).
    pub alpha_std_per_ps: f64,
    /// Mean − truth (ps⁻¹).
    pub alpha_bias_per_ps: f64,
    /// The bias in units of the standard error of the mean, spread/√runs.
    pub alpha_bias_in_se: f64,
    /// rms of the reported half-widths of α (68 %, ps⁻¹).
    pub alpha_err_rms_per_ps: f64,
    /// That over the spread: 1 when the reported uncertainties are right.
    pub alpha_err_over_std: f64,
    /// Mean, spread and bias of the fitted a.
    pub a: [f64; 3],
    /// Mean, spread and bias of the fitted c.
    pub c: [f64; 3],
    /// rms over runs and points of (|P| − truth)/σ: 1 when the points' own uncertainties
    /// are right.
    pub point_z_rms: f64,
    /// Mean over runs and points of (|P| − truth)/σ.
    pub point_z_mean: f64,
    /// Points without an estimate, over all runs.
    pub missing_points: usize,
    /// Beam time of a scan (s).
    pub beam_time_s: f64,
}

/// One run of the Monte Carlo: its method, the scan and its fit (None if it failed).
type Outcome = (Method, ScanRun, Option<ScanFit>);

/// Mean, standard deviation of `v`.
fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0);
    (m, var.sqrt())
}

/// Monte Carlo of the scan `base.scan` with each of `methods`, `runs` seeds each: run `k` has
/// the seed `base.run.seed + 1000 k + 17` (as `compare`), the same for both methods. The
/// runs are spread over rayon's threads; `progress` gets the fraction done.
pub fn scan_monte_carlo(
    base: &Config,
    methods: &[Method],
    runs: usize,
    progress: &(dyn Fn(f64) + Sync),
) -> Result<Vec<ScanRow>, ConfigError> {
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    base.validate()?;
    let jobs: Vec<(Method, u64)> = methods
        .iter()
        .flat_map(|&m| (0..runs as u64).map(move |k| (m, k)))
        .collect();
    let done = AtomicUsize::new(0);
    let total = jobs.len();
    let results: Vec<Result<Outcome, ConfigError>> = jobs
        .par_iter()
        .map(|&(method, k)| {
            let mut c = base.clone();
            c.run.seed = base.run.seed.wrapping_add(1000 * k + 17);
            let r = run_scan(&c, method, Box::new(|_| {}))?;
            let fit = fit_scan_run(&r).ok().map(|(_, f)| f);
            let n = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress(n as f64 / total as f64);
            Ok((method, r, fit))
        })
        .collect();
    let mut all = Vec::with_capacity(results.len());
    for r in results {
        all.push(r?);
    }
    let mut rows = Vec::new();
    for &method in methods {
        let mine: Vec<&Outcome> = all.iter().filter(|(m, _, _)| *m == method).collect();
        let Some((_, first, _)) = mine.first() else {
            continue;
        };
        let truth = first.truth;
        let good: Vec<&ScanFit> = mine
            .iter()
            .filter_map(|(_, _, f)| f.as_ref())
            .filter(|f| f.fit.rate().half_width.is_some())
            .collect();
        let param = |name: &str| -> Vec<f64> {
            good.iter()
                .filter_map(|f| f.fit.get(name).map(|p| p.value))
                .collect()
        };
        let alphas = param("alpha");
        let (am, asd) = mean_std(&alphas);
        let errs: Vec<f64> = good
            .iter()
            .filter_map(|f| f.fit.rate().half_width)
            .collect();
        let err_rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        let stats = |v: &[f64], t: f64| {
            let (m, s) = mean_std(v);
            [m, s, m - t]
        };
        let mut z = Vec::new();
        let mut missing = 0;
        for (_, r, _) in &mine {
            for p in &r.points {
                if p.polarisation.is_finite() && p.polarisation_err > 0.0 {
                    z.push((p.polarisation - p.true_polarisation) / p.polarisation_err);
                } else {
                    missing += 1;
                }
            }
        }
        let zn = z.len() as f64;
        rows.push(ScanRow {
            method,
            runs: mine.len(),
            failed: mine.len() - good.len(),
            alpha_mean_per_ps: am,
            alpha_std_per_ps: asd,
            alpha_bias_per_ps: am - truth.alpha_per_ps,
            alpha_bias_in_se: (am - truth.alpha_per_ps) / (asd / (alphas.len() as f64).sqrt()),
            alpha_err_rms_per_ps: err_rms,
            alpha_err_over_std: err_rms / asd,
            a: stats(&param("a"), truth.a),
            c: stats(&param("c"), truth.c),
            point_z_rms: (z.iter().map(|x| x * x).sum::<f64>() / zn).sqrt(),
            point_z_mean: z.iter().sum::<f64>() / zn,
            missing_points: missing,
            beam_time_s: first.beam_time_s,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_schedule_has_one_step_per_point() {
        let s = ScanConfig::default();
        let starts: Vec<f64> = (0..16).map(|k| 10.0 + 120.0 * k as f64).collect();
        let st = schedule(&s, 0.4, &starts);
        assert_eq!(st.len(), 16);
        for ((t, f), (&t0, &tp)) in st.iter().zip(starts.iter().zip(&s.spin_echo_times_ps)) {
            assert_eq!(*t, t0);
            assert!((f.norm() - s.isf(tp)).abs() < 1e-15 && (f.arg() - 0.4).abs() < 1e-15);
        }
    }
}
