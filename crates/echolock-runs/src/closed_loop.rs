//! Closed loop: the `echolock-core` spin-rotator drives the simulated instrument through the
//! raw-code interface, exactly as the board does: ADC code → volts → `SpinRotator::step` →
//! coil current → DAC code → instrument → next ADC code.
//!
//! Memory does not grow with the run length: samples and periods are handed to an
//! [`Observer`] as they happen and the summary is computed on line.

use crate::config::{Config, ConfigError};
use crate::controller::{converters, spin_rotator, wide};
use echolock_core::{
    PeriodStatistics, Readout, ResponseModel, SawtoothModel, SpinRotator, Window, WindowEstimate,
};
use echolock_sim::Instrument;

/// One sample of a closed-loop run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopSample {
    /// Time at the start of the interval (s).
    pub t_s: f64,
    /// Coil current commanded (A, after DAC quantisation).
    pub command_a: f64,
    /// DAC code.
    pub dac_code: u16,
    /// Coil current averaged over the interval (A).
    pub coil_a: f64,
    /// Detector current sampled at the end of the interval (A).
    pub detector_a: f64,
    /// ADC code of that sample.
    pub adc_code: u16,
}

/// One sawtooth period of a closed-loop run (the controller's read-outs of it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopPeriod {
    /// Time at the end of the period (s).
    pub t_s: f64,
    /// Sawtooth amplitude during the period (A).
    pub amplitude_a: f64,
    /// Centre offset of the sawtooth during the period (A).
    pub centre_offset_a: f64,
    /// π/Ω0 at the middle of the period (A).
    pub perfect_amplitude_a: f64,
    /// The controller's estimate of π/Ω0 after the period (A).
    pub amplitude_estimate_a: f64,
    /// Its relative standard deviation (∞ while acquiring).
    pub amplitude_uncertainty_rel: f64,
    /// The period's relative amplitude error as the controller measured it.
    pub amplitude_error: f64,
    /// The acquisition detector's error (≈ −(a/a0 − 1); 0 while tracking).
    pub error: f64,
    /// |P| read-out.
    pub polarisation: f64,
    /// δ read-out (rad).
    pub phase_rad: f64,
    /// DC level C (V at the ADC).
    pub offset_v: f64,
    /// The tracking estimator runs.
    pub tracking: bool,
    /// Locked flag.
    pub locked: bool,
    /// Holding flag (the period carried almost no information on the amplitude).
    pub holding: bool,
    /// No NaN or saturated sample in the period.
    pub valid: bool,
    /// Beam energy at the middle of the period (meV).
    pub energy_mev: f64,
    /// Nozzle temperature at the middle of the period (K).
    pub nozzle_k: f64,
    /// What the window read-out takes from the period.
    pub statistics: PeriodStatistics,
    /// The statistics' model the controller used.
    pub model: SawtoothModel,
}

/// Receives a run's samples and periods as they happen.
pub trait Observer {
    /// A sample (every sample).
    fn sample(&mut self, _sample: &LoopSample) {}
    /// A completed period.
    fn period(&mut self, _period: &LoopPeriod) {}
    /// Fraction of the run done (called about a hundred times per run).
    fn progress(&mut self, _fraction: f64) {}
    /// Whether to stop the run now (asked after each progress report). A stopped run returns
    /// at once with a summary that means nothing, for the caller to discard; the Python
    /// package stops on Ctrl-C with it.
    fn cancelled(&mut self) -> bool {
        false
    }
    /// Whether [`Self::sample`] is wanted. An observer of periods only returns false, and
    /// the run then steps the instrument a period at a time (faster, the same numbers).
    fn wants_samples(&self) -> bool {
        true
    }
}

/// An observer that keeps nothing.
pub struct Discard;
impl Observer for Discard {
    fn wants_samples(&self) -> bool {
        false
    }
}

