//! The spin-rotator controller (paper `fig:blockdiagram`, `fig:modelfirstlevel`):
//! a sawtooth drive of the phase coil whose amplitude is held at one spin rotation per period
//! by feedback from the 2f content of the detector signal, and a continuous read-out of |P|,
//! δ and C from the 1f lock-in and the DC level.
//!
//! One [`SpinRotator::step`] per detector sample returns the coil command for the next sample
//! interval; work per step is bounded (a few dozen flops, plus a fixed amount once per
//! period) and nothing is allocated.
//!
//! # The loop
//!
//! Once per period the error detector ([`crate::error_detector`]) estimates the relative
//! amplitude error `e ≈ −(a/a0 − 1)` and the amplitude is updated multiplicatively,
//! `a ← a (1 + g e + r)`, `r ← r + g_i e` (an integrator in `ln a`, so the loop gain does not
//! depend on the beam energy), clamped to `[min_amplitude_a, max_amplitude_a]` with
//! anti-windup. The gain is scheduled:
//!
//! * **acquisition**: `g = 2π B_acq / f`, no rate term, until `|e| < lock_tolerance` for
//!   `lock_periods` periods in a row;
//! * **tracking**: `g` falls as `1/(m + 1/g_acq)` with the periods `m` since lock (which
//!   averages all measurements since lock, the fastest way to beat down the noise) until it
//!   reaches `g_trk = 2π B_trk / f`; from then on a rate term `g_i = g_trk²/2` (a PI loop
//!   with damping ≈ 0.7) follows beam-energy ramps without lag. Four periods in a row with `|e|` above four times
//!   the lock tolerance return the loop to acquisition.
//!
//! Stability: with `e = −k x` per period the loop is `x ← (1 − g k) x`, stable for `g k < 2`;
//! the paper's low-pass lock-in adds a pole and the limit becomes `g k < 1`. `k` is at most
//! 4/3 (1 for the slope-normalised phase-referenced detector), so `B_acq` must stay below
//! `limit · f / (2π k_max)`; settings beyond that are refused.
//!
//! Once the loop has locked, it is frozen while |P| is below `hold_threshold`
//! (sample/hold).
//!
//! # AC-coupled drivers
//!
//! The paper's current amplifier is AC-coupled (its input capacitor). A high-pass of corner
//! `f_c` bends the sawtooth ("curved sawtooth", `fig:inputoutputreal`), which makes the spin
//! rotate unevenly within a period. With `ac_corner_hz > 0` the command is pre-emphasised,
//! `u = d + z`, `z ← z + (1 − e^{−2π f_c Δt}) d`, so that the high-pass output is exactly the
//! staircase `d` (any initial mismatch decays with the high-pass time constant).
//!
//! # The coil's L/R
//!
//! The coil current lags the command with the coil's L/R time constant; at the flyback that
//! smears a full reversal over ~L/R, which biases the harmonics (|P| by +0.1 %, δ by
//! −0.5 mrad for the default 20 µs coil at 1 kHz). With `coil_time_constant_s > 0` the drive
//! inverts the lag exactly at the sample level ([`crate::coil_lag`]).

use crate::amplitude_fit::AmplitudeFit;
use crate::coil::CoilDac;
use crate::complex::Cf32;
use crate::drive::{SawtoothDrive, SawtoothDriveState};
use crate::error_detector::{ErrorDetector, ErrorDetectorKind};
use crate::guard::InputGuard;
use crate::hold::SampleHold;
use crate::lockin::{Lockin, LockinAveraging, LockinState};
use crate::lowpass::{Lowpass, LowpassState};
use crate::period_average::{PeriodAverage, PeriodAverageState};
use crate::polarimeter::{Polarimeter, Polarisation};
use crate::response::ResponseModel;
use crate::sawtooth::SawtoothTick;
use crate::settings::{SettingError, in_range, positive};
use crate::trig::sin_cos_turns;

/// How the lock-in products are averaged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Averaging {
    /// Boxcar over exactly one sawtooth period (default; needs a whole number of samples per
    /// period). Removes every harmonic exactly.
    Boxcar,
    /// The paper's first-order low-pass `1/(T s + 1)` of time constant `time_constant_s`;
    /// its outputs are averaged over each period before use, so that the ripple it leaves at
    /// f, 2f, … cannot bias the loop.
    Lowpass {
        /// Low-pass time constant T (s).
        time_constant_s: f32,
    },
}

