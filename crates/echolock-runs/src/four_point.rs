//! A simulated four-point measurement, as the facility does it (paper §"The 4-Point
//! Measurement"; PHYSICS.md §4):
//!
//! 1. a **calibration scan** of the incoming solenoid with the outgoing at zero, over
//!    `[calibration] points` currents in `±half_range_a`, taking `duration_s` of simulated
//!    time (the paper's ≈ 20 min), fitted by
//!    `echolock-analysis` (FFT start, Levenberg–Marquardt) for ω_in and σ_in, scaled to the
//!    phase coil by the field-integral ratio, `Ω_p = ω_in B_p/B_in`, `σ_p = σ_in B_in/B_p`;
//! 2. **repeated four-point sets** for `run.duration_s`: the `echolock-core`
//!    [`FourPointSequencer`] drives the instrument through the raw-code interface (ADC code →
//!    volts → `step` → current → DAC code), exactly as the board does; each set's mean
//!    readings are refitted on the host with full uncertainties (noise pooled over the run).
//!
//! The method assumes Ω_p and σ_p stay as calibrated. When the beam energy drifts (a
//! `[beam.schedule]`), they do not, and the results are biased: the summary reports the
//! bias against the simulator's truth, set by set. Schedule times are absolute simulated
//! time: the calibration occupies `[0, [calibration] duration_s)`.
//!
//! The summary also gives the Cramér–Rao bounds for the run's noise (counting noise, white
//! electronic noise and ADC quantisation; the slow intensity drift is not in the bound) and
//! the estimator's efficiency, with and without the settling dead time.

use crate::closed_loop::wrap_rad;
use crate::config::{Config, ConfigError};
use crate::controller::{
    configured_response, converters, four_point_sequencer as sequencer,
    four_point_setting_error as setting_error, wide,
};
use echolock_analysis::calibration::{BeamEnergy, CalibrationFit, Codata, Envelope, fit_scan};
use echolock_analysis::cramer_rao::{self, ReadingNoise, SignalModel};
use echolock_analysis::four_point::{
    NPointDesign, NPointFit, NPointModel, NoiseModel, PolarisationEstimate,
};
use echolock_core::coil::{CoilDac, DetectorAdc};
use echolock_core::four_point::{FourPointResult, FourPointSequencer};
use echolock_sim::Instrument;

/// Where the phase coil's Ω_p and σ_p come from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Calibration {
    /// A simulated calibration scan of the incoming solenoid (the facility's procedure).
    Scan,
    /// Given values (no scan): for tests that isolate the four-point noise.
    Known {
        /// Ω_p (rad/A).
        omega_p_rad_per_a: f64,
        /// σ_p (A).
        sigma_p_a: f64,
    },
}

/// Which part of the run a sample belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// The calibration scan.
    Calibration,
    /// The four-point measurements.
    Measurement,
}

/// One sample of a four-point run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FourPointSample {
    /// Part of the run.
    pub phase: Phase,
    /// Time at the start of the interval (s).
    pub t_s: f64,
    /// Phase-coil current commanded (A, after DAC quantisation).
    pub command_a: f64,
    /// DAC code.
    pub dac_code: u16,
    /// Coil current averaged over the interval (A).
    pub coil_a: f64,
    /// Incoming-solenoid current (A).
    pub incoming_a: f64,
    /// Detector current at the end of the interval (A).
    pub detector_a: f64,
    /// ADC code of that sample.
    pub adc_code: u16,
}

/// One point of the calibration scan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanPoint {
    /// Incoming-solenoid current (A).
    pub incoming_a: f64,
    /// Mean detector reading (A).
    pub detector_a: f64,
}

/// The calibration's outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationResult {
    /// The scan.
    pub scan: Vec<ScanPoint>,
    /// The fit of the scan.
    pub fit: CalibrationFit,
    /// Beam energy and spread from the fit (with the incoming solenoid's field integral).
    pub beam: BeamEnergy,
    /// Simulated time the scan took (s).
    pub duration_s: f64,
    /// `B_in / B_p`: the factor from solenoid to phase-coil units.
    pub field_integral_ratio: f64,
    /// ω_in the simulator had during the scan (rad/A).
    pub true_omega_in_rad_per_a: f64,
    /// σ_in the simulator had during the scan (A).
    pub true_sigma_in_a: f64,
    /// Beam energy during the scan (meV).
    pub true_e0_mev: f64,
}

/// One four-point set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetRecord {
    /// Start of the set (s).
    pub t_start_s: f64,
    /// End of the set (s).
    pub t_end_s: f64,
    /// Beam energy at the middle of the set (meV).
    pub energy_mev: f64,
    /// Ω_p the simulator had at the middle of the set (rad/A).
    pub true_omega_p_rad_per_a: f64,
    /// The host's least-squares fit of the set's means (A).
    pub fit: NPointFit,
    /// With uncertainties for the run's pooled noise level.
    pub estimate: PolarisationEstimate,
    /// The controller's own (f32) result.
    pub onboard: FourPointResult,
    /// The sample changed during the set (a scan's step,
    /// [`run_four_point_with_sample`]): its residual is not noise, and the run's pooled
    /// noise level leaves it out.
    pub sample_changed: bool,
}

