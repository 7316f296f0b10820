//! From the wire's [`BoardSettings`] to a running method: the defaults, the translation to
//! the controller's physical settings, and the validation of a whole set of settings that
//! must succeed before any of them is used.

use crate::hardware::Hardware;
use crate::method::Method;
use echolock_core::response::ResponseModel;
use echolock_core::{Averaging, ErrorDetectorKind, SettingError, SpinRotatorSettings};
use echolock_protocol::{AveragingKind, BoardSettings, DetectorKind, MethodKind, Refusal};

/// Telemetry frames per sample by default: one every 10 samples (100 frames/s at 1 kHz,
/// about 4 kB/s on the link).
pub const DEFAULT_TELEMETRY_EVERY_SAMPLES: u32 = 10;

/// Fewest samples between two telemetry frames the board accepts.
pub const MAX_TELEMETRY_EVERY_SAMPLES: u32 = 1_000_000;

/// [`BoardSettings`] for the controller's `settings`.
pub fn board_settings(settings: &SpinRotatorSettings) -> BoardSettings {
    let s = settings;
    let (averaging, tc) = match s.averaging {
        Averaging::Boxcar => (AveragingKind::Boxcar, 1.0),
        Averaging::Lowpass { time_constant_s } => (AveragingKind::Lowpass, time_constant_s),
    };
    let r = s.response.unwrap_or(ResponseModel::IDENTITY);
    BoardSettings {
        method: MethodKind::SpinRotator,
        sample_rate_hz: s.sample_rate_hz,
        sawtooth_frequency_hz: s.sawtooth_frequency_hz,
        averaging,
        lowpass_time_constant_s: tc,
        error_detector: match s.detector {
            ErrorDetectorKind::Paper => DetectorKind::Paper,
            ErrorDetectorKind::PhaseReferenced => DetectorKind::PhaseReferenced,
        },
        normalise_slope: s.normalise_slope,
        initial_amplitude_a: s.initial_amplitude_a,
        min_amplitude_a: s.min_amplitude_a,
        max_amplitude_a: s.max_amplitude_a,
        acquisition_bandwidth_hz: s.acquisition_bandwidth_hz,
        tracking_bandwidth_hz: s.tracking_bandwidth_hz,
        lock_tolerance: s.lock_tolerance,
        lock_periods: s.lock_periods,
        hold_threshold: s.hold_threshold,
        background_v: s.background,
        response: s.response.is_some(),
        response_tau_s: r.tau_s,
        response_f1_hz: r.f1_hz,
        response_f2_hz: r.f2_hz,
        correct_readout: s.correct_readout,
        wavelength_spread_rel: s.wavelength_spread_rel,
        ac_corner_hz: s.ac_corner_hz,
        response_reference_amplitude_a: s.response_reference_amplitude_a,
        response_fixed_delay_s: s.response_fixed_delay_s,
        coil_time_constant_s: s.coil_time_constant_s,
        amplitude_correction: s.amplitude_correction,
        telemetry_every_samples: DEFAULT_TELEMETRY_EVERY_SAMPLES,
    }
}

/// The built-in defaults: the controller's defaults (the paper's instrument), spin-rotator.
pub fn default_settings() -> BoardSettings {
    board_settings(&SpinRotatorSettings::default())
}

/// The spin-rotator's physical settings for `b` on `hw` (detector units: volts at the ADC;
/// the input limits are the ADC's rails).
pub fn spin_rotator_settings(b: &BoardSettings, hw: &Hardware) -> SpinRotatorSettings {
    SpinRotatorSettings {
        sample_rate_hz: b.sample_rate_hz,
        sawtooth_frequency_hz: b.sawtooth_frequency_hz,
        averaging: match b.averaging {
            AveragingKind::Boxcar => Averaging::Boxcar,
            AveragingKind::Lowpass => Averaging::Lowpass {
                time_constant_s: b.lowpass_time_constant_s,
            },
        },
        detector: match b.error_detector {
            DetectorKind::Paper => ErrorDetectorKind::Paper,
            DetectorKind::PhaseReferenced => ErrorDetectorKind::PhaseReferenced,
        },
        normalise_slope: b.normalise_slope,
        initial_amplitude_a: b.initial_amplitude_a,
        min_amplitude_a: b.min_amplitude_a,
        max_amplitude_a: b.max_amplitude_a,
        acquisition_bandwidth_hz: b.acquisition_bandwidth_hz,
        tracking_bandwidth_hz: b.tracking_bandwidth_hz,
        lock_tolerance: b.lock_tolerance,
        lock_periods: b.lock_periods,
        hold_threshold: b.hold_threshold,
        background: b.background_v,
        input_min: hw.adc.min_volts(),
        input_max: hw.adc.max_volts(),
        response: b.response.then_some(ResponseModel {
            tau_s: b.response_tau_s,
            f1_hz: b.response_f1_hz,
            f2_hz: b.response_f2_hz,
        }),
        correct_readout: b.correct_readout,
        response_reference_amplitude_a: b.response_reference_amplitude_a,
        response_fixed_delay_s: b.response_fixed_delay_s,
        wavelength_spread_rel: b.wavelength_spread_rel,
        ac_corner_hz: b.ac_corner_hz,
        coil_time_constant_s: b.coil_time_constant_s,
        amplitude_correction: b.amplitude_correction,
    }
}