/// Physical settings of the spin-rotator. Converted once by [`SpinRotatorConfig::new`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpinRotatorSettings {
    /// Controller sample rate (Hz).
    pub sample_rate_hz: f32,
    /// Sawtooth frequency f (Hz); at most a tenth of the sample rate.
    pub sawtooth_frequency_hz: f32,
    /// Lock-in averaging.
    pub averaging: Averaging,
    /// Error detector of the amplitude loop.
    pub detector: ErrorDetectorKind,
    /// Divide the phase-referenced error by its phase-dependent slope.
    pub normalise_slope: bool,
    /// Sawtooth amplitude at start (A).
    pub initial_amplitude_a: f32,
    /// Lower clamp of the amplitude (A), > 0.
    pub min_amplitude_a: f32,
    /// Upper clamp of the amplitude (A): at most what the DAC can command.
    pub max_amplitude_a: f32,
    /// Loop bandwidth during acquisition (Hz).
    pub acquisition_bandwidth_hz: f32,
    /// Loop bandwidth once locked (Hz), ≤ the acquisition bandwidth.
    pub tracking_bandwidth_hz: f32,
    /// |e| (relative amplitude error) below which a period counts towards lock.
    pub lock_tolerance: f32,
    /// Consecutive periods within tolerance that declare lock.
    pub lock_periods: u32,
    /// Freeze the loop while |P| is below this (0 … 1; 0 disables).
    pub hold_threshold: f32,
    /// Detector background in detector units (subtracted from C).
    pub background: f32,
    /// Samples at or below this are saturated (detector units).
    pub input_min: f32,
    /// Samples at or above this are saturated (detector units).
    pub input_max: f32,
    /// Apparatus response (delay and poles) for the 2f lag compensation and, with
    /// `correct_readout`, the 1f read-out, evaluated as the controller samples it
    /// ([`ResponseModel::eval_sampled`]). `None`: no compensation.
    pub response: Option<ResponseModel>,
    /// Correct |P| and δ for the apparatus response at f.
    pub correct_readout: bool,
    /// Amplitude (A) at which `response.tau_s` holds, i.e. π/Ω0 at the beam energy of the
    /// response model; 0 keeps the response fixed. When the beam energy drifts the time of
    /// flight changes with it, as `1/v ∝ 1/a0`: once locked, the controller rescales the
    /// flight part of the delay by `reference / a` (it needs no other information, because
    /// the locked amplitude *is* a measurement of the beam speed).
    pub response_reference_amplitude_a: f32,
    /// Part of `response.tau_s` that does not scale with the time of flight (electronics,
    /// the coil's L/R) (s).
    pub response_fixed_delay_s: f32,
    /// Relative wavelength spread σλ/λ0 for the envelope correction (0: none).
    pub wavelength_spread_rel: f32,
    /// Corner of the coil driver's AC coupling to pre-compensate (Hz; 0: none).
    pub ac_corner_hz: f32,
    /// L/R time constant of the phase coil to pre-compensate (s; 0: none). The `response`
    /// is taken as measured from the command to the detector, so it includes the coil's lag,
    /// which acts at f as a delay of L/R; with the compensation on, the controller removes
    /// that delay from `response.tau_s` (and from `response_fixed_delay_s`).
    pub coil_time_constant_s: f32,
    /// Correct the read-out for the loop's residual amplitude error, estimated afresh each
    /// period from the 2f, 3f and 4f harmonics ([`crate::amplitude_fit`]); applied while
    /// locked. Adds two lock-ins (3f, 4f).
    pub amplitude_correction: bool,
}

impl Default for SpinRotatorSettings {
    /// The paper's instrument: 5 Hz sawtooth at 1 kHz, Table I response, 0.6 A start.
    fn default() -> Self {
        SpinRotatorSettings {
            sample_rate_hz: 1000.0,
            sawtooth_frequency_hz: 5.0,
            averaging: Averaging::Boxcar,
            detector: ErrorDetectorKind::PhaseReferenced,
            normalise_slope: true,
            initial_amplitude_a: 0.6,
            min_amplitude_a: 0.02,
            max_amplitude_a: 1.0,
            acquisition_bandwidth_hz: 0.5,
            tracking_bandwidth_hz: 0.01,
            lock_tolerance: 0.05,
            lock_periods: 3,
            hold_threshold: 0.05,
            background: 0.0,
            input_min: f32::NEG_INFINITY,
            input_max: f32::INFINITY,
            response: Some(ResponseModel {
                tau_s: 6.328e-3,
                f1_hz: 14.61,
                f2_hz: 84.6,
            }),
            correct_readout: true,
            response_reference_amplitude_a: 0.0,
            response_fixed_delay_s: 0.0,
            wavelength_spread_rel: 0.0105,
            ac_corner_hz: 0.0,
            coil_time_constant_s: 0.0,
            amplitude_correction: true,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum AveragingConfig {
    Boxcar(PeriodAverage),
    Lowpass(Lowpass),
}

/// Coefficients of the spin-rotator, derived once from [`SpinRotatorSettings`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpinRotatorConfig {
    drive: SawtoothDrive,
    inv_n: f32,
    averaging: AveragingConfig,
    lockin: Lockin,
    detector: ErrorDetector,
    polarimeter: Polarimeter,
    hold: SampleHold,
    guard: InputGuard,
    initial_amplitude_a: f32,
    min_amplitude_a: f32,
    max_amplitude_a: f32,
    gain_acquisition: f32,
    gain_tracking: f32,
    lock_tolerance: f32,
    lock_periods: u32,
    period_s: f32,
    /// The response the drive leaves (the coil's compensated lag removed) and its part that
    /// does not scale with the time of flight.
    response: Option<ResponseModel>,
    fixed_delay_s: f32,
    /// The read-out's amplitude correction and its response corrections at 2f, 3f, 4f.
    amplitude_fit: Option<AmplitudeFit>,
    harmonic_correction: [Cf32; 3],
    /// The sampled response at f, 2f, 3f, 4f for the configured delay.
    sampled_response: [Cf32; 4],
    /// cos and sin of the reference's phase step per sample.
    ref_cos: f32,
    ref_sin: f32,
    settings: SpinRotatorSettings,
}

/// Latest read-outs of the controller.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Readout {
    /// Sawtooth amplitude of the current period (A).
    pub amplitude_a: f32,
    /// Amplitude error of the last valid period (≈ −(a/a0 − 1)).
    pub error: f32,
    /// |P| of the last valid period.
    pub polarisation: f32,
    /// δ of the last valid period (rad).
    pub phase_rad: f32,
    /// DC level C of the last period (detector units).
    pub offset: f32,
    /// `A1 + iA2` of the last valid period (detector units, corrected).
    pub a: Cf32,
    /// The amplitude error `x = a/a0 − 1` estimated from the 2f–4f harmonics of the last
    /// valid period (0 without the amplitude correction).
    pub amplitude_error_fit: f32,
    /// The read-out of the last valid period was corrected for it.
    pub amplitude_corrected: bool,
    /// The loop is locked (tracking gains).
    pub locked: bool,
    /// The loop is frozen because |P| is below the hold threshold.
    pub holding: bool,
    /// The last period was valid (no NaN or saturated sample).
    pub valid: bool,
    /// Completed periods.
    pub periods: u32,
    /// Invalid (NaN or saturated) samples so far.
    pub invalid_samples: u32,
}

/// Run-time state of the spin-rotator.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SpinRotatorState {
    drive: SawtoothDriveState,
    /// DC level (deviation from the estimate): boxcar sum or low-pass output.
    dc: PeriodAverageState,
    dc_lowpass: LowpassState,
    /// Lock-ins at 1f and 2f (the outputs of the last period or sample).
    lockin1: LockinState,
    lockin2: LockinState,
    /// Lock-ins at 3f and 4f (amplitude correction only).
    lockin3: LockinState,
    lockin4: LockinState,
    /// Low-pass mode: per-period sums of the low-pass outputs C, X1, Y1, … X4, Y4.
    lp_sums: [f32; 9],
    amplitude_a: f32,
    period_amplitude_a: f32,
    rate: f32,
    dc_estimate: f32,
    period_invalid: bool,
    lock_count: u32,
    unlock_count: u32,
    periods_since_lock: u32,
    initialised: bool,
    ever_locked: bool,
    /// Current lag compensation and response correction (follow the beam energy).
    lag_compensation: Cf32,
    response_correction: Cf32,
    harmonic_correction: [Cf32; 3],
    /// Smoothed 1f value for the amplitude correction, and periods it has averaged.
    w_smooth: Cf32,
    w_smooth_n: u32,
    response_amplitude_a: f32,
    /// Running mean of |P| while locked.
    polarisation_mean: f32,
    /// Lock-in reference (sin ψ, cos ψ) of the last sample and samples since it was exact.
    reference: (f32, f32),
    ref_age: u32,
    readout: Readout,
}

