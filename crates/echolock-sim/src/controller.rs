//! From a configuration to the controller's settings and converters: what the firmware would
//! be told about the instrument it drives.

use crate::config::{AveragingKind, Config, DetectorKind, ResponseSource};
use echolock_core::coil::{CoilDac, DetectorAdc};
use echolock_core::response::ResponseModel;
use echolock_core::{Averaging, ErrorDetectorKind, SettingError, SpinRotatorSettings};
use echolock_physics::speed_m_per_s_from_energy_mev;

/// The apparatus response, from the commanded coil current to the detector, that the
/// configuration describes at its initial beam energy: time of flight over
/// `instrument.flight_path_m`, `detector.extra_delay_s`, the coil's L/R time constant
/// (a first-order lag of corner 1/(2π L/R) ≫ f acts as a delay of L/R), and the detector
/// poles.
pub fn configured_response(config: &Config) -> ResponseModel {
    let v = speed_m_per_s_from_energy_mev(config.beam.energy_mev);
    ResponseModel {
        tau_s: (config.instrument.flight_path_m / v
            + config.detector.extra_delay_s
            + config.phase_coil.time_constant_s) as f32,
        f1_hz: config.detector.f1_hz as f32,
        f2_hz: config.detector.f2_hz as f32,
    }
}

/// The DAC and ADC converters of the configuration (as the controller uses them).
pub fn converters(config: &Config) -> Result<(CoilDac, DetectorAdc), SettingError> {
    let d = &config.coil_driver;
    let dac = CoilDac::new(
        d.dac_bits,
        d.dac_full_scale_v as f32,
        d.amps_per_volt as f32,
    )?;
    let adc = DetectorAdc::new(
        config.detector.adc_bits,
        config.detector.adc_full_scale_v as f32,
    )?;
    Ok((dac, adc))
}

/// Spin-rotator settings for the configuration, in ADC volts. `response` overrides the
/// configuration's `[controller] response` (e.g. a measured response from a fit).
pub fn spin_rotator_settings(
    config: &Config,
    response: Option<ResponseModel>,
) -> Result<SpinRotatorSettings, SettingError> {
    let c = &config.controller;
    let (_, adc) = converters(config)?;
    let response = match (response, c.response) {
        (Some(r), _) => Some(r),
        (None, ResponseSource::Configured) => Some(configured_response(config)),
        (None, ResponseSource::None) => None,
    };
    // The delay that does not scale with the time of flight: electronics and the coil.
    let fixed_delay_s = match (response, c.response) {
        (Some(r), ResponseSource::Configured) => {
            ((config.detector.extra_delay_s + config.phase_coil.time_constant_s) as f32)
                .min(r.tau_s)
        }
        _ => 0.0,
    };
    let a0 =
        echolock_physics::perfect_amplitude_a(echolock_physics::precession_constant_rad_per_a(
            config.phase_coil.field_integral_t_m_per_a,
            config.beam.energy_mev,
        ));
    Ok(SpinRotatorSettings {
        sample_rate_hz: config.run.sample_rate_hz as f32,
        sawtooth_frequency_hz: c.sawtooth_frequency_hz as f32,
        averaging: match c.averaging {
            AveragingKind::Boxcar => Averaging::Boxcar,
            AveragingKind::Lowpass => Averaging::Lowpass {
                time_constant_s: c.lowpass_time_constant_s as f32,
            },
        },
        detector: match c.error_detector {
            DetectorKind::Paper => ErrorDetectorKind::Paper,
            DetectorKind::PhaseReferenced => ErrorDetectorKind::PhaseReferenced,
        },
        normalise_slope: c.normalise_slope,
        initial_amplitude_a: c.initial_amplitude_a as f32,
        min_amplitude_a: c.min_amplitude_a as f32,
        max_amplitude_a: c.max_amplitude_a as f32,
        acquisition_bandwidth_hz: c.acquisition_bandwidth_hz as f32,
        tracking_bandwidth_hz: c.tracking_bandwidth_hz as f32,
        lock_tolerance: c.lock_tolerance as f32,
        lock_periods: c.lock_periods,
        hold_threshold: c.hold_threshold as f32,
        background: (config.detector.background_a * config.detector.electrometer_v_per_a) as f32,
        input_min: adc.min_volts(),
        input_max: adc.max_volts(),
        response,
        correct_readout: c.correct_readout,
        response_reference_amplitude_a: if c.follow_time_of_flight && response.is_some() {
            a0.abs() as f32
        } else {
            0.0
        },
        response_fixed_delay_s: if c.follow_time_of_flight {
            fixed_delay_s
        } else {
            0.0
        },
        wavelength_spread_rel: if c.envelope_correction {
            config.beam.wavelength_spread_rel as f32
        } else {
            0.0
        },
        ac_corner_hz: if c.ac_compensation {
            config.coil_driver.ac_corner_hz as f32
        } else {
            0.0
        },
        coil_time_constant_s: if c.coil_lag_compensation {
            config.phase_coil.time_constant_s as f32
        } else {
            0.0
        },
        amplitude_correction: c.amplitude_correction,
    })
}