/// Summary of a closed-loop run (the `--json` output of `echolock simulate`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoopSummary {
    /// π/Ω0 at the final beam energy (A).
    pub perfect_amplitude_a: f64,
    /// Sawtooth amplitude of the last period (A).
    pub final_amplitude_a: f64,
    /// First time after which |a/a0 − 1| ≤ 1 % until the end (s); None if never.
    pub lock_time_s: Option<f64>,
    /// Time the controller declared lock and kept it to the end (s).
    pub controller_lock_time_s: Option<f64>,
    /// The time an efficient estimator needs, from all the counts at the final beam
    /// energy and the true |P| and δ, for σ(a/a0) ≤ `lock_uncertainty_rel`
    /// ([`information_lock_time_s`]); None where the counts hold no information (|P| = 0).
    pub information_lock_time_s: Option<f64>,
    /// Standard deviation of a/a0 over the last quarter.
    pub amplitude_jitter: f64,
    /// Mean of a/a0 − 1 over the last quarter.
    pub amplitude_bias: f64,
    /// Largest |a/a0 − 1| after `lock_time_s`.
    pub max_amplitude_error: f64,
    /// |P| read out from the last quarter's window ([`echolock_core::window`]).
    pub polarisation: f64,
    /// Its standard deviation, as the window's fit gives it.
    pub polarisation_uncertainty: f64,
    /// Spread (standard deviation) of the per-period |P| read-outs over the last quarter.
    pub polarisation_std: f64,
    /// δ read out from the last quarter's window (rad).
    pub phase_rad: f64,
    /// Its standard deviation (rad).
    pub phase_uncertainty_rad: f64,
    /// Spread of the per-period δ read-outs over the last quarter (rad).
    pub phase_std_rad: f64,
    /// The window's common amplitude error (the estimator's mean error in the quarter).
    pub window_amplitude_error: f64,
    /// The window fit's χ² per degree of freedom.
    pub window_chi2_per_dof: f64,
    /// Periods in the last quarter's window.
    pub quarter_periods: u64,
    /// The centre offset of the last period (A).
    pub centre_offset_a: f64,
    /// |P| the simulator was given (beam × sample, × solenoid envelope).
    pub true_polarisation: f64,
    /// δ the simulator produces (sample phase + instrument offset − solenoid phase) (rad).
    pub true_phase_rad: f64,
    /// Samples simulated.
    pub samples: u64,
    /// Periods completed.
    pub periods: u64,
    /// Invalid samples seen by the controller.
    pub invalid_samples: u64,
    /// Simulated time (s).
    pub sim_seconds: f64,
}

/// Running mean and variance (Welford).
#[derive(Clone, Copy, Debug, Default)]
pub struct Welford {
    n: u64,
    mean: f64,
    m2: f64,
}

impl Welford {
    /// Add a value.
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }
    /// Count.
    pub fn count(&self) -> u64 {
        self.n
    }
    /// Mean (0 if empty).
    pub fn mean(&self) -> f64 {
        self.mean
    }
    /// Sample standard deviation (0 with fewer than two values).
    pub fn std(&self) -> f64 {
        if self.n > 1 {
            (self.m2 / (self.n - 1) as f64).sqrt()
        } else {
            0.0
        }
    }
}

/// The time (s) an efficient estimator needs for σ(x) ≤ `lock_uncertainty_rel` from all the
/// counts (`echolock_analysis::sawtooth_bounds::information_lock_time_s`), for the true
/// `polarisation` (sample-referred, at the detector) and the ramp-centre phases `±phi_rad`
/// the controller alternates while tracking (each half of the time); None at |P| = 0 or
/// where the bound is singular.
pub fn information_lock_time_s(
    config: &Config,
    polarisation: echolock_physics::Complex64,
    phi_rad: f64,
) -> Option<f64> {
    use echolock_analysis::sawtooth_bounds::{self as sb, CentrePhase, SawtoothMeasurement};
    let centre_phases = if phi_rad > 0.0 {
        vec![
            CentrePhase {
                phase_rad: phi_rad,
                weight: 0.5,
            },
            CentrePhase {
                phase_rad: -phi_rad,
                weight: 0.5,
            },
        ]
    } else {
        vec![CentrePhase {
            phase_rad: 0.0,
            weight: 1.0,
        }]
    };
    let m = SawtoothMeasurement {
        centre_phases,
        ..SawtoothMeasurement::new(polarisation.norm(), polarisation.arg())
    };
    sb::information_lock_time_s(
        &m,
        config.noise.count_rate_per_s,
        wide(config.controller.lock_uncertainty_rel),
    )
    .ok()
    .filter(|t| t.is_finite())
}