impl SpinRotatorConfig {
    /// Validate `settings` and derive the coefficients. Every refusal names the setting.
    pub fn new(settings: &SpinRotatorSettings) -> Result<Self, SettingError> {
        let s = settings;
        let boxcar = matches!(s.averaging, Averaging::Boxcar);
        let drive = SawtoothDrive::new(
            s.sawtooth_frequency_hz,
            s.sample_rate_hz,
            boxcar,
            s.ac_corner_hz,
        )?
        .with_coil_lag(s.coil_time_constant_s, s.sample_rate_hz)?;
        let averaging = match s.averaging {
            Averaging::Boxcar => AveragingConfig::Boxcar(PeriodAverage::new(
                drive.sawtooth.whole_samples_per_period().unwrap_or(1),
            )),
            Averaging::Lowpass { time_constant_s } => {
                AveragingConfig::Lowpass(Lowpass::new(time_constant_s, s.sample_rate_hz)?)
            }
        };
        let lockin = Lockin::new(match averaging {
            AveragingConfig::Boxcar(pa) => LockinAveraging::Period(pa),
            AveragingConfig::Lowpass(lp) => LockinAveraging::Lowpass(lp),
        });
        positive("min_amplitude_a", s.min_amplitude_a, "must be > 0 (A)")?;
        if !(s.max_amplitude_a.is_finite() && s.max_amplitude_a > s.min_amplitude_a) {
            return Err(SettingError::new(
                "max_amplitude_a",
                s.max_amplitude_a,
                "must be finite and > min_amplitude_a (A)",
            ));
        }
        if !(s.initial_amplitude_a >= s.min_amplitude_a
            && s.initial_amplitude_a <= s.max_amplitude_a)
        {
            return Err(SettingError::new(
                "initial_amplitude_a",
                s.initial_amplitude_a,
                "must lie within [min_amplitude_a, max_amplitude_a] (A)",
            ));
        }
        let hold = SampleHold::new(s.hold_threshold)?;
        positive(
            "lock_tolerance",
            s.lock_tolerance,
            "must be > 0 (relative amplitude error)",
        )?;
        if s.lock_periods == 0 {
            return Err(SettingError::new("lock_periods", 0.0, "must be ≥ 1"));
        }
        if !s.background.is_finite() {
            return Err(SettingError::new(
                "background",
                s.background,
                "must be finite",
            ));
        }
        if s.input_min.is_nan() || s.input_max.is_nan() || !(s.input_max > s.input_min) {
            return Err(SettingError::new(
                "input_max",
                s.input_max,
                "must be > input_min (detector units)",
            ));
        }
        in_range(
            "wavelength_spread_rel",
            s.wavelength_spread_rel,
            0.0,
            0.5,
            "must be in [0, 0.5]",
        )?;

        let f = s.sawtooth_frequency_hz;
        let fs = s.sample_rate_hz;
        // The response the compensated drive leaves: without the coil's lag.
        let lag_s = s.coil_time_constant_s;
        let response = match s.response {
            Some(r) => {
                r.validate()?;
                if lag_s > r.tau_s {
                    return Err(SettingError::new(
                        "coil_time_constant_s",
                        lag_s,
                        "must not exceed response.tau_s, which includes the coil's lag (s)",
                    )
                    .with_limit(r.tau_s));
                }
                Some(ResponseModel {
                    tau_s: r.tau_s - lag_s,
                    ..r
                })
            }
            None => None,
        };
        let (h1, h2) = match response {
            Some(r) => (r.eval_sampled(f, fs), r.eval_sampled(2.0 * f, fs)),
            None => (Cf32::ONE, Cf32::ONE),
        };
        if !(s.response_reference_amplitude_a.is_finite()
            && s.response_reference_amplitude_a >= 0.0)
        {
            return Err(SettingError::new(
                "response_reference_amplitude_a",
                s.response_reference_amplitude_a,
                "must be ≥ 0 (A; 0 keeps the response fixed)",
            ));
        }
        let tau = s.response.map(|r| r.tau_s).unwrap_or(0.0);
        if !(s.response_fixed_delay_s.is_finite()
            && s.response_fixed_delay_s >= 0.0
            && s.response_fixed_delay_s <= tau)
        {
            return Err(SettingError::new(
                "response_fixed_delay_s",
                s.response_fixed_delay_s,
                "must be in [0, response.tau_s] (s)",
            ));
        }
        let detector = ErrorDetector {
            kind: s.detector,
            lag_compensation: h1 / h2,
            normalise_slope: s.normalise_slope,
        };
        let (k_cos, k_sin, k_dc) = Polarimeter::envelope_factors(s.wavelength_spread_rel);
        let sampled_response = match response {
            Some(r) => [1.0, 2.0, 3.0, 4.0].map(|n| r.eval_sampled(n * f, fs)),
            None => [Cf32::ONE; 4],
        };
        let harmonic_correction = [
            Cf32::ONE / sampled_response[1].conj(),
            Cf32::ONE / sampled_response[2].conj(),
            Cf32::ONE / sampled_response[3].conj(),
        ];
        let response_correction = if s.correct_readout {
            Cf32::ONE / h1.conj()
        } else {
            Cf32::ONE
        };
        let polarimeter = Polarimeter {
            background: s.background,
            response_correction,
            k_cos,
            k_sin,
            k_dc,
        };

        // Loop gains per period and the stability limit g·k_max < limit.
        let limit = match averaging {
            AveragingConfig::Boxcar(_) => 2.0,
            AveragingConfig::Lowpass(_) => 1.0,
        };
        let k_max = detector.max_slope();
        let max_bw = limit * f / (core::f32::consts::TAU * k_max);
        for (name, bw) in [
            ("acquisition_bandwidth_hz", s.acquisition_bandwidth_hz),
            ("tracking_bandwidth_hz", s.tracking_bandwidth_hz),
        ] {
            positive(name, bw, "must be > 0 (Hz)")?;
            if bw >= max_bw {
                return Err(SettingError::new(
                    name,
                    bw,
                    "makes the amplitude loop unstable (gain × detector slope ≥ stability limit)",
                )
                .with_limit(max_bw));
            }
        }
        if s.tracking_bandwidth_hz > s.acquisition_bandwidth_hz {
            return Err(SettingError::new(
                "tracking_bandwidth_hz",
                s.tracking_bandwidth_hz,
                "must not exceed acquisition_bandwidth_hz",
            ));
        }
        let gain_acquisition = core::f32::consts::TAU * s.acquisition_bandwidth_hz / f;
        let gain_tracking = core::f32::consts::TAU * s.tracking_bandwidth_hz / f;
        Ok(SpinRotatorConfig {
            drive,
            inv_n: 1.0 / drive.sawtooth.samples_per_period(),
            averaging,
            lockin,
            detector,
            polarimeter,
            hold,
            guard: InputGuard {
                min: s.input_min,
                max: s.input_max,
            },
            initial_amplitude_a: s.initial_amplitude_a,
            min_amplitude_a: s.min_amplitude_a,
            max_amplitude_a: s.max_amplitude_a,
            gain_acquisition,
            gain_tracking,
            lock_tolerance: s.lock_tolerance,
            lock_periods: s.lock_periods,
            period_s: 1.0 / f,
            response,
            fixed_delay_s: (s.response_fixed_delay_s - lag_s).max(0.0),
            amplitude_fit: s
                .amplitude_correction
                .then(|| AmplitudeFit::new(s.wavelength_spread_rel)),
            harmonic_correction,
            sampled_response,
            ref_cos: libm::cos(core::f64::consts::TAU * drive.sawtooth.step_turns()) as f32,
            ref_sin: libm::sin(core::f64::consts::TAU * drive.sawtooth.step_turns()) as f32,
            settings: *s,
        })
    }

