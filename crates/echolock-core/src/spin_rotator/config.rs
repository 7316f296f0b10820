//! The spin-rotator's coefficients, derived once from its settings by named steps: the
//! sampling (drive and averaging), the amplitude limits, the lock rules, the detector
//! levels, the apparatus response, the statistics' model, and the acquisition gain and the
//! tracking estimator's process noise.

use super::settings::{Averaging, InstrumentSettings, SpinRotatorSettings};
use crate::amplitude_tracker::AmplitudeTracker;
use crate::coil::CoilDac;
use crate::complex::Cf32;
use crate::drive::SawtoothDrive;
use crate::error_detector::ErrorDetector;
use crate::guard::InputGuard;
use crate::lockin::{Lockin, LockinAveraging};
use crate::lowpass::Lowpass;
use crate::period_average::PeriodAverage;
use crate::response::{ResponseModel, ResponseSource};
use crate::sawtooth_model::SawtoothModel;
use crate::settings::SettingError;

/// Coefficients of the spin-rotator, derived once from [`SpinRotatorSettings`] and
/// [`InstrumentSettings`]. They change only when the settings do; what changes as the
/// run goes on (the amplitude, the lock, the corrections that follow the time of flight)
/// is in [`super::SpinRotatorState`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpinRotatorConfig {
    pub(super) drive: SawtoothDrive,
    pub(super) inv_n: f32,
    pub(super) averaging: LockinAveraging,
    pub(super) lockin: Lockin,
    pub(super) detector: ErrorDetector,
    pub(super) guard: InputGuard,
    pub(super) initial_amplitude_a: f32,
    pub(super) min_amplitude_a: f32,
    pub(super) max_amplitude_a: f32,
    pub(super) gain_acquisition: f32,
    pub(super) gain_tracking: f32,
    pub(super) tracker: AmplitudeTracker,
    pub(super) lock_tolerance: f32,
    pub(super) lock_periods: u32,
    pub(super) lock_uncertainty: f32,
    pub(super) centre_offset_rel: f32,
    /// The largest `a + |c|` whose command, with the drive's L/R and AC compensation,
    /// stays within `max_amplitude_a` (A): an offset beyond it would clip the flyback.
    pub(super) peak_limit_a: f32,
    /// The share of `peak_limit_a − a` the centre offset may take: the AC pre-emphasis adds
    /// to the command the integral of the offset, which with the sign's pattern (half a
    /// block first) swings by `±⌈M/2⌉ N g |c|` (`M = centre_offset_periods`, `g` its gain per
    /// sample), so `|c| ≤ (peak − a) m / (m + ⌈M/2⌉ N g)` with `m` the ramp's command margin
    /// (1 without AC coupling).
    pub(super) offset_headroom: f32,
    /// Whether the centre offset alternates while tracking: with boxcar lock-ins and a
    /// `centre_offset_rel` > 0 (low-pass lock-ins would mix the two signs' periods).
    pub(super) alternates_offset: bool,
    /// Periods the offset keeps its sign.
    pub(super) centre_offset_periods: u32,
    /// The factor by which the low-pass lock-ins' correlation between periods inflates the
    /// variance of an average over many periods (1 for boxcar lock-ins): `1/(1 − (τ/T)(1 −
    /// e^{−T/τ}))` for a first-order low-pass of time constant τ averaged over periods T.
    pub(super) noise_correlation: f32,
    /// The detector's background (detector units).
    pub(super) background: f32,
    /// The wavelength spread of the statistics' model ([`Self::new_model`]; the model itself
    /// lives in the state only: a microcontroller's stack holds several copies of a
    /// configuration while it prepares one).
    pub(super) model_spread_rel: f32,
    pub(super) frequency_hz: f32,
    pub(super) sample_rate_hz: f32,
    pub(super) period_s: f32,
    /// The response the drive leaves (the coil's compensated lag removed), its part that
    /// does not scale with the time of flight, and the amplitude at which its delay holds
    /// (0: the delay is not rescaled).
    pub(super) response: Option<ResponseModel>,
    pub(super) fixed_delay_s: f32,
    pub(super) reference_amplitude_a: f32,
    /// The read-out corrects for the response at f.
    pub(super) corrects_readout: bool,
    /// The response corrections `1/conj(h(n f))` of the 1f–4f harmonics at the configured
    /// delay (the estimator always uses corrected statistics; `correct_readout = false` only
    /// refers the reported |P| and δ back to the uncorrected 1f, for comparison).
    pub(super) harmonic_correction: [Cf32; 4],
    /// The sampled response at f, 2f, 3f, 4f for the configured delay.
    pub(super) sampled_response: [Cf32; 4],
    /// `h(f)/h(2f)` at the configured delay.
    pub(super) lag_compensation: Cf32,
    /// cos and sin of the reference's phase step per sample.
    pub(super) ref_cos: f32,
    pub(super) ref_sin: f32,
}