/// Cramér–Rao bounds (standard deviations) and efficiencies (bound variance / observed
/// variance) for one set.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Efficiency {
    /// Bound on |P| for this design (these currents, the counting time).
    pub design_polarisation_std: f64,
    /// Bound on δ for this design (rad).
    pub design_phase_std_rad: f64,
    /// PHYSICS.md §7 limit (Poisson, phase spread evenly) on |P| for the counting time.
    pub limit_counting_polarisation_std: f64,
    /// Same for δ (rad).
    pub limit_counting_phase_std_rad: f64,
    /// §7 limit on |P| had the whole set time (settling included) been counted.
    pub limit_total_polarisation_std: f64,
    /// Same for δ (rad).
    pub limit_total_phase_std_rad: f64,
    /// Efficiency of |P| against the design bound.
    pub design_polarisation: f64,
    /// Efficiency of δ against the design bound.
    pub design_phase: f64,
    /// Efficiency of |P| against the §7 limit for the counting time (no dead time).
    pub counting_polarisation: f64,
    /// Efficiency of δ against the §7 limit for the counting time.
    pub counting_phase: f64,
    /// Efficiency of |P| against the §7 limit for the whole time (settling dead time counted).
    pub total_polarisation: f64,
    /// Efficiency of δ against the §7 limit for the whole time.
    pub total_phase: f64,
}

/// Summary of a four-point run.
#[derive(Clone, Debug, PartialEq)]
pub struct FourPointSummary {
    /// The calibration (None for [`Calibration::Known`]).
    pub calibration: Option<CalibrationResult>,
    /// Ω_p used by the sequencer (rad/A).
    pub omega_p_rad_per_a: f64,
    /// σ_p used (A).
    pub sigma_p_a: f64,
    /// The set's currents (A).
    pub currents_a: Vec<f64>,
    /// Settling time per point (s), as used (whole samples).
    pub settle_s: f64,
    /// Dwell per point (s), as used.
    pub dwell_s: f64,
    /// Duration of one set (s).
    pub set_duration_s: f64,
    /// Every complete set.
    pub sets: Vec<SetRecord>,
    /// The noise model of the uncertainties, its scale pooled over the run's residuals:
    /// counting noise (variance ∝ mean reading) when the run has counting noise, white
    /// otherwise.
    pub noise_model: NoiseModel,
    /// rms noise per reading under that model (A).
    pub noise_a: f64,
    /// Mean |P| over the sets.
    pub polarisation: f64,
    /// Spread (standard deviation) of |P| over the sets.
    pub polarisation_std: f64,
    /// Mean δ over the sets (rad).
    pub phase_rad: f64,
    /// Spread of δ over the sets (rad).
    pub phase_std_rad: f64,
    /// rms of the per-set reported uncertainty of |P|.
    pub reported_polarisation_err: f64,
    /// rms of the per-set reported uncertainty of δ (rad).
    pub reported_phase_err_rad: f64,
    /// |P| the simulator was given.
    pub true_polarisation: f64,
    /// δ the simulator produces (rad).
    pub true_phase_rad: f64,
    /// Mean of |P| − true over the sets.
    pub polarisation_bias: f64,
    /// Mean of δ − true over the sets (rad).
    pub phase_bias_rad: f64,
    /// Largest |mean of |P| − true| over any eighth of the run (the drift bias shows here).
    pub max_segment_polarisation_bias: f64,
    /// Largest |mean of δ − true| over any eighth of the run (rad).
    pub max_segment_phase_bias_rad: f64,
    /// Largest difference between the controller's f32 |P| and the host's f64 one.
    pub onboard_max_polarisation_diff: f64,
    /// Bounds and efficiencies.
    pub efficiency: Efficiency,
    /// Beam energy at the start and at the end of the measurement (meV).
    pub energy_mev: (f64, f64),
    /// Ω_p the simulator had at the start and end of the measurement (rad/A).
    pub true_omega_p_rad_per_a: (f64, f64),
    /// Invalid samples seen by the controller.
    pub invalid_samples: u64,
    /// Samples simulated (calibration and measurement).
    pub samples: u64,
    /// Simulated time (s), calibration included.
    pub sim_seconds: f64,
}

/// Receives a run's samples as they happen.
pub trait FourPointObserver {
    /// Every sample (calibration and measurement).
    fn sample(&mut self, _sample: &FourPointSample) {}
    /// A completed set (with the uncertainties of the per-set residuals, if any; the
    /// summary's sets carry the pooled ones).
    fn set(&mut self, _set: &SetRecord) {}
    /// Fraction of the run done.
    fn progress(&mut self, _fraction: f64) {}
}

/// An observer that keeps nothing.
pub struct Discard;
impl FourPointObserver for Discard {}

/// The simulated instrument and its converters as a run goes on: the ADC code the
/// controller reads next, and the samples done of all the run's.
struct Bench {
    inst: Instrument,
    dac: CoilDac,
    adc: DetectorAdc,
    code_in: u16,
    done: u64,
    total: u64,
    progress_every: u64,
}

impl Bench {
    /// One sample done; progress reported about a hundred times per run.
    fn tick<O: FourPointObserver>(&mut self, observer: &mut O) {
        self.done += 1;
        if self.done % self.progress_every == 0 {
            observer.progress(self.done as f64 / self.total as f64);
        }
    }
}

/// Run the calibration (if asked) and then four-point sets for `config.run.duration_s`.
pub fn run_four_point<O: FourPointObserver>(
    config: &Config,
    calibration: Calibration,
    observer: &mut O,
) -> Result<FourPointSummary, ConfigError> {
    run_four_point_with_sample(config, calibration, &[], observer)
}