    /// The settings this configuration was made from.
    pub fn settings(&self) -> &SpinRotatorSettings {
        &self.settings
    }

    /// Samples per sawtooth period.
    pub fn samples_per_period(&self) -> f32 {
        self.drive.sawtooth.samples_per_period()
    }

    /// Sawtooth period (s).
    pub fn period_s(&self) -> f32 {
        self.period_s
    }

    /// Loop gains per period `(acquisition, tracking)`.
    pub fn gains(&self) -> (f32, f32) {
        (self.gain_acquisition, self.gain_tracking)
    }

    /// Largest amplitude that, with the AC pre-compensation, keeps the command within the
    /// DAC's range (A).
    pub fn dac_limited_max_amplitude_a(&self, dac: &CoilDac) -> f32 {
        // The ramp's extreme values are ±(1 − 1/N) of the amplitude; the L/R compensation
        // overshoots them at the flyback, the AC pre-emphasis adds its integral (at most a
        // quarter period's worth, a conservative sum of the two).
        let n = self.samples_per_period();
        let margin = (1.0 - 1.0 / n) * self.drive.lag_headroom() + self.drive.ac_gain() * n * 0.25;
        dac.max_current_a() / margin
    }
}

/// The spin-rotator: configuration plus state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpinRotator {
    /// Coefficients.
    pub config: SpinRotatorConfig,
    /// Run-time state.
    pub state: SpinRotatorState,
}

impl SpinRotator {
    /// A controller in its initial state.
    pub fn new(settings: &SpinRotatorSettings) -> Result<Self, SettingError> {
        let config = SpinRotatorConfig::new(settings)?;
        Ok(SpinRotator {
            config,
            state: SpinRotatorState::new(&config),
        })
    }

    /// Process one detector sample (taken at the start of the current sample interval) and
    /// return the coil current to command over that interval (A).
    #[inline]
    pub fn step(&mut self, detector_sample: f32) -> f32 {
        self.config.process(&mut self.state, detector_sample)
    }

    /// Block processing, for a host that runs the instrument a period at a time (the
    /// simulator): the commands of the coming samples up to and including the end of the
    /// current period (at most `commands.len()`), with their ticks; returns how many. Within
    /// a period the commands do not depend on the detector (the amplitude is latched at the
    /// period's start), so `plan` then [`Self::absorb`] of the samples read at those ticks is
    /// bit for bit the same as [`Self::step`] sample by sample. The sample read at tick `k`
    /// is the detector at the end of interval `k − 1`.
    pub fn plan(&mut self, ticks: &mut [SawtoothTick], commands: &mut [f32]) -> usize {
        self.config.plan(&mut self.state, ticks, commands)
    }