/// Wrap an angle into (−π, π].
pub fn wrap_rad(x: f64) -> f64 {
    let t = core::f64::consts::TAU;
    let y = x.rem_euclid(t);
    if y > core::f64::consts::PI { y - t } else { y }
}

/// Run the spin-rotator against the instrument for `config.run.duration_s`.
/// `response` overrides the configured apparatus response (a measured one).
pub fn run_closed_loop<O: Observer>(
    config: &Config,
    response: Option<ResponseModel>,
    observer: &mut O,
) -> Result<LoopSummary, ConfigError> {
    run_closed_loop_with_sample(config, response, &[], observer)
}

/// [`run_closed_loop`] with the sample changing during the run (a spin-echo scan): from
/// each `(t_s, S)` of `sample_steps` on, the sample factor is `S`
/// ([`Instrument::set_sample_schedule`]); the summary's truth is the last one's.
pub fn run_closed_loop_with_sample<O: Observer>(
    config: &Config,
    response: Option<ResponseModel>,
    sample_steps: &[(f64, echolock_physics::Complex64)],
    observer: &mut O,
) -> Result<LoopSummary, ConfigError> {
    let mut inst = config.new_instrument()?;
    inst.set_sample_schedule(sample_steps)?;
    let mut sr = spin_rotator(config, response)?;
    let (dac, adc) = converters(config).map_err(|e| ConfigError::from_setting("coil_driver", e))?;

    let fs = config.run.sample_rate_hz;
    let dt = 1.0 / fs;
    let samples = (config.run.duration_s * fs).round() as u64;
    let period_s = 1.0 / wide(config.controller.sawtooth_frequency_hz);
    // |P| and δ are read out from the last quarter: it must hold a whole period.
    if (samples as f64 * dt) < 4.0 * period_s {
        return Err(ConfigError::new(
            "run.duration_s",
            config.run.duration_s,
            format!(
                "must be ≥ {} s: |P| and δ are read out from the last quarter of the run, which must hold a whole sawtooth period (`[controller] sawtooth_frequency_hz` = {} Hz)",
                4.0 * period_s,
                config.controller.sawtooth_frequency_hz
            ),
        ));
    }
    let mut book = Book {
        quarter_from_s: 0.75 * samples as f64 * dt,
        last_periods: 0,
        period_start_s: 0.0,
        amp_stats: Welford::default(),
        pol_stats: Welford::default(),
        phase_stats: Welford::default(),
        window: Window::new(),
        phase_ref: None,
        last_out_of_band_s: Some(0.0),
        last_unlocked_s: Some(0.0),
        max_err_since: 0.0,
        periods: 0,
    };
    let progress_every = (samples / 100).max(1);
    let mut code_in = inst.adc_code(inst.probe().detector_a);

    if observer.wants_samples() {
        for j in 0..samples {
            let y = adc.volts(code_in);
            let cmd = sr.step(y);
            // The period's end at once (a board does it in its main loop; the same result).
            sr.finish_period();
            let code = dac.code(cmd);
            code_in = inst.step_raw(code);
            let p = *inst.probe();
            let t_start = j as f64 * dt;
            crate::finite::sample("closed loop", t_start, p.detector_a, p.coil_current_a)?;
            observer.sample(&LoopSample {
                t_s: t_start,
                command_a: dac.current_a(code) as f64,
                dac_code: code,
                coil_a: p.coil_current_a,
                detector_a: p.detector_a,
                adc_code: code_in,
            });
            if sr.readout().periods != book.last_periods {
                // The period that just ended ran from period_start_s to the start of this
                // sample plus one interval.
                book.period(&sr, (j + 1) as f64 * dt, &inst, config, observer);
            }
            if j % progress_every == 0 {
                observer.progress(j as f64 / samples as f64);
                if observer.cancelled() {
                    break;
                }
            }
        }
    } else {
        // A period at a time: the controller plans the period's commands (they do not
        // depend on the detector within it), the instrument runs them as a block, and the
        // controller absorbs the samples; bit for bit the same run as above.
        const BLOCK: usize = 4096;
        let tick0 = echolock_core::sawtooth::SawtoothTick {
            turns: 0.0,
            ramp: 0.0,
            period_start: false,
            period_end: false,
        };
        let mut ticks = vec![tick0; BLOCK];
        let mut cmds = vec![0.0f32; BLOCK];
        let mut physical = vec![0.0f64; BLOCK];
        let mut out = vec![0.0f64; BLOCK];
        let mut ys = vec![0.0f32; BLOCK];
        let mut j = 0u64;
        let mut next_progress = 0u64;
        while j < samples {
            let room = ((samples - j) as usize).min(BLOCK);
            let n = sr.plan(&mut ticks[..room], &mut cmds[..room]);
            for i in 0..n {
                physical[i] = inst.command_of_code(dac.code(cmds[i]));
            }
            inst.run_block_physical(&physical[..n], &mut out[..n]);
            for i in 0..n {
                crate::finite::sample("closed loop", (j + i as u64) as f64 * dt, out[i], 0.0)?;
                ys[i] = adc.volts(code_in);
                code_in = inst.adc_code(out[i]);
            }
            sr.absorb(&ticks[..n], &ys[..n]);
            sr.finish_period();
            j += n as u64;
            if sr.readout().periods != book.last_periods {
                book.period(&sr, j as f64 * dt, &inst, config, observer);
            }
            if j >= next_progress {
                observer.progress(j as f64 / samples as f64);
                if observer.cancelled() {
                    break;
                }
                next_progress += progress_every;
            }
        }
    }
    observer.progress(1.0);
    let truth = inst.true_polarisation();
    let end_s = samples as f64 * dt;
    // "Locked until the end" needs at least one period in band after the last excursion.
    let lock_time_s = book
        .last_out_of_band_s
        .and_then(|t| (t + period_s <= end_s + 1e-9).then_some(t));
    let controller_lock_time_s = book
        .last_unlocked_s
        .and_then(|t| (t + period_s <= end_s + 1e-9).then_some(t));
    let r = *sr.readout();
    let w = book.window.estimate().unwrap_or(WindowEstimate {
        polarisation: f64::NAN,
        phase_rad: f64::NAN,
        polarisation_std: f64::NAN,
        phase_std_rad: f64::NAN,
        amplitude_error: f64::NAN,
        amplitude_error_std: f64::NAN,
        chi2_per_dof: f64::NAN,
        periods: 0,
    });
    // Referred as the controller's read-out is (the uncorrected 1f without `correct_readout`).
    let referral = sr.readout_referral();
    let (w_polarisation, w_phase_rad) = (
        w.polarisation * referral.norm() as f64,
        w.phase_rad + referral.arg() as f64,
    );
    if w.periods > 0 {
        crate::finite::estimates(
            "closed loop",
            &[
                ("|P|", w_polarisation),
                ("δ", w_phase_rad),
                ("amplitude a", r.amplitude_a as f64),
            ],
        )?;
    }
    let a0 = inst.perfect_amplitude_a();
    let information_lock_time_s =
        information_lock_time_s(config, truth, sr.centre_phase_rad(a0 as f32) as f64);
    Ok(LoopSummary {
        information_lock_time_s,
        perfect_amplitude_a: inst.perfect_amplitude_a(),
        final_amplitude_a: r.amplitude_a as f64,
        lock_time_s,
        controller_lock_time_s,
        amplitude_jitter: book.amp_stats.std(),
        amplitude_bias: book.amp_stats.mean(),
        max_amplitude_error: book.max_err_since,
        polarisation: w_polarisation,
        polarisation_uncertainty: w.polarisation_std * referral.norm() as f64,
        polarisation_std: book.pol_stats.std(),
        phase_rad: wrap_rad(w_phase_rad),
        phase_uncertainty_rad: w.phase_std_rad,
        phase_std_rad: book.phase_stats.std(),
        window_amplitude_error: w.amplitude_error,
        window_chi2_per_dof: w.chi2_per_dof,
        quarter_periods: w.periods,
        centre_offset_a: r.centre_offset_a as f64,
        true_polarisation: truth.norm(),
        true_phase_rad: truth.arg(),
        samples,
        periods: book.periods,
        invalid_samples: r.invalid_samples as u64,
        sim_seconds: end_s,
    })
}