/// A refusal from the controller's validation: the key is the board's name of the setting.
pub fn refusal(e: &SettingError) -> Refusal {
    let key = match e.setting {
        "background" => "background_v",
        "time_constant_s" => "lowpass_time_constant_s",
        "response.tau_s" => "response_tau_s",
        "response.f1_hz" => "response_f1_hz",
        "response.f2_hz" => "response_f2_hz",
        other => other,
    };
    let mut r = Refusal::formatted(key, format_args!("`{key}` = {}: {}", e.value, e.allowed));
    r.limit = e.limit;
    r
}

/// Settings that passed every check, with the method built from them: ready to install.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prepared {
    /// The settings.
    pub settings: BoardSettings,
    /// The method, in its initial state.
    pub method: Method,
}

/// Check the whole of `b` for `hw` and build its method. Nothing is changed anywhere; the
/// first setting at fault is named in the refusal, with the value and what is allowed.
pub fn prepare(b: &BoardSettings, hw: &Hardware) -> Result<Prepared, Refusal> {
    let n = b.telemetry_every_samples;
    if !(1..=MAX_TELEMETRY_EVERY_SAMPLES).contains(&n) {
        return Err(Refusal::formatted(
            "telemetry_every_samples",
            format_args!(
                "`telemetry_every_samples` = {n}: must be in [1, {MAX_TELEMETRY_EVERY_SAMPLES}] (samples)"
            ),
        ));
    }
    if !(b.sample_rate_hz <= hw.max_sample_rate_hz) {
        let mut r = Refusal::formatted(
            "sample_rate_hz",
            format_args!(
                "`sample_rate_hz` = {}: must be ≤ {} (Hz), the fastest rate the {} board's loop keeps",
                b.sample_rate_hz, hw.max_sample_rate_hz, hw.name
            ),
        );
        r.limit = Some(hw.max_sample_rate_hz);
        return Err(r);
    }
    // Settings the current choice does not use are checked all the same, so that switching
    // to them later cannot reveal a bad value, and a stored record is always sane.
    let tc = b.lowpass_time_constant_s;
    if !(tc.is_finite() && tc > 0.0) {
        return Err(Refusal::formatted(
            "lowpass_time_constant_s",
            format_args!("`lowpass_time_constant_s` = {tc}: must be > 0 (s)"),
        ));
    }
    let response = ResponseModel {
        tau_s: b.response_tau_s,
        f1_hz: b.response_f1_hz,
        f2_hz: b.response_f2_hz,
    };
    response.validate().map_err(|e| refusal(&e))?;
    let method = Method::build(b, hw)?;
    Ok(Prepared {
        settings: *b,
        method,
    })
}

/// Whether going from `old` to `new` changes how samples are taken or the state's meaning,
/// so that the method must restart from its initial state. Otherwise it keeps its state
/// (amplitude, lock, averages) and only its coefficients change.
pub fn needs_restart(old: &BoardSettings, new: &BoardSettings) -> bool {
    old.method != new.method
        || old.sample_rate_hz != new.sample_rate_hz
        || old.sawtooth_frequency_hz != new.sawtooth_frequency_hz
        || old.averaging != new.averaging
        || (new.averaging == AveragingKind::Lowpass
            && old.lowpass_time_constant_s != new.lowpass_time_constant_s)
        || old.ac_corner_hz != new.ac_corner_hz
        || old.coil_time_constant_s != new.coil_time_constant_s
        || old.amplitude_correction != new.amplitude_correction
        || old.min_amplitude_a != new.min_amplitude_a
        || old.max_amplitude_a != new.max_amplitude_a
}