/// [`run_four_point`] with the sample changing during the run (a spin-echo scan): from each
/// `(t_s, S)` of `sample_steps` on (times from the start of the calibration scan), the
/// sample factor is `S` ([`Instrument::set_sample_schedule`]); the summary's truth and
/// biases are the last one's.
pub fn run_four_point_with_sample<O: FourPointObserver>(
    config: &Config,
    calibration: Calibration,
    sample_steps: &[(f64, echolock_physics::Complex64)],
    observer: &mut O,
) -> Result<FourPointSummary, ConfigError> {
    config.validate()?;
    let mut inst = config.new_instrument()?;
    inst.set_sample_schedule(sample_steps)?;
    let (dac, adc) = converters(config).map_err(setting_error)?;
    let fs = config.run.sample_rate_hz;
    let cal_samples = match calibration {
        Calibration::Scan => (config.calibration.duration_s * fs).round() as u64,
        Calibration::Known { .. } => 0,
    };
    let meas_samples = (config.run.duration_s * fs).round() as u64;
    let total = cal_samples + meas_samples;
    let code_in = inst.adc_code(inst.probe().detector_a);
    let mut bench = Bench {
        inst,
        dac,
        adc,
        code_in,
        done: 0,
        total,
        progress_every: (total / 100).max(1),
    };

    // Settings that cannot work are refused before the (long) calibration scan, with the
    // nominal Ω_p and σ_p of the configured instrument.
    {
        let e0 = config.beam.energy_mev;
        let w = echolock_physics::precession_constant_rad_per_a(
            config.phase_coil.field_integral_t_m_per_a,
            e0,
        );
        let s = echolock_physics::envelope_width_a(w, config.beam.wavelength_spread_rel.max(1e-6));
        let seq = sequencer(config, w, s)?;
        // A run without a complete set measures nothing (it reported |P| = 0 ± 0).
        let per_set = seq.config.samples_per_set();
        if meas_samples < per_set {
            return Err(ConfigError::new(
                "run.duration_s",
                config.run.duration_s,
                format!(
                    "gives no complete four-point set: a set takes {} s (`[four_point] points` × (settle_s + dwell_s)); the calibration scan comes before, in `[calibration] duration_s`",
                    per_set as f64 / fs
                ),
            ));
        }
    }

    let (omega_p, sigma_p, cal) = match calibration {
        Calibration::Known {
            omega_p_rad_per_a,
            sigma_p_a,
        } => (omega_p_rad_per_a, sigma_p_a, None),
        Calibration::Scan => {
            let cal = calibrate(config, &mut bench, cal_samples, observer)?;
            let omega_p = cal.fit.omega0_rad_per_a.value / cal.field_integral_ratio;
            let sigma_p = cal.fit.sigma_a.value * cal.field_integral_ratio.abs();
            (omega_p, sigma_p, Some(cal))
        }
    };

    let mut seq = sequencer(config, omega_p, sigma_p)?;
    let currents: Vec<f64> = seq.config.currents_a().iter().map(|&c| c as f64).collect();
    let points = config.four_point.points;
    let design = NPointDesign::new(
        &NPointModel {
            omega_rad_per_a: omega_p,
            envelope_width_a: sigma_p,
            reference_a: 0.0,
        },
        &currents,
    )
    .map_err(|e| ConfigError::new("four_point.points", points, e))?;
    let t0 = bench.inst.time_s();
    let changes: Vec<f64> = sample_steps.iter().map(|s| s.0).collect();
    let mut sets = measure(
        config,
        &mut bench,
        &mut seq,
        &design,
        (meas_samples, &changes),
        observer,
    )?;
    observer.progress(1.0);

    if seq.invalid_samples() > 0 {
        return Err(saturated(
            config,
            "four-point sets",
            u64::from(seq.invalid_samples()),
        ));
    }
    let (noise_model, noise_a) = pool_noise(config, &design, &mut sets);
    let truth = bench.inst.true_polarisation();
    let (tp, td) = (truth.norm(), truth.arg());
    let stats = SetStatistics::of(&sets, tp, td);
    if !sets.is_empty() {
        crate::finite::estimates(
            "four-point",
            &[
                ("|P|", stats.pol),
                ("δ", stats.dphase),
                ("Ω_p", omega_p),
                ("σ_p", sigma_p),
            ],
        )?;
    }
    let dt = 1.0 / fs;
    let settle_n = seq.config.settle_samples() as f64;
    let dwell_n = seq.config.dwell_samples() as f64;
    let efficiency = efficiency(
        config,
        &currents,
        omega_p,
        sigma_p,
        (tp, td),
        (settle_n, dwell_n),
        (stats.pol_std, stats.phase_std),
    );
    let b_p = config.phase_coil.field_integral_t_m_per_a;
    let t_end = bench.inst.time_s();
    let e_start = bench.inst.energy_mev_at(t0);
    let e_end = bench.inst.energy_mev_at(t_end);
    let onboard_diff = sets
        .iter()
        .map(|s| (s.onboard.polarisation as f64 - s.estimate.p_mag).abs())
        .fold(0.0, f64::max);
    let n = sets.len() as f64;
    let rms = |f: &dyn Fn(&SetRecord) -> f64| {
        (sets.iter().map(|s| f(s).powi(2)).sum::<f64>() / n.max(1.0)).sqrt()
    };
    Ok(FourPointSummary {
        calibration: cal,
        omega_p_rad_per_a: omega_p,
        sigma_p_a: sigma_p,
        currents_a: currents,
        settle_s: settle_n * dt,
        dwell_s: dwell_n * dt,
        set_duration_s: seq.config.samples_per_set() as f64 * dt,
        noise_model,
        noise_a,
        polarisation: stats.pol,
        polarisation_std: stats.pol_std,
        phase_rad: wrap_rad(td + stats.dphase),
        phase_std_rad: stats.phase_std,
        reported_polarisation_err: rms(&|s| s.estimate.p_mag_err),
        reported_phase_err_rad: rms(&|s| s.estimate.phase_err_rad),
        true_polarisation: tp,
        true_phase_rad: td,
        polarisation_bias: stats.pol - tp,
        phase_bias_rad: stats.dphase,
        max_segment_polarisation_bias: stats.segment_p,
        max_segment_phase_bias_rad: stats.segment_d,
        onboard_max_polarisation_diff: onboard_diff,
        efficiency,
        energy_mev: (e_start, e_end),
        true_omega_p_rad_per_a: (
            echolock_physics::precession_constant_rad_per_a(b_p, e_start),
            echolock_physics::precession_constant_rad_per_a(b_p, e_end),
        ),
        invalid_samples: seq.invalid_samples() as u64,
        samples: total,
        sim_seconds: t_end,
        sets,
    })
}