    /// The detector samples read at the ticks of the last [`Self::plan`].
    pub fn absorb(&mut self, ticks: &[SawtoothTick], samples: &[f32]) {
        self.config.absorb(&mut self.state, ticks, samples)
    }

    /// Latest read-outs.
    pub fn readout(&self) -> &Readout {
        &self.state.readout
    }

    /// Take new coefficients but keep the run-time state (amplitude, lock, averages): for
    /// settings that do not change the sampling (gains, thresholds, response model). The
    /// state's copies of the response corrections are refreshed from `config`.
    pub fn retune(&mut self, config: SpinRotatorConfig) {
        self.config = config;
        let st = &mut self.state;
        st.lag_compensation = config.detector.lag_compensation;
        st.response_correction = config.polarimeter.response_correction;
        st.harmonic_correction = config.harmonic_correction;
        st.response_amplitude_a = config.settings.response_reference_amplitude_a;
        if st.readout.locked {
            config.follow_time_of_flight(st);
        }
    }
}

impl SpinRotatorState {
    /// Initial state for `config`.
    pub fn new(config: &SpinRotatorConfig) -> Self {
        let mut s = SpinRotatorState {
            amplitude_a: config.initial_amplitude_a,
            period_amplitude_a: config.initial_amplitude_a,
            lag_compensation: config.detector.lag_compensation,
            response_correction: config.polarimeter.response_correction,
            harmonic_correction: config.harmonic_correction,
            response_amplitude_a: config.settings.response_reference_amplitude_a,
            ..Default::default()
        };
        s.readout.amplitude_a = config.initial_amplitude_a;
        s
    }

    /// Latest read-outs.
    pub fn readout(&self) -> &Readout {
        &self.readout
    }
}

impl SpinRotatorConfig {
    /// One sample: see [`SpinRotator::step`].
    #[inline]
    pub fn process(&self, st: &mut SpinRotatorState, y: f32) -> f32 {
        let tick = self.next_tick(st);
        self.analyse(st, &tick, y);
        self.drive
            .command(&mut st.drive, &tick, st.period_amplitude_a)
    }

    /// The drive's next tick, latching the amplitude at the start of a period.
    #[inline]
    fn next_tick(&self, st: &mut SpinRotatorState) -> SawtoothTick {
        let tick = self.drive.tick(&mut st.drive);
        if tick.period_start {
            st.period_amplitude_a = st.amplitude_a;
            st.readout.amplitude_a = st.amplitude_a;
        }
        tick
    }

    /// See [`SpinRotator::plan`].
    pub fn plan(
        &self,
        st: &mut SpinRotatorState,
        ticks: &mut [SawtoothTick],
        commands: &mut [f32],
    ) -> usize {
        let n = ticks.len().min(commands.len());
        for i in 0..n {
            let tick = self.next_tick(st);
            commands[i] = self
                .drive
                .command(&mut st.drive, &tick, st.period_amplitude_a);
            ticks[i] = tick;
            if tick.period_end {
                return i + 1;
            }
        }
        n
    }

    /// See [`SpinRotator::absorb`].
    pub fn absorb(&self, st: &mut SpinRotatorState, ticks: &[SawtoothTick], samples: &[f32]) {
        for (tick, &y) in ticks.iter().zip(samples) {
            self.analyse(st, tick, y);
        }
    }

    /// The analysis of one detector sample read at `tick`: guard, lock-ins, and at the end
    /// of a period the read-out and the loop update.
    #[inline]
    fn analyse(&self, st: &mut SpinRotatorState, tick: &SawtoothTick, y: f32) {
        if !st.initialised {
            // First sample ever: take it as the DC estimate if it is usable.
            if self.guard.is_valid(y) {
                st.dc_estimate = y;
                st.initialised = true;
            }
        }
        let v = if self.guard.is_valid(y) {
            y
        } else {
            st.readout.invalid_samples = st.readout.invalid_samples.saturating_add(1);
            st.period_invalid = true;
            st.dc_estimate
        };
        // Reference ψ = π(2x − 1), in turns x − ½: exact (polynomial) at the start of each
        // period and every 32 samples, otherwise by rotating the previous sample's reference
        // by the phase step (4 multiplications instead of a polynomial; the rounding error
        // grows to at most ~2e-6 before the next resynchronisation).
        let (s1, c1) = if tick.period_start || st.ref_age >= 31 {
            st.ref_age = 0;
            sin_cos_turns(tick.turns - 0.5)
        } else {
            st.ref_age += 1;
            let (s, c) = st.reference;
            (
                s * self.ref_cos + c * self.ref_sin,
                c * self.ref_cos - s * self.ref_sin,
            )
        };
        st.reference = (s1, c1);
        let s2 = 2.0 * s1 * c1;
        let c2 = c1 * c1 - s1 * s1;
        let d = v - st.dc_estimate;
        let o1 = self
            .lockin
            .process(&mut st.lockin1, d, (s1, c1), tick.period_end);
        let o2 = self
            .lockin
            .process(&mut st.lockin2, d, (s2, c2), tick.period_end);
        let (o3, o4) = if self.amplitude_fit.is_some() {
            let (s3, c3) = (s2 * c1 + c2 * s1, c2 * c1 - s2 * s1);
            let (s4, c4) = (2.0 * s2 * c2, c2 * c2 - s2 * s2);
            (
                self.lockin
                    .process(&mut st.lockin3, d, (s3, c3), tick.period_end),
                self.lockin
                    .process(&mut st.lockin4, d, (s4, c4), tick.period_end),
            )
        } else {
            (None, None)
        };
        match self.averaging {
            AveragingConfig::Boxcar(pa) => pa.accumulate(&mut st.dc, d),
            AveragingConfig::Lowpass(lp) => {
                // The low-pass outputs are averaged over each period before use: their ripple
                // at f, 2f, … averages out exactly, and the error computed from the averages
                // has no ripple-product bias (averaging the error of rippling outputs would).
                let dev = lp.process(&mut st.dc_lowpass, d);
                if let (Some(x1), Some(x2)) = (o1, o2) {
                    st.lp_sums[0] += dev;
                    st.lp_sums[1] += x1.re;
                    st.lp_sums[2] += x1.im;
                    st.lp_sums[3] += x2.re;
                    st.lp_sums[4] += x2.im;
                }
                if let (Some(x3), Some(x4)) = (o3, o4) {
                    st.lp_sums[5] += x3.re;
                    st.lp_sums[6] += x3.im;
                    st.lp_sums[7] += x4.re;
                    st.lp_sums[8] += x4.im;
                }
            }
        }
        if tick.period_end {
            self.end_period(st);
        }
    }

