//! What changes as the spin-rotator runs: the drive's phase, the lock-in sums, the
//! amplitude and its loop, the lock, and the corrections that follow the time of flight.

use super::config::SpinRotatorConfig;
use crate::complex::Cf32;
use crate::drive::SawtoothDriveState;
use crate::error_detector::ErrorDetectorState;
use crate::lockin::LockinState;
use crate::lowpass::LowpassState;
use crate::period_average::PeriodAverageState;
use crate::polarimeter::PolarimeterState;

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
    pub(super) drive: SawtoothDriveState,
    /// DC level (deviation from the estimate): boxcar sum or low-pass output.
    pub(super) dc: PeriodAverageState,
    pub(super) dc_lowpass: LowpassState,
    /// Lock-ins at 1f and 2f (the outputs of the last period or sample).
    pub(super) lockin1: LockinState,
    pub(super) lockin2: LockinState,
    /// Lock-ins at 3f and 4f (amplitude correction only).
    pub(super) lockin3: LockinState,
    pub(super) lockin4: LockinState,
    /// Low-pass mode: per-period sums of the low-pass outputs C, X1, Y1, … X4, Y4.
    pub(super) lp_sums: [f32; 9],
    pub(super) amplitude_a: f32,
    pub(super) period_amplitude_a: f32,
    pub(super) rate: f32,
    pub(super) dc_estimate: f32,
    pub(super) period_invalid: bool,
    pub(super) lock_count: u32,
    pub(super) unlock_count: u32,
    pub(super) periods_since_lock: u32,
    pub(super) initialised: bool,
    pub(super) ever_locked: bool,
    /// The lag compensation and the response corrections at the current time of flight.
    pub(super) detector: ErrorDetectorState,
    pub(super) polarimeter: PolarimeterState,
    pub(super) harmonic_correction: [Cf32; 3],
    /// Smoothed 1f value for the amplitude correction, and periods it has averaged.
    pub(super) w_smooth: Cf32,
    pub(super) w_smooth_n: u32,
    pub(super) response_amplitude_a: f32,
    /// Running mean of |P| while locked.
    pub(super) polarisation_mean: f32,
    /// Lock-in reference (sin ψ, cos ψ) of the last sample and samples since it was exact.
    pub(super) reference: (f32, f32),
    pub(super) ref_age: u32,
    pub(super) readout: Readout,
}

impl SpinRotatorState {
    /// Initial state for `config`.
    pub fn new(config: &SpinRotatorConfig) -> Self {
        let mut s = SpinRotatorState {
            amplitude_a: config.initial_amplitude_a,
            period_amplitude_a: config.initial_amplitude_a,
            ..Default::default()
        };
        s.take_corrections(config);
        s.readout.amplitude_a = config.initial_amplitude_a;
        s
    }

    /// The corrections of `config` at its configured delay (a new configuration, or a
    /// restart).
    pub(super) fn take_corrections(&mut self, config: &SpinRotatorConfig) {
        self.detector = ErrorDetectorState {
            lag_compensation: config.lag_compensation,
        };
        self.polarimeter = PolarimeterState {
            response_correction: config.response_correction,
        };
        self.harmonic_correction = config.harmonic_correction;
        self.response_amplitude_a = config.reference_amplitude_a;
    }

    /// Latest read-outs.
    pub fn readout(&self) -> &Readout {
        &self.readout
    }
}