/// The run's bookkeeping, once per period.
struct Book {
    quarter_from_s: f64,
    last_periods: u32,
    period_start_s: f64,
    amp_stats: Welford,
    pol_stats: Welford,
    phase_stats: Welford,
    window: Window,
    phase_ref: Option<f64>,
    last_out_of_band_s: Option<f64>,
    last_unlocked_s: Option<f64>,
    max_err_since: f64,
    periods: u64,
}

impl Book {
    /// The period of the controller's latest read-out, which ended at `t_end`.
    fn period<O: Observer>(
        &mut self,
        sr: &SpinRotator,
        t_end: f64,
        inst: &Instrument,
        config: &Config,
        observer: &mut O,
    ) {
        let r: &Readout = sr.readout();
        self.last_periods = r.periods;
        self.periods += 1;
        let amplitude_a = r.amplitude_a as f64;
        let t_mid = 0.5 * (self.period_start_s + t_end);
        let e_mid = inst.energy_mev_at(t_mid);
        let omega = echolock_physics::precession_constant_rad_per_a(
            config.phase_coil.field_integral_t_m_per_a,
            e_mid,
        );
        let a0 = echolock_physics::perfect_amplitude_a(omega);
        let rel = amplitude_a / a0 - 1.0;
        let period = LoopPeriod {
            t_s: t_end,
            amplitude_a,
            centre_offset_a: r.centre_offset_a as f64,
            perfect_amplitude_a: a0,
            amplitude_estimate_a: r.amplitude_estimate_a as f64,
            amplitude_uncertainty_rel: r.amplitude_uncertainty_rel as f64,
            amplitude_error: r.amplitude_error as f64,
            error: r.error as f64,
            polarisation: r.polarisation as f64,
            phase_rad: r.phase_rad as f64,
            offset_v: r.offset as f64,
            tracking: r.tracking,
            locked: r.locked,
            holding: r.holding,
            valid: r.valid,
            energy_mev: e_mid,
            nozzle_k: echolock_physics::nozzle_k_from_energy_mev(e_mid),
            statistics: r.statistics,
            model: *sr.model(),
        };
        observer.period(&period);
        if rel.abs() > 0.01 {
            self.last_out_of_band_s = Some(t_end);
            self.max_err_since = 0.0;
        } else {
            self.max_err_since = self.max_err_since.max(rel.abs());
        }
        if !r.locked {
            self.last_unlocked_s = Some(t_end);
        }
        if self.period_start_s >= self.quarter_from_s - 1e-12 {
            self.amp_stats.push(rel);
            if r.valid && r.tracking {
                self.pol_stats.push(r.polarisation as f64);
                let ph = r.phase_rad as f64;
                let reference = *self.phase_ref.get_or_insert(ph);
                self.phase_stats.push(reference + wrap_rad(ph - reference));
            }
            self.window.add(&r.statistics, sr.model());
        }
        self.period_start_s = t_end;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Periods {
        all: Vec<LoopPeriod>,
        samples: bool,
    }

    impl Observer for Periods {
        fn period(&mut self, p: &LoopPeriod) {
            self.all.push(*p);
        }
        fn wants_samples(&self) -> bool {
            self.samples
        }
    }

    /// The block path (period observers) and the sample path give the same run, bit for
    /// bit: every period's read-out and the summary, with noise, drift and an energy ramp.
    #[test]
    fn block_and_sample_paths_agree_bit_for_bit() {
        for ramp in [false, true] {
            let mut c = Config::default();
            c.run.duration_s = 30.0;
            c.controller.initial_amplitude_a = 0.3;
            if ramp {
                c.beam.schedule.kind = echolock_sim::config::ScheduleKind::NozzleRamp;
                c.beam.schedule.start_s = 5.0;
                c.beam.schedule.duration_s = 20.0;
                c.beam.schedule.nozzle_end_k = 39.0;
            }
            let mut a = Periods {
                all: Vec::new(),
                samples: true,
            };
            let mut b = Periods {
                all: Vec::new(),
                samples: false,
            };
            let sa = run_closed_loop(&c, None, &mut a).unwrap();
            let sb = run_closed_loop(&c, None, &mut b).unwrap();
            assert_eq!(sa, sb, "ramp {ramp}");
            assert_eq!(a.all, b.all, "ramp {ramp}");
            assert_eq!(a.all.len(), 150);
            assert!(sa.lock_time_s.is_some());
        }
    }
}