/// The refusal of a run whose readings reached the ADC's rails: clipped readings would
/// give a confidently wrong |P| (a saturating signal gave |P| = 1.43 ± 0.0003 for 0.358).
fn saturated(config: &Config, part: &str, samples: u64) -> ConfigError {
    let d = &config.detector;
    let top_v = (config.beam.detector_current_a * (1.0 + config.beam.polarisation)
        + d.background_a)
        * d.electrometer_v_per_a;
    ConfigError::new(
        "beam.detector_current_a",
        config.beam.detector_current_a,
        format!(
            "{samples} samples of the {part} were at the ADC's rails (code 0 or full scale), so their readings are clipped and |P| would be wrong: the signal reaches up to {top_v:.3} V (C·(1 + `[beam] polarisation`) + background, × `[detector] electrometer_v_per_a`) against `[detector] adc_full_scale_v` = {} V; lower the current or the gain, or raise the full scale",
            echolock_sim::config::show(d.adc_full_scale_v)
        ),
    )
}

/// The calibration scan of the incoming solenoid (the outgoing at zero, the phase coil at
/// zero current), `cal_samples` long, and its fit.
fn calibrate<O: FourPointObserver>(
    config: &Config,
    bench: &mut Bench,
    cal_samples: u64,
    observer: &mut O,
) -> Result<CalibrationResult, ConfigError> {
    let k = &config.calibration;
    let fs = config.run.sample_rate_hz;
    let dt = 1.0 / fs;
    let volts_per_a = config.detector.electrometer_v_per_a;
    let b_in = config.solenoids.incoming_field_integral_t_m_per_a;
    let b_p = config.phase_coil.field_integral_t_m_per_a;
    if b_in == 0.0 {
        return Err(ConfigError::new(
            "solenoids.incoming_field_integral_t_m_per_a",
            b_in,
            "must be non-zero for a calibration scan of the incoming solenoid",
        ));
    }
    let n = k.points as u64;
    let per_point = cal_samples / n;
    // The same settling as the four-point steps, at most half a point.
    let settle_n = {
        let settle_s = wide(config.four_point.settle_s);
        let s = if settle_s == -1.0 {
            configured_response(config).tau_s as f64
                + 5.0 / core::f64::consts::TAU
                    * (1.0 / config.detector.f1_hz + 1.0 / config.detector.f2_hz)
        } else {
            settle_s
        };
        ((s * fs).ceil() as u64).max(1).min(per_point / 2)
    };
    if per_point < 2 {
        return Err(ConfigError::new(
            "calibration.duration_s",
            k.duration_s,
            format!(
                "gives fewer than 2 samples per calibration point ({} points at {fs} Hz)",
                n
            ),
        ));
    }
    let h = k.half_range_a;
    let zero = bench.dac.code(0.0);
    let mut scan = Vec::with_capacity(n as usize);
    let e0 = bench.inst.energy_mev();
    let max_code = bench.adc.max_code();
    let mut rails = 0u64;
    for j in 0..n {
        let i_in = -h + 2.0 * h * j as f64 / (n - 1) as f64;
        bench.inst.set_solenoid_currents(i_in, 0.0);
        let (mut sum, mut count) = (0.0f64, 0u64);
        for s in 0..per_point {
            let y = bench.adc.volts(bench.code_in) as f64;
            if s >= settle_n {
                sum += y;
                count += 1;
                if bench.code_in == 0 || bench.code_in >= max_code {
                    rails += 1;
                }
            }
            bench.code_in = bench.inst.step_raw(zero);
            let p = *bench.inst.probe();
            crate::finite::sample(
                "four-point calibration scan",
                bench.inst.time_s() - dt,
                p.detector_a,
                p.coil_current_a,
            )?;
            observer.sample(&FourPointSample {
                phase: Phase::Calibration,
                t_s: bench.inst.time_s() - dt,
                command_a: bench.dac.current_a(zero) as f64,
                dac_code: zero,
                coil_a: p.coil_current_a,
                incoming_a: i_in,
                detector_a: p.detector_a,
                adc_code: bench.code_in,
            });
            bench.tick(observer);
        }
        scan.push(ScanPoint {
            incoming_a: i_in,
            detector_a: sum / count as f64 / volts_per_a,
        });
    }
    // Whatever remains of the scan's time (rounding) is spent at the last point.
    while bench.done < cal_samples {
        bench.code_in = bench.inst.step_raw(zero);
        bench.done += 1;
    }
    bench.inst.set_solenoid_currents(
        config.solenoids.incoming_current_a,
        config.solenoids.outgoing_current_a,
    );
    if rails > 0 {
        return Err(saturated(config, "calibration scan", rails));
    }
    let currents: Vec<f64> = scan.iter().map(|p| p.incoming_a).collect();
    let readings: Vec<f64> = scan.iter().map(|p| p.detector_a).collect();
    let fit = fit_scan(&currents, &readings, Envelope::Gaussian).map_err(|e| {
        ConfigError::new(
            "calibration.points",
            k.points,
            format!("the simulated calibration scan could not be fitted: {e}"),
        )
    })?;
    // The simulator's own constants (CODATA) turn ω_in into the beam energy.
    let beam = fit
        .beam_energy(b_in, &Codata)
        .map_err(|e| ConfigError::new("solenoids.incoming_field_integral_t_m_per_a", b_in, e))?;
    let true_omega_in = echolock_physics::precession_constant_rad_per_a(b_in, e0);
    Ok(CalibrationResult {
        scan,
        beam,
        duration_s: cal_samples as f64 * dt,
        field_integral_ratio: b_in / b_p,
        true_omega_in_rad_per_a: true_omega_in,
        true_sigma_in_a: echolock_physics::envelope_width_a(
            true_omega_in,
            config.beam.wavelength_spread_rel,
        ),
        true_e0_mev: e0,
        fit,
    })
}