/// The drive and the lock-in averaging.
struct Sampling {
    drive: SawtoothDrive,
    averaging: LockinAveraging,
}

/// The apparatus response as the controller uses it.
struct Response {
    model: Option<ResponseModel>,
    fixed_delay_s: f32,
    reference_amplitude_a: f32,
    sampled: [Cf32; 4],
    lag_compensation: Cf32,
    harmonic_correction: [Cf32; 4],
}

impl SpinRotatorConfig {
    /// Validate the settings (each against its range, then the rules between them) and
    /// derive the coefficients. `guard` is the detector's valid input range (the ADC's
    /// rails). Every refusal names the setting.
    pub fn new(
        settings: &SpinRotatorSettings,
        instrument: &InstrumentSettings,
        guard: InputGuard,
    ) -> Result<Self, SettingError> {
        let (s, i) = (settings, instrument);
        s.validate()?;
        i.validate()?;
        let sampling = Self::sampling(s, i)?;
        Self::check_amplitudes(s)?;
        Self::check_guard(guard)?;
        let response = Self::response(s, i)?;
        Self::check_offset_periods(s, i, &sampling)?;
        let detector = ErrorDetector {
            kind: s.error_detector,
            normalise_slope: s.normalise_slope,
        };
        let spread = Self::wavelength_spread(s, i);
        let (gain_acquisition, gain_tracking) = Self::loop_gains(s, &sampling, &detector)?;
        let drive = sampling.drive;
        let step = drive.sawtooth.step_turns();
        let n = drive.sawtooth.samples_per_period();
        let margin = Self::command_margin(&drive, n);
        let peak_limit_a = s.max_amplitude_a / margin;
        let offset_headroom =
            margin / (margin + s.centre_offset_periods.div_ceil(2) as f32 * n * drive.ac_gain());
        // q = (g_trk · 1 %)²: the steady-state gain √(q/R) is g_trk at a per-period noise of 1 %.
        let q = gain_tracking * 0.01;
        Ok(SpinRotatorConfig {
            drive,
            inv_n: 1.0 / n,
            averaging: sampling.averaging,
            lockin: Lockin::new(sampling.averaging),
            detector,
            guard,
            initial_amplitude_a: s.initial_amplitude_a,
            min_amplitude_a: s.min_amplitude_a,
            max_amplitude_a: s.max_amplitude_a,
            gain_acquisition,
            gain_tracking,
            tracker: AmplitudeTracker {
                process_noise: q * q,
            },
            lock_tolerance: s.lock_tolerance,
            lock_periods: s.lock_periods,
            lock_uncertainty: s.lock_uncertainty_rel,
            centre_offset_rel: s.centre_offset_rel,
            peak_limit_a,
            offset_headroom,
            centre_offset_periods: s.centre_offset_periods,
            alternates_offset: s.centre_offset_rel > 0.0
                && matches!(sampling.averaging, LockinAveraging::Period(_)),
            noise_correlation: match sampling.averaging {
                LockinAveraging::Period(_) => 1.0,
                LockinAveraging::Lowpass(_) => {
                    let r = (s.lowpass_time_constant_s * s.sawtooth_frequency_hz) as f64;
                    (1.0 / (1.0 + r * libm::expm1(-1.0 / r))) as f32
                }
            },
            background: i.background_v,
            model_spread_rel: spread,
            frequency_hz: s.sawtooth_frequency_hz,
            sample_rate_hz: i.sample_rate_hz,
            period_s: 1.0 / s.sawtooth_frequency_hz,
            response: response.model,
            fixed_delay_s: response.fixed_delay_s,
            reference_amplitude_a: response.reference_amplitude_a,
            corrects_readout: s.correct_readout,
            harmonic_correction: response.harmonic_correction,
            sampled_response: response.sampled,
            lag_compensation: response.lag_compensation,
            ref_cos: libm::cos(core::f64::consts::TAU * step) as f32,
            ref_sin: libm::sin(core::f64::consts::TAU * step) as f32,
        })
    }

