//! What changes as the spin-rotator runs: the drive's phase, the lock-in sums, the period
//! waiting to be processed, the amplitude and centre offset, the acquisition and the tracking
//! estimator, the references the estimator uses, and the corrections that follow the time of
//! flight.

use super::config::SpinRotatorConfig;
use crate::amplitude_tracker::AmplitudeTrackerState;
use crate::complex::Cf32;
use crate::drive::SawtoothDriveState;
use crate::error_detector::ErrorDetectorState;
use crate::lockin::LockinState;
use crate::lowpass::LowpassState;
use crate::period_average::PeriodAverageState;
use crate::sawtooth_model::SawtoothModel;
use crate::window::PeriodStatistics;

/// Latest read-outs of the controller: those of the last period processed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Readout {
    /// Sawtooth amplitude of the period (A).
    pub amplitude_a: f32,
    /// Centre offset of the period (A).
    pub centre_offset_a: f32,
    /// The acquisition detector's error of the period (≈ −(a/a0 − 1)).
    pub error: f32,
    /// The period's relative amplitude error: the tracking estimator's measurement `x̂`, or
    /// `−error` while acquiring.
    pub amplitude_error: f32,
    /// The estimate of the perfect amplitude a0 after the period (A).
    pub amplitude_estimate_a: f32,
    /// The estimate's relative standard deviation (∞ while acquiring).
    pub amplitude_uncertainty_rel: f32,
    /// |P| of the period (sample-referred, corrected for the prior amplitude error).
    pub polarisation: f32,
    /// δ of the period (rad, sample-referred).
    pub phase_rad: f32,
    /// DC level C of the period (detector units).
    pub offset: f32,
    /// `A1 + iA2` of the period (detector units, sample-referred, corrected).
    pub a: Cf32,
    /// The tracking estimator runs (the acquisition has handed over).
    pub tracking: bool,
    /// Locked: tracking, with the estimate of a0 to `lock_uncertainty_rel` and the period's
    /// amplitude within 1 % of it.
    pub locked: bool,
    /// The period carried almost no information on the amplitude (its measurement variance
    /// exceeds 100 times the estimate's): the amplitude holds.
    pub holding: bool,
    /// The period was valid (no NaN or saturated sample).
    pub valid: bool,
    /// Periods processed.
    pub periods: u32,
    /// Invalid (NaN or saturated) samples so far.
    pub invalid_samples: u32,
    /// What the window read-out ([`crate::window::Window`]) takes from the period.
    pub statistics: PeriodStatistics,
}

/// The averages of one period: DC level and the 1f–4f lock-in outputs, as measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct PeriodAverages {
    pub(super) c: f32,
    pub(super) x: [Cf32; 4],
}

/// A period whose end has been reached but whose processing is pending.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct Pending {
    pub(super) averages: PeriodAverages,
    pub(super) valid: bool,
    pub(super) amplitude_a: f32,
    pub(super) offset_a: f32,
    /// The change of the centre offset at the period's start (A).
    pub(super) offset_change_a: f32,
    /// The change of the amplitude at the period's start (A).
    pub(super) amplitude_change_a: f32,
    /// The change of the centre offset at the last change of its sign (A; 0 without an
    /// offset).
    pub(super) offset_flip_a: f32,
    /// Periods since the sign last changed.
    pub(super) periods_since_flip: u32,
}

/// Acquiring (the universal-curve Newton steps) or tracking (the Kalman filter).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(super) enum Mode {
    #[default]
    Acquiring,
    Tracking,
}