    /// Once per period: read-outs, error, loop update.
    fn end_period(&self, st: &mut SpinRotatorState) {
        let n = self.inv_n;
        let (c, x1, x2, x3, x4) = match self.averaging {
            AveragingConfig::Boxcar(pa) => {
                let c = st.dc_estimate + pa.dump(&mut st.dc);
                (
                    c,
                    st.lockin1.output,
                    st.lockin2.output,
                    st.lockin3.output,
                    st.lockin4.output,
                )
            }
            AveragingConfig::Lowpass(_) => {
                let l = &st.lp_sums;
                let c = st.dc_estimate + l[0] * n;
                let z = |k: usize| Cf32::new(l[k] * n, l[k + 1] * n);
                let out = (c, z(1), z(3), z(5), z(7));
                st.lp_sums = [0.0; 9];
                out
            }
        };
        let r = &mut st.readout;
        r.periods = r.periods.wrapping_add(1);
        r.offset = c;
        let valid = !st.period_invalid && c.is_finite() && x1.is_finite() && x2.is_finite();
        st.period_invalid = false;
        r.valid = valid;
        if !valid {
            return;
        }
        // In low-pass mode the DC low-pass holds the deviation from the DC estimate, which moves; keep
        // the low-pass C lane consistent when the estimate changes.
        if let AveragingConfig::Lowpass(_) = self.averaging {
            st.dc_lowpass.y -= c - st.dc_estimate;
        }
        st.dc_estimate = c;

        let mut pol: Polarisation = self.polarimeter.compute_with(c, x1, st.response_correction);
        // A running mean of the 1f value over ~16 periods once locked (the period's own value
        // before that): the direction |P| is projected on, and the reference of the
        // amplitude correction.
        if r.locked {
            st.w_smooth_n = st.w_smooth_n.saturating_add(1);
            let k = 1.0 / (st.w_smooth_n.min(16) as f32);
            st.w_smooth = st.w_smooth + (pol.a - st.w_smooth).scale(k);
        } else {
            st.w_smooth = pol.a;
            st.w_smooth_n = 0;
        }
        r.amplitude_corrected = false;
        if let Some(fit) = &self.amplitude_fit {
            // The harmonics in the same convention as the 1f value: Z_n = X_n + iY_n divided
            // by conj(h(n f)). The sensitivities, the envelope template and the correction
            // terms use the running mean: with the period's own noisy value, the products of
            // its noise with the harmonics' (correlated under Poisson statistics) would bias
            // x̂ and the correction.
            let hc = &st.harmonic_correction;
            let z = [x2 * hc[0], x3 * hc[1], x4 * hc[2]];
            if let Some(x) = fit.estimate(st.w_smooth, &z) {
                r.amplitude_error_fit = x;
                if r.locked && x.abs() < crate::amplitude_fit::MAX_CORRECTED {
                    let (a, c_prime) =
                        AmplitudeFit::correct_with(pol.a, pol.c_prime, st.w_smooth, x);
                    pol = Polarisation {
                        magnitude: pol.magnitude,
                        phase_rad: a.arg(),
                        a,
                        c_prime,
                    };
                    r.amplitude_corrected = true;
                }
            }
        }
        // |P| once locked: the projection of the 1f value on the running mean's direction.
        // The magnitude of a noisy vector is biased by σ²/(2|A|) (Rice), +4e-5 in |P| per
        // period at the default count rate, which averaging over periods does not remove;
        // the projection is linear in the noise and has no such bias.
        let wn = st.w_smooth.norm();
        pol.magnitude = if !(pol.c_prime > 0.0) {
            0.0
        } else if r.locked && wn > 0.0 {
            (pol.a.re * st.w_smooth.re + pol.a.im * st.w_smooth.im) / (wn * pol.c_prime)
        } else {
            pol.a.norm() / pol.c_prime
        };
        r.polarisation = pol.magnitude;
        r.phase_rad = pol.phase_rad;
        r.a = pol.a;
        let e = self.detector.error_with_lag(
            pol.c_prime,
            x1,
            x2,
            cos_2delta(pol.a),
            st.lag_compensation,
        );
        let e = if e.is_finite() {
            e.clamp(-0.8, 0.8)
        } else {
            0.0
        };
        r.error = e;

        // The hold only applies once the loop has locked: while acquiring, a small |P|
        // reading may just mean a wrong amplitude (at a ≪ a0 the spin hardly turns and the
        // 1f component is weak), and freezing then would never let the loop find the signal.
        if st.ever_locked && self.hold.update(&mut r.holding, pol.magnitude) {
            st.lock_count = 0;
            return;
        }
        // Once locked, a period whose |P| has fallen to less than half of its running mean
        // carries an error dominated by noise (the error is normalised by |c1|²): skip it
        // rather than take a large step (it happens as the polarisation fades into a hold).
        if r.locked {
            if pol.magnitude < 0.5 * st.polarisation_mean {
                return;
            }
            st.polarisation_mean += 0.1 * (pol.magnitude - st.polarisation_mean);
        } else {
            st.polarisation_mean = pol.magnitude;
        }

        // Lock detection.
        if e.abs() < self.lock_tolerance {
            st.lock_count = st.lock_count.saturating_add(1);
        } else {
            st.lock_count = 0;
        }
        if r.locked {
            if e.abs() > 4.0 * self.lock_tolerance {
                st.unlock_count += 1;
                if st.unlock_count >= 4 {
                    r.locked = false;
                    st.rate = 0.0;
                    st.lock_count = 0;
                }
            } else {
                st.unlock_count = 0;
            }
        } else if st.lock_count >= self.lock_periods {
            r.locked = true;
            st.ever_locked = true;
            st.unlock_count = 0;
            st.periods_since_lock = 0;
        }

        // Gain schedule and update. Once locked, a single period moves the amplitude by at
        // most g · 4 × the lock tolerance.
        let e = if r.locked {
            e.clamp(-4.0 * self.lock_tolerance, 4.0 * self.lock_tolerance)
        } else {
            e
        };
        let (g, gi) = if r.locked {
            st.periods_since_lock = st.periods_since_lock.saturating_add(1);
            let m = st.periods_since_lock as f32;
            let g = 1.0 / (m + 1.0 / self.gain_acquisition);
            if g > self.gain_tracking {
                (g, 0.0)
            } else {
                let g = self.gain_tracking;
                (g, 0.5 * g * g)
            }
        } else {
            (self.gain_acquisition, 0.0)
        };
        st.rate = (st.rate + gi * e).clamp(-0.05, 0.05);
        // A step of g along ln a towards the period's estimate a/(1 − e) of a0: exact
        // (Newton) for g = 1 with the linearised detector, a(1 + g e) to first order.
        let step = libm::expf(-g * libm::logf(1.0 - e));
        let a = st.amplitude_a * step * (1.0 + st.rate);
        if a.is_finite() {
            if a <= self.min_amplitude_a || a >= self.max_amplitude_a {
                st.rate = 0.0;
            }
            st.amplitude_a = a.clamp(self.min_amplitude_a, self.max_amplitude_a);
        }
        if r.locked {
            self.follow_time_of_flight(st);
        }
    }