    /// The sawtooth drive (with the AC and L/R pre-compensation asked for) and the lock-in
    /// averaging.
    fn sampling(s: &SpinRotatorSettings, i: &InstrumentSettings) -> Result<Sampling, SettingError> {
        let boxcar = s.averaging == Averaging::Boxcar;
        let drive = SawtoothDrive::new(
            s.sawtooth_frequency_hz,
            i.sample_rate_hz,
            boxcar,
            Self::ac_corner_hz(s, i),
        )?
        .with_coil_lag(Self::coil_lag_s(s, i), i.sample_rate_hz)?;
        let averaging = match s.averaging {
            Averaging::Boxcar => LockinAveraging::Period(PeriodAverage::new(
                drive.sawtooth.whole_samples_per_period().unwrap_or(1),
            )),
            Averaging::Lowpass => LockinAveraging::Lowpass(
                Lowpass::new(s.lowpass_time_constant_s, i.sample_rate_hz).map_err(|e| {
                    SettingError {
                        setting: "lowpass_time_constant_s",
                        ..e
                    }
                })?,
            ),
        };
        Ok(Sampling { drive, averaging })
    }

    /// The AC corner the drive pre-compensates (0: none).
    fn ac_corner_hz(s: &SpinRotatorSettings, i: &InstrumentSettings) -> f32 {
        if s.ac_compensation {
            i.ac_corner_hz
        } else {
            0.0
        }
    }

    /// The coil L/R the drive pre-compensates (0: none).
    fn coil_lag_s(s: &SpinRotatorSettings, i: &InstrumentSettings) -> f32 {
        if s.coil_lag_compensation {
            i.coil_time_constant_s
        } else {
            0.0
        }
    }

    /// The wavelength spread the read-out corrects for (0: none).
    fn wavelength_spread(s: &SpinRotatorSettings, i: &InstrumentSettings) -> f32 {
        if s.envelope_correction {
            i.wavelength_spread_rel
        } else {
            0.0
        }
    }

    /// A sign held for more than a period needs the closed-form transient (with the
    /// detector's memory beyond the period before), which needs the response's delay to end
    /// 3 samples before the period does.
    fn check_offset_periods(
        s: &SpinRotatorSettings,
        i: &InstrumentSettings,
        sampling: &Sampling,
    ) -> Result<(), SettingError> {
        if s.centre_offset_periods <= 1 || s.centre_offset_rel == 0.0 {
            return Ok(());
        }
        let n = sampling.drive.sawtooth.samples_per_period();
        let delay_samples = libm::floorf(i.response_tau_s * i.sample_rate_hz);
        if delay_samples + 3.0 > n {
            return Err(SettingError::new(
                "centre_offset_periods",
                s.centre_offset_periods as f32,
                "must be 1 when the response's delay reaches within 3 samples of the period's end (response_tau_s × sample_rate_hz + 3 > sample_rate_hz / sawtooth_frequency_hz): the transient of a held offset is modelled only for shorter delays",
            )
            .with_limit(1.0));
        }
        Ok(())
    }