/// Run-time state of the spin-rotator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpinRotatorState {
    pub(super) drive: SawtoothDriveState,
    /// DC level (deviation from the estimate): boxcar sum or low-pass output.
    pub(super) dc: PeriodAverageState,
    pub(super) dc_lowpass: LowpassState,
    /// Lock-ins at 1f–4f (the outputs of the last period or sample).
    pub(super) lockin: [LockinState; 4],
    /// Low-pass mode: per-period sums of the low-pass outputs C, X1, Y1, … X4, Y4.
    pub(super) lp_sums: [f32; 9],
    /// The amplitude the next period starts with (A).
    pub(super) amplitude_a: f32,
    /// The amplitude and centre offset of the current period, latched at its start, the
    /// change of the offset then, and the sign the next period's offset takes.
    pub(super) period_amplitude_a: f32,
    pub(super) period_offset_a: f32,
    pub(super) period_offset_change_a: f32,
    /// The latched period's offset history: the change at the last sign change (A) and the
    /// periods since.
    pub(super) period_offset_flip_a: f32,
    pub(super) period_since_flip: u32,
    pub(super) period_amplitude_change_a: f32,
    pub(super) offset_period: u32,
    /// What the last processed period asks for, the amplitude and whether to offset the
    /// centre (tracking); they take effect at the next period end (so that when the
    /// processing runs does not matter).
    pub(super) amplitude_new_a: f32,
    pub(super) offset_on_new: bool,
    pub(super) offset_on: bool,
    pub(super) pending: Option<Pending>,
    pub(super) dc_estimate: f32,
    pub(super) period_invalid: bool,
    pub(super) initialised: bool,
    pub(super) mode: Mode,
    pub(super) lock_count: u32,
    /// The acquisition's estimate of ln a0.
    pub(super) acquisition_log_amplitude: f32,
    pub(super) tracker: AmplitudeTrackerState,
    /// Running references: the polarisation (sample-referred) and the level C′, with the
    /// periods they average; the noise variance of a harmonic's component.
    pub(super) p_ref: Cf32,
    pub(super) p_ref_n: u32,
    /// CUSUM of the periods' departures from the polarisation reference (see
    /// `period::POLARISATION_CUSUM_LIMIT`).
    pub(super) p_ref_cusum: f32,
    /// Consecutive periods whose polarisation restarted the reference.
    pub(super) p_ref_restarts: u8,
    /// CUSUM of the fits' residuals against the measured noise.
    pub(super) residual_cusum: f32,
    pub(super) c_ref: f32,
    pub(super) c_ref_n: u32,
    pub(super) noise_var: f32,
    pub(super) noise_n: u32,
    /// The statistics' model at the current centre phase and time of flight.
    pub(super) model: SawtoothModel,
    /// The lag compensation and the response corrections at the current time of flight.
    pub(super) detector: ErrorDetectorState,
    pub(super) harmonic_correction: [Cf32; 4],
    pub(super) response_amplitude_a: f32,
    /// The amplitude the model's offset transient was last computed at (A; 0: at the
    /// configured delay).
    pub(super) transient_amplitude_a: f32,
    /// Lock-in reference (sin ψ, cos ψ) of the last sample and samples since it was exact.
    pub(super) reference: (f32, f32),
    pub(super) ref_age: u32,
    pub(super) readout: Readout,
}

impl SpinRotatorState {
    /// Initial state for `config`.
    pub fn new(config: &SpinRotatorConfig) -> Self {
        let a = config.initial_amplitude_a;
        let mut s = SpinRotatorState {
            drive: SawtoothDriveState::default(),
            dc: PeriodAverageState::default(),
            dc_lowpass: LowpassState::default(),
            lockin: [LockinState::default(); 4],
            lp_sums: [0.0; 9],
            amplitude_a: a,
            period_amplitude_a: a,
            period_offset_a: 0.0,
            period_offset_change_a: 0.0,
            period_offset_flip_a: 0.0,
            period_since_flip: 0,
            period_amplitude_change_a: 0.0,
            offset_period: 0,
            amplitude_new_a: a,
            offset_on_new: false,
            offset_on: false,
            pending: None,
            dc_estimate: 0.0,
            period_invalid: false,
            initialised: false,
            mode: Mode::Acquiring,
            lock_count: 0,
            acquisition_log_amplitude: libm::logf(a),
            tracker: AmplitudeTrackerState::default(),
            p_ref: Cf32::default(),
            p_ref_n: 0,
            p_ref_cusum: 0.0,
            p_ref_restarts: 0,
            residual_cusum: 0.0,
            c_ref: 0.0,
            c_ref_n: 0,
            noise_var: 0.0,
            noise_n: 0,
            model: config.new_model(),
            detector: ErrorDetectorState::default(),
            harmonic_correction: [Cf32::ONE; 4],
            response_amplitude_a: 0.0,
            transient_amplitude_a: 0.0,
            reference: (0.0, 0.0),
            ref_age: 0,
            readout: Readout::default(),
        };
        s.take_corrections(config);
        s.readout.amplitude_a = a;
        s.readout.amplitude_estimate_a = a;
        s.readout.amplitude_uncertainty_rel = f32::INFINITY;
        s
    }

    /// The corrections of `config` at its configured delay (a new configuration, or a
    /// restart).
    pub(super) fn take_corrections(&mut self, config: &SpinRotatorConfig) {
        self.detector = ErrorDetectorState {
            lag_compensation: config.lag_compensation,
        };
        self.harmonic_correction = config.harmonic_correction;
        self.response_amplitude_a = config.reference_amplitude_a;
        self.transient_amplitude_a = config.reference_amplitude_a;
        // The model for the configuration (its phase moments kept if the period and the
        // spread are the same), at the centre phase the state's periods run at.
        let phase_rad = self.model.centre_phase_rad();
        if self
            .model
            .is_for(config.samples_per_period(), config.model_spread_rel)
        {
            config.set_model_transient(&mut self.model);
        } else {
            self.model = config.new_model();
        }
        if (self.model.centre_phase_rad() - phase_rad).abs() > 1e-3 {
            self.model.set_centre_phase(phase_rad);
        }
    }

    /// Latest read-outs.
    pub fn readout(&self) -> &Readout {
        &self.readout
    }

    /// The statistics' model the last period was processed with (for the window read-out).
    pub fn model(&self) -> &SawtoothModel {
        &self.model
    }
}