    /// Rescale the flight part of the response delay to the locked amplitude (∝ beam speed)
    /// when it has moved by more than 0.1 % since the last update.
    fn follow_time_of_flight(&self, st: &mut SpinRotatorState) {
        let reference = self.settings.response_reference_amplitude_a;
        let Some(model) = self.response else {
            return;
        };
        if !(reference > 0.0) || (st.amplitude_a / st.response_amplitude_a - 1.0).abs() < 1e-3 {
            return;
        }
        st.response_amplitude_a = st.amplitude_a;
        let fixed = self.fixed_delay_s;
        // The sampled responses at the configured delay, turned by the change of delay: a
        // few polynomial sines, cheap enough for the sample interrupt of a microcontroller
        // without FPU (exact for the continuous response; for the sampled one the change of
        // the aliased terms with the delay is of second order and below 1e-6 here).
        let tau = fixed + (model.tau_s - fixed) * reference / st.amplitude_a;
        let dtau = tau - model.tau_s;
        let f = self.settings.sawtooth_frequency_hz;
        let h: [Cf32; 4] = core::array::from_fn(|k| {
            let (sn, cs) = sin_cos_turns(-(k as f32 + 1.0) * f * dtau);
            self.sampled_response[k] * Cf32::new(cs, sn)
        });
        st.lag_compensation = h[0] / h[1];
        st.harmonic_correction = [
            Cf32::ONE / h[1].conj(),
            Cf32::ONE / h[2].conj(),
            Cf32::ONE / h[3].conj(),
        ];
        if self.settings.correct_readout {
            st.response_correction = Cf32::ONE / h[0].conj();
        }
    }
}