/// The four-point sets for `samples`: the sequencer drives the instrument through the raw
/// codes, and each set's means are refitted on the host with the set's own residual noise
/// (replaced by the pooled level at the end).
fn measure<O: FourPointObserver>(
    config: &Config,
    bench: &mut Bench,
    seq: &mut FourPointSequencer,
    design: &NPointDesign,
    (samples, changes_s): (u64, &[f64]),
    observer: &mut O,
) -> Result<Vec<SetRecord>, ConfigError> {
    let points = config.four_point.points;
    let dt = 1.0 / config.run.sample_rate_hz;
    let volts_per_a = config.detector.electrometer_v_per_a;
    let bkg = config.detector.background_a;
    let b_p = config.phase_coil.field_integral_t_m_per_a;
    let incoming0 = config.solenoids.incoming_current_a;
    let mut sets: Vec<SetRecord> = Vec::new();
    let mut set_start = bench.inst.time_s();
    let mut last_sets = 0;
    for _ in 0..samples {
        let y = bench.adc.volts(bench.code_in);
        let cmd = seq.step(y);
        let code = bench.dac.code(cmd);
        bench.code_in = bench.inst.step_raw(code);
        let p = *bench.inst.probe();
        crate::finite::sample(
            "four-point",
            bench.inst.time_s() - dt,
            p.detector_a,
            p.coil_current_a,
        )?;
        observer.sample(&FourPointSample {
            phase: Phase::Measurement,
            t_s: bench.inst.time_s() - dt,
            command_a: bench.dac.current_a(code) as f64,
            dac_code: code,
            coil_a: p.coil_current_a,
            incoming_a: incoming0,
            detector_a: p.detector_a,
            adc_code: bench.code_in,
        });
        if seq.completed_sets() != last_sets {
            last_sets = seq.completed_sets();
            let r = *seq.latest();
            // The set ends with the interval just commanded (its last read is this one).
            let t_end = bench.inst.time_s() - dt;
            let means: Vec<f64> = r.means[..points as usize]
                .iter()
                .map(|&v| v as f64 / volts_per_a)
                .collect();
            let fit = design
                .fit(&means)
                .map_err(|e| ConfigError::new("four_point.points", points, e))?;
            // An exact fit (a noiseless run) gets a negligible floor instead of a zero.
            let own = fit.residual_sigma().unwrap_or(0.0).max(1e-30);
            let estimate = design
                .estimate(&fit, NoiseModel::White(own), bkg)
                .map_err(|e| ConfigError::new("four_point.points", points, e))?;
            let t_mid = 0.5 * (set_start + t_end);
            let e_mid = bench.inst.energy_mev_at(t_mid);
            let rec = SetRecord {
                t_start_s: set_start,
                t_end_s: t_end,
                energy_mev: e_mid,
                true_omega_p_rad_per_a: echolock_physics::precession_constant_rad_per_a(b_p, e_mid),
                fit,
                estimate,
                onboard: r,
                sample_changed: changes_s
                    .iter()
                    .any(|&t| t > set_start + 0.5 * dt && t < t_end - 0.5 * dt),
            };
            observer.set(&rec);
            sets.push(rec);
            set_start = t_end;
        }
        bench.tick(observer);
    }
    Ok(sets)
}

/// The run's noise model, its scale pooled over the sets' residuals: counting noise
/// (variance ∝ mean) when the run has it, white noise otherwise; either way the level comes
/// from the residuals, not the configuration. Every set's uncertainties are recomputed with
/// it; returns the model and the rms noise per reading.
fn pool_noise(config: &Config, design: &NPointDesign, sets: &mut [SetRecord]) -> (NoiseModel, f64) {
    let bkg = config.detector.background_a;
    let counting = config.noise.enabled && config.noise.count_rate_per_s > 0.0;
    let noise_sets = || sets.iter().filter(|s| !s.sample_changed);
    let dof: usize = noise_sets().map(|s| s.fit.dof).sum();
    let rss: f64 = noise_sets().map(|s| s.fit.rss).sum();
    let white = if dof > 0 {
        (rss / dof as f64).sqrt()
    } else {
        0.0
    };
    let shot_scale: f64 = noise_sets().map(|s| design.shot_rss_scale(&s.fit)).sum();
    let noise_model = if counting && shot_scale > 0.0 && rss > 0.0 {
        NoiseModel::Shot(rss / shot_scale)
    } else {
        NoiseModel::White(white)
    };
    let mut noise_sq = 0.0;
    if rss > 0.0 {
        for s in sets.iter_mut() {
            if let Ok(e) = design.estimate(&s.fit, noise_model, bkg) {
                s.estimate = e;
            }
            noise_sq += s.estimate.noise * s.estimate.noise;
        }
    }
    (noise_model, (noise_sq / sets.len().max(1) as f64).sqrt())
}