    /// `min < max`, and the start within them.
    fn check_amplitudes(s: &SpinRotatorSettings) -> Result<(), SettingError> {
        if !(s.max_amplitude_a > s.min_amplitude_a) {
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
        Ok(())
    }

    /// A valid input range is not empty.
    fn check_guard(g: InputGuard) -> Result<(), SettingError> {
        if g.min.is_nan() || g.max.is_nan() || !(g.max > g.min) {
            return Err(SettingError::new(
                "input_max",
                g.max,
                "must be > input_min (detector units)",
            ));
        }
        Ok(())
    }

    /// The response the drive leaves (the compensated coil lag removed from the delay),
    /// sampled at the harmonics, and the corrections derived from it.
    fn response(s: &SpinRotatorSettings, i: &InstrumentSettings) -> Result<Response, SettingError> {
        let f = s.sawtooth_frequency_hz;
        let fs = i.sample_rate_hz;
        let lag_s = Self::coil_lag_s(s, i);
        let tau = i.response_tau_s;
        let model = match s.response {
            ResponseSource::Configured => {
                if lag_s > tau {
                    return Err(SettingError::new(
                        "coil_time_constant_s",
                        lag_s,
                        "must not exceed response_tau_s, which includes the coil's lag (s)",
                    )
                    .with_limit(tau));
                }
                Some(ResponseModel {
                    tau_s: tau - lag_s,
                    f1_hz: i.response_f1_hz,
                    f2_hz: i.response_f2_hz,
                })
            }
            ResponseSource::None => None,
        };
        if !(i.response_fixed_delay_s <= tau) {
            return Err(SettingError::new(
                "response_fixed_delay_s",
                i.response_fixed_delay_s,
                "must be in [0, response_tau_s] (s)",
            ));
        }
        let sampled = match model {
            Some(r) => [1.0, 2.0, 3.0, 4.0].map(|n| r.eval_sampled(n * f, fs)),
            None => [Cf32::ONE; 4],
        };
        let (h1, h2) = match model {
            Some(r) => (r.eval_sampled(f, fs), r.eval_sampled(2.0 * f, fs)),
            None => (Cf32::ONE, Cf32::ONE),
        };
        let reference_amplitude_a = if s.follow_time_of_flight && model.is_some() {
            i.response_reference_amplitude_a
        } else {
            0.0
        };
        Ok(Response {
            model,
            fixed_delay_s: (i.response_fixed_delay_s - lag_s).max(0.0),
            reference_amplitude_a,
            sampled,
            lag_compensation: h1 / h2,
            harmonic_correction: [
                Cf32::ONE / h1.conj(),
                Cf32::ONE / sampled[1].conj(),
                Cf32::ONE / sampled[2].conj(),
                Cf32::ONE / sampled[3].conj(),
            ],
        })
    }

    /// Gains per period `(acquisition, tracking)`, `g = 2π B/f`. The acquisition estimates
    /// `ln a0` by `θ̂ ← θ̂ + g (ln a − x̂ − θ̂)` and drives `a = e^θ̂` two periods later;
    /// with a detector of slope `k` (`x̂ = k x`) the error obeys
    /// `ε' = (1 − g) ε + g (1 − k) ε_{−2}`, stable for `g < 1` at every `k` in `(0, 2)`, so
    /// gains are refused at or beyond `g = 1` (a full Newton step); with the low-pass, whose
    /// lag mixes periods, at or beyond `g k_max = 1` as before.
    fn loop_gains(
        s: &SpinRotatorSettings,
        sampling: &Sampling,
        detector: &ErrorDetector,
    ) -> Result<(f32, f32), SettingError> {
        let f = s.sawtooth_frequency_hz;
        let limit = match sampling.averaging {
            LockinAveraging::Period(_) => 1.0,
            LockinAveraging::Lowpass(_) => 1.0 / detector.max_slope(),
        };
        let max_bw = limit * f / core::f32::consts::TAU;
        for (name, bw) in [
            ("acquisition_bandwidth_hz", s.acquisition_bandwidth_hz),
            ("tracking_bandwidth_hz", s.tracking_bandwidth_hz),
        ] {
            if bw >= max_bw {
                return Err(SettingError::new(
                    name,
                    bw,
                    "makes the amplitude loop unstable (its gain per period 2π B/f must stay below 1, and below 1/(detector slope) with the low-pass)",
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
        Ok((
            core::f32::consts::TAU * s.acquisition_bandwidth_hz / f,
            core::f32::consts::TAU * s.tracking_bandwidth_hz / f,
        ))
    }

    /// Samples per sawtooth period.
    pub fn samples_per_period(&self) -> f32 {
        self.drive.sawtooth.samples_per_period()
    }

    /// Sawtooth period (s).
    pub fn period_s(&self) -> f32 {
        self.period_s
    }

    /// The statistics' model at the configured centre offset and response.
    pub(super) fn new_model(&self) -> SawtoothModel {
        let mut m = SawtoothModel::new(
            self.drive.sawtooth.samples_per_period(),
            self.model_spread_rel,
            core::f32::consts::PI * self.centre_offset_rel,
        );
        self.set_model_transient(&mut m);
        m
    }

    /// The offset transient of the configured response (at the configured delay) and the
    /// offset's sign pattern in `model`.
    pub(super) fn set_model_transient(&self, model: &mut SawtoothModel) {
        let filter = self
            .response
            .unwrap_or(ResponseModel::IDENTITY)
            .sampled_filter(self.sample_rate_hz);
        model.set_transient(&filter, &self.harmonic_correction);
        model.set_sign_periods(self.centre_offset_periods);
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
        dac.max_current_a() / Self::command_margin(&self.drive, self.samples_per_period())
    }

    /// The largest command per ampere of `a + |c|`: the ramp's extreme values are ±(1 − 1/N)
    /// of the amplitude; the L/R compensation overshoots them at the flyback, the AC
    /// pre-emphasis adds its integral (at most a quarter period's worth; a conservative sum
    /// of the two).
    fn command_margin(drive: &SawtoothDrive, n: f32) -> f32 {
        (1.0 - 1.0 / n) * drive.lag_headroom() + drive.ac_gain() * n * 0.25
    }
}