/// `cos 2δ = (re² − im²)/|a|²` without trigonometry.
#[inline]
fn cos_2delta(a: Cf32) -> f32 {
    let n = a.norm_sqr();
    if n > 0.0 {
        (a.re * a.re - a.im * a.im) / n
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ideal_settings() -> SpinRotatorSettings {
        SpinRotatorSettings {
            response: None,
            wavelength_spread_rel: 0.0,
            ..Default::default()
        }
    }

    /// Ideal instrument (no delay, no poles): the sample taken at the end of an interval sees
    /// the ramp there, `y = C (1 + P cos(Ω0 I − δ))` with `I` half a step above the command.
    fn ideal_sample(sr: &SpinRotator, command_a: f32, omega: f32, p: f32, delta: f32) -> f32 {
        let half_step = sr.readout().amplitude_a / sr.config.samples_per_period();
        1.0 + p * libm::cosf(omega * (command_a + half_step) - delta)
    }

    fn run_ideal(settings: &SpinRotatorSettings, a0: f32, delta: f32, samples: usize) -> Readout {
        let mut sr = SpinRotator::new(settings).unwrap();
        let omega = core::f32::consts::PI / a0;
        let mut y = 1.0;
        for _ in 0..samples {
            let i = sr.step(y);
            y = ideal_sample(&sr, i, omega, 0.36, delta);
        }
        *sr.readout()
    }

    /// `plan` + `absorb` a period at a time is `step` sample by sample, bit for bit, through
    /// acquisition, lock and tracking (an instrument with one sample of memory and a
    /// deterministic "noise" so that every branch is exercised).
    #[test]
    fn block_processing_is_step_bit_for_bit() {
        let s = SpinRotatorSettings {
            initial_amplitude_a: 0.3,
            ..Default::default()
        };
        let omega = core::f32::consts::PI / 0.7;
        let instrument = |cmd: f32, k: u32| {
            let jitter = ((k.wrapping_mul(2_654_435_761) >> 16) as f32 / 65_536.0 - 0.5) * 0.02;
            1.0 + 0.36 * libm::cosf(omega * cmd - 0.4) + jitter
        };
        let mut a = SpinRotator::new(&s).unwrap();
        let mut b = a;
        let mut y_a = 1.0f32;
        let mut cmds_a = [0.0f32; 20_000];
        for (k, c) in cmds_a.iter_mut().enumerate() {
            *c = a.step(y_a);
            y_a = instrument(*c, k as u32);
        }
        let mut ticks = [SawtoothTick {
            turns: 0.0,
            ramp: 0.0,
            period_start: false,
            period_end: false,
        }; 77];
        let mut cmds = [0.0f32; 77];
        let mut ys = [0.0f32; 77];
        let mut y_b = 1.0f32;
        let mut k = 0u32;
        while k < 20_000 {
            let room = (20_000 - k).min(77) as usize;
            let n = b.plan(&mut ticks[..room], &mut cmds[..room]);
            for i in 0..n {
                assert_eq!(cmds[i].to_bits(), cmds_a[k as usize + i].to_bits());
                ys[i] = y_b;
                y_b = instrument(cmds[i], k + i as u32);
            }
            b.absorb(&ticks[..n], &ys[..n]);
            k += n as u32;
        }
        assert_eq!(a.state, b.state);
        assert!(a.readout().locked);
    }

    #[test]
    fn locks_and_reads_out_on_an_ideal_instrument() {
        let s = ideal_settings();
        for k in 0..16 {
            let delta = k as f32 * core::f32::consts::TAU / 16.0 - 3.0;
            for &start in &[0.3f32, 1.7] {
                let a0 = 0.5;
                let st = SpinRotatorSettings {
                    initial_amplitude_a: start * a0,
                    ..s
                };
                let r = run_ideal(&st, a0, delta, 200 * 80);
                assert!(
                    (r.amplitude_a / a0 - 1.0).abs() < 2e-3,
                    "δ={delta} start={start}: a/a0={}",
                    r.amplitude_a / a0
                );
                assert!(r.locked);
                assert!((r.polarisation - 0.36).abs() < 2e-3, "{}", r.polarisation);
                let dd = libm::remainderf(r.phase_rad - delta, core::f32::consts::TAU);
                // The command holds the mid-interval ramp value: no phase lag.
                assert!(dd.abs() < 5e-3, "δ={delta}: read {}", r.phase_rad);
            }
        }
    }

    #[test]
    fn refuses_bad_settings_by_name() {
        let s = SpinRotatorSettings::default();
        let cases: [(SpinRotatorSettings, &str); 7] = [
            (
                SpinRotatorSettings {
                    averaging: Averaging::Lowpass {
                        time_constant_s: 0.0,
                    },
                    ..s
                },
                "time_constant_s",
            ),
            (
                SpinRotatorSettings {
                    hold_threshold: 1.2,
                    ..s
                },
                "hold_threshold",
            ),
            (
                SpinRotatorSettings {
                    sample_rate_hz: 1003.0,
                    ..s
                },
                "sawtooth_frequency_hz",
            ),
            (
                SpinRotatorSettings {
                    acquisition_bandwidth_hz: 1.6,
                    ..s
                },
                "acquisition_bandwidth_hz",
            ),
            (
                SpinRotatorSettings {
                    initial_amplitude_a: 2.0,
                    ..s
                },
                "initial_amplitude_a",
            ),
            (
                SpinRotatorSettings {
                    lock_periods: 0,
                    ..s
                },
                "lock_periods",
            ),
            (
                SpinRotatorSettings {
                    tracking_bandwidth_hz: -1.0,
                    ..s
                },
                "tracking_bandwidth_hz",
            ),
        ];
        for (settings, name) in cases {
            let e = SpinRotatorConfig::new(&settings).unwrap_err();
            assert_eq!(e.setting, name, "{e}");
        }
        // The stability limit is computed: 2 f / (2π k) with k = 1.
        let e = SpinRotatorConfig::new(&cases[3].0).unwrap_err();
        assert!((e.limit.unwrap() - 2.0 * 5.0 / core::f32::consts::TAU).abs() < 1e-4);
        // A non-whole period is fine with the low-pass.
        let lp = SpinRotatorSettings {
            sample_rate_hz: 1003.0,
            averaging: Averaging::Lowpass {
                time_constant_s: 1.0,
            },
            acquisition_bandwidth_hz: 0.3,
            ..s
        };
        assert!(SpinRotatorConfig::new(&lp).is_ok());
    }

    #[test]
    fn nan_and_saturated_samples_do_not_corrupt_the_state() {
        let s = SpinRotatorSettings {
            input_min: 0.0,
            input_max: 5.0,
            ..ideal_settings()
        };
        let mut sr = SpinRotator::new(&s).unwrap();
        let a0 = 0.5f32;
        let omega = core::f32::consts::PI / a0;
        let mut y = 1.0;
        for k in 0..200 * 60 {
            let i = sr.step(y);
            assert!(i.is_finite());
            y = ideal_sample(&sr, i, omega, 0.36, 0.4);
            if k % 997 == 0 {
                y = f32::NAN;
            } else if k % 1231 == 0 {
                y = 5.0;
            }
        }
        let r = sr.readout();
        assert!(r.invalid_samples > 10);
        assert!((r.amplitude_a / a0 - 1.0).abs() < 5e-3, "{}", r.amplitude_a);
        assert!(r.polarisation.is_finite() && r.error.is_finite());
    }

    #[test]
    fn holds_while_polarisation_is_absent() {
        let s = ideal_settings();
        let mut sr = SpinRotator::new(&s).unwrap();
        let a0 = 0.5f32;
        let omega = core::f32::consts::PI / a0;
        let mut y = 1.0;
        let mut held_amplitude = 0.0;
        for k in 0..200 * 120 {
            let i = sr.step(y);
            let p = if (200 * 40..200 * 80).contains(&k) {
                0.0
            } else {
                0.36
            };
            y = ideal_sample(&sr, i, omega, p, 0.4);
            if k == 200 * 41 {
                held_amplitude = sr.readout().amplitude_a;
                assert!(sr.readout().holding);
            }
            if k == 200 * 79 {
                assert_eq!(sr.readout().amplitude_a, held_amplitude);
            }
        }
        assert!(!sr.readout().holding);
        assert!((sr.readout().amplitude_a / a0 - 1.0).abs() < 2e-3);
    }
}