/// Mean, spread and largest segment bias of the sets' |P| and δ against the truth.
struct SetStatistics {
    pol: f64,
    pol_std: f64,
    dphase: f64,
    phase_std: f64,
    segment_p: f64,
    segment_d: f64,
}

impl SetStatistics {
    fn of(sets: &[SetRecord], tp: f64, td: f64) -> Self {
        let n = sets.len() as f64;
        let mean = |f: &dyn Fn(&SetRecord) -> f64| sets.iter().map(f).sum::<f64>() / n.max(1.0);
        let std = |f: &dyn Fn(&SetRecord) -> f64, mu: f64| {
            if sets.len() > 1 {
                (sets.iter().map(|s| (f(s) - mu).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
            } else {
                0.0
            }
        };
        let phase_rel = |s: &SetRecord| wrap_rad(s.estimate.phase_rad - td);
        let pol = mean(&|s| s.estimate.p_mag);
        let pol_std = std(&|s| s.estimate.p_mag, pol);
        let dphase = mean(&phase_rel);
        let phase_std = std(&phase_rel, dphase);
        let segments = 8usize.min(sets.len().max(1));
        let (mut segment_p, mut segment_d) = (0.0f64, 0.0f64);
        if !sets.is_empty() {
            for chunk in sets.chunks(sets.len().div_ceil(segments)) {
                let k = chunk.len() as f64;
                let bp = chunk.iter().map(|s| s.estimate.p_mag - tp).sum::<f64>() / k;
                let bd = chunk.iter().map(phase_rel).sum::<f64>() / k;
                segment_p = segment_p.max(bp.abs());
                segment_d = segment_d.max(bd.abs());
            }
        }
        SetStatistics {
            pol,
            pol_std,
            dphase,
            phase_std,
            segment_p,
            segment_d,
        }
    }
}

/// Cramér–Rao bounds for this run's noise and the efficiencies of the observed spreads
/// `(σ|P|, σδ)`: against the bound of this design (these currents, the counting time) and
/// against the PHYSICS.md §7 limit with and without the settling dead time.
fn efficiency(
    config: &Config,
    currents: &[f64],
    omega_p: f64,
    sigma_p: f64,
    (tp, td): (f64, f64),
    (settle_n, dwell_n): (f64, f64),
    (pol_std, phase_std): (f64, f64),
) -> Efficiency {
    let fs = config.run.sample_rate_hz;
    let dt = 1.0 / fs;
    let points = config.four_point.points;
    let bkg = config.detector.background_a;
    let volts_per_a = config.detector.electrometer_v_per_a;
    let c_prime = config.beam.detector_current_a;
    let model = SignalModel {
        omega_rad_per_a: omega_p,
        envelope_width_a: sigma_p,
        reference_a: 0.0,
        background: bkg,
        c_prime,
        polarisation: tp,
        phase_rad: td,
    };
    let nz = &config.noise;
    let mean_signal = c_prime + bkg;
    let rate = if nz.enabled { nz.count_rate_per_s } else { 0.0 };
    let dwell_t = dwell_n * dt;
    let lsb_a =
        config.detector.adc_full_scale_v / (1u64 << config.detector.adc_bits) as f64 / volts_per_a;
    let white = if nz.enabled {
        nz.electronic_noise_a_per_rt_hz * (0.5 * fs).sqrt()
    } else {
        0.0
    };
    let gaussian = ((white * white + lsb_a * lsb_a / 12.0) / dwell_n).sqrt();
    // The detector poles low-pass the counting noise before it is sampled: the dwell
    // mean then averages counts over a slightly longer effective window.
    let filter = dwell_variance_factor(
        config.detector.f1_hz,
        config.detector.f2_hz,
        fs,
        dwell_n as usize,
    );
    let noise = ReadingNoise {
        gaussian,
        counts_per_unit: if rate > 0.0 {
            dwell_t * rate / mean_signal / filter
        } else {
            0.0
        },
    };
    let design_b = cramer_rao::bounds(&model, currents, &[noise]);
    let frac = dwell_n / (dwell_n + settle_n);
    let (lim_c, lim_t) = if rate > 0.0 {
        let vis = c_prime * tp / mean_signal;
        let to_p = mean_signal / c_prime;
        let n_count = rate * points as f64 * dwell_t / filter;
        let [vp, vd] = cramer_rao::poisson_even(n_count, vis);
        let (vp, vd) = (vp * to_p * to_p, vd);
        (Some((vp, vd)), Some((vp * frac, vd * frac)))
    } else {
        (None, None)
    };
    let var_p = pol_std * pol_std;
    let var_d = phase_std * phase_std;
    let eff = |b: f64, v: f64| if v > 0.0 { b / v } else { 0.0 };
    let mut e = Efficiency::default();
    if let Some(b) = design_b {
        e.design_polarisation_std = b.polarisation_std();
        e.design_phase_std_rad = b.phase_std_rad();
        e.design_polarisation = eff(b.var_polarisation, var_p);
        e.design_phase = eff(b.var_phase_rad2, var_d);
    }
    if let (Some((cp, cd)), Some((tpv, tdv))) = (lim_c, lim_t) {
        e.limit_counting_polarisation_std = cp.sqrt();
        e.limit_counting_phase_std_rad = cd.sqrt();
        e.limit_total_polarisation_std = tpv.sqrt();
        e.limit_total_phase_std_rad = tdv.sqrt();
        e.counting_polarisation = eff(cp, var_p);
        e.counting_phase = eff(cd, var_d);
        e.total_polarisation = eff(tpv, var_p);
        e.total_phase = eff(tdv, var_d);
    }
    e
}

/// `n Σ_s g_s²` for the mean of `n` samples of white noise passed through the detector's
/// two poles (`g` = the window convolved with the poles' impulse response, sampled at
/// `fs`): the factor by which the poles reduce the variance of a dwell mean (≈ T/(T + τ1 +
/// τ2) for a dwell T much longer than the time constants).
pub fn dwell_variance_factor(f1_hz: f64, f2_hz: f64, fs: f64, n: usize) -> f64 {
    if n == 0 {
        return 1.0;
    }
    let decay = |f: f64| {
        if f.is_infinite() {
            0.0
        } else {
            (-core::f64::consts::TAU * f / fs).exp()
        }
    };
    let (a1, a2) = (decay(f1_hz), decay(f2_hz));
    // Impulse response of y_k = a y_{k−1} + (1 − a) x_k, twice.
    let mut h = Vec::new();
    let (mut y1, mut y2) = (0.0f64, 0.0f64);
    for k in 0..1_000_000 {
        let x = if k == 0 { 1.0 } else { 0.0 };
        y1 = a1 * y1 + (1.0 - a1) * x;
        y2 = a2 * y2 + (1.0 - a2) * y1;
        h.push(y2);
        if k > 8 && y1 < 1e-13 && y2 < 1e-13 {
            break;
        }
    }
    // g_s = (1/n) Σ_{t in window} h_{t − s}: the window [0, n) against inputs s ≤ n − 1.
    let mut cum = vec![0.0f64; h.len() + 1];
    for (k, v) in h.iter().enumerate() {
        cum[k + 1] = cum[k] + v;
    }
    let m = h.len();
    let tail = |lo: isize, hi: isize| -> f64 {
        // Σ h_k for k in [lo, hi], clipped to [0, m).
        let lo = lo.max(0) as usize;
        let hi = (hi + 1).min(m as isize);
        if hi as usize <= lo {
            0.0
        } else {
            cum[hi as usize] - cum[lo]
        }
    };
    let mut sum_g2 = 0.0;
    let first = -(m as isize);
    for s in first..n as isize {
        // Samples t = 0..n−1 see input s with lag t − s.
        let g = tail(-s, n as isize - 1 - s) / n as f64;
        sum_g2 += g * g;
    }
    n as f64 * sum_g2
}

#[cfg(test)]
mod tests {
    use super::*;
    use echolock_sim::config::ScheduleKind;

    #[test]
    fn dwell_variance_factor_is_about_t_over_t_plus_tau() {
        // No poles: the mean of n white samples.
        assert!(
            (dwell_variance_factor(f64::INFINITY, f64::INFINITY, 1000.0, 100) - 1.0).abs() < 1e-12
        );
        // Table I poles, 1 s dwell: T/(T + τ1 + τ2) with τ = 1/2πf.
        let tau = 1.0 / (core::f64::consts::TAU * 14.61) + 1.0 / (core::f64::consts::TAU * 84.6);
        let f = dwell_variance_factor(14.61, 84.6, 1000.0, 1000);
        assert!((f - 1.0 / (1.0 + tau)).abs() < 2e-3, "{f}");
    }

    fn quick(mut c: Config) -> Config {
        c.four_point.dwell_s = 0.2;
        c.four_point.settle_s = -1.0;
        c
    }

    #[test]
    fn noiseless_run_recovers_the_truth() {
        let mut c = quick(Config::default());
        c.noise.enabled = false;
        c.run.duration_s = 10.0;
        let omega = inst_omega(&c);
        let s = run_four_point(
            &c,
            Calibration::Known {
                omega_p_rad_per_a: omega,
                sigma_p_a: echolock_physics::envelope_width_a(omega, c.beam.wavelength_spread_rel),
            },
            &mut Discard,
        )
        .unwrap();
        assert_eq!(s.sets.len(), (10.0 / s.set_duration_s) as usize);
        // Only ADC quantisation and the residual settling tail remain.
        assert!((s.polarisation - s.true_polarisation).abs() < 2e-3, "{s:?}");
        assert!(wrap(s.phase_rad - s.true_phase_rad).abs() < 5e-3);
        assert!(s.onboard_max_polarisation_diff < 1e-4);
    }

    fn wrap(x: f64) -> f64 {
        crate::closed_loop::wrap_rad(x)
    }

    fn inst_omega(c: &Config) -> f64 {
        echolock_physics::precession_constant_rad_per_a(
            c.phase_coil.field_integral_t_m_per_a,
            c.beam.energy_mev,
        )
    }

    /// The calibration scan finds Ω_p and σ_p, and with a constant beam the four-point
    /// results are unbiased within their scatter.
    #[test]
    fn calibration_then_unbiased_measurement() {
        let mut c = Config::default();
        c.run.duration_s = 120.0;
        let s = run_four_point(&c, Calibration::Scan, &mut Discard).unwrap();
        let cal = s.calibration.as_ref().unwrap();
        let w = &cal.fit.omega0_rad_per_a;
        assert!(
            (w.value - cal.true_omega_in_rad_per_a).abs() < 4.0 * w.err,
            "{w:?} vs {}",
            cal.true_omega_in_rad_per_a
        );
        assert!((cal.duration_s - 1200.0).abs() < 1e-6);
        assert!((s.omega_p_rad_per_a / inst_omega(&c) - 1.0).abs() < 1e-4);
        let err = s.polarisation_std / (s.sets.len() as f64).sqrt();
        assert!(
            (s.polarisation - s.true_polarisation).abs() < 4.0 * err + 2e-4,
            "{} vs {}",
            s.polarisation,
            s.true_polarisation
        );
        assert!(s.sim_seconds > 1319.0);
    }

    /// A beam-energy ramp after the calibration biases the four-point result.
    #[test]
    fn energy_drift_biases_the_result() {
        let run = |drift: bool| {
            let mut c = quick(Config::default());
            c.run.duration_s = 200.0;
            c.calibration.duration_s = 300.0;
            if drift {
                c.beam.schedule.kind = ScheduleKind::NozzleRamp;
                c.beam.schedule.start_s = 320.0;
                c.beam.schedule.duration_s = 100.0;
            }
            run_four_point(&c, Calibration::Scan, &mut Discard).unwrap()
        };
        let steady = run(false);
        let drifting = run(true);
        let noise = steady.polarisation_std / 3.0; // a segment averages ≥ 9 sets
        assert!(
            steady.max_segment_polarisation_bias < 4.0 * noise + 5e-4,
            "{steady:?}"
        );
        assert!(
            drifting.max_segment_polarisation_bias > 20.0 * noise,
            "{} vs noise {noise}",
            drifting.max_segment_polarisation_bias
        );
        assert!(drifting.energy_mev.1 > 9.4);
    }

    /// Monte Carlo through the whole simulated instrument (raw codes, detector poles, ADC,
    /// counting and electronic noise; the slow intensity drift off): the reported
    /// uncertainties match the set-to-set scatter to 3 Monte Carlo errors, and the efficiency against
    /// the Cramér–Rao bounds is reported with and without the settling dead time.
    #[test]
    fn reported_uncertainties_match_the_scatter_and_efficiency_is_reported() {
        let mut c = Config::default();
        c.noise.intensity_drift_rel = 0.0;
        c.four_point.dwell_s = 0.1;
        c.four_point.settle_s = -1.0;
        c.run.seed = 11;
        let omega = inst_omega(&c);
        let sets = 1200.0;
        c.run.duration_s = sets * 4.0 * 0.171;
        let s = run_four_point(
            &c,
            Calibration::Known {
                omega_p_rad_per_a: omega,
                sigma_p_a: echolock_physics::envelope_width_a(omega, c.beam.wavelength_spread_rel),
            },
            &mut Discard,
        )
        .unwrap();
        assert_eq!(s.sets.len(), 1200);
        assert!(matches!(s.noise_model, NoiseModel::Shot(_)));
        let e = &s.efficiency;
        eprintln!(
            "four-point on the simulator, {} sets of 4 × ({} s settle + {} s dwell): sd|P| {:.3e} (reported {:.3e}), sd δ {:.3e} (reported {:.3e})",
            s.sets.len(),
            s.settle_s,
            s.dwell_s,
            s.polarisation_std,
            s.reported_polarisation_err,
            s.phase_std_rad,
            s.reported_phase_err_rad
        );
        eprintln!(
            "  efficiency |P|: design {:.3}, §7 counting {:.3}, §7 incl. settling {:.3}; δ: {:.3}, {:.3}, {:.3}",
            e.design_polarisation,
            e.counting_polarisation,
            e.total_polarisation,
            e.design_phase,
            e.counting_phase,
            e.total_phase
        );
        // To 3 Monte Carlo errors of the observed spread: 3/√(2(sets − 1)) = 6.1 % for 1200
        // sets (measured +2.9 % in |P|, +1.0 % in δ).
        let mc = 3.0 / (2.0 * (sets - 1.0)).sqrt();
        assert!((s.reported_polarisation_err / s.polarisation_std - 1.0).abs() < mc);
        assert!((s.reported_phase_err_rad / s.phase_std_rad - 1.0).abs() < mc);
        // The estimator is close to efficient for its design (the variance's own Monte Carlo
        // error is √(2/(sets − 1)) = 4.1 %, the bounds are about 4 of those around 0.97), and
        // against the counting-time limit too (measured 0.99 and 0.96); the dead time
        // costs exactly the fraction of time not counted (here 71 of 171 ms).
        for eff in [
            e.design_polarisation,
            e.design_phase,
            e.counting_polarisation,
            e.counting_phase,
        ] {
            assert!((0.8..1.15).contains(&eff), "{e:?}");
        }
        let frac = s.dwell_s / (s.dwell_s + s.settle_s);
        assert!((e.total_polarisation / e.counting_polarisation - frac).abs() < 1e-9);
        assert!((e.total_phase / e.counting_phase - frac).abs() < 1e-9);
        // Unbiased within 4 standard errors (plus the settling tail, ≪ the noise).
        let sem = s.polarisation_std / (s.sets.len() as f64).sqrt();
        assert!(
            (s.polarisation - s.true_polarisation).abs() < 4.0 * sem + 2e-4,
            "{s:?}"
        );
    }
}
