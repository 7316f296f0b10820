//! From a configuration to what a controller is told about the instrument it drives, as the
//! firmware would be: the converters, the apparatus response, and the spin-rotator's
//! settings (the `[controller]` section as it is) with its [`InstrumentSettings`].

use crate::config::Config;
use echolock_core::coil::{CoilDac, DetectorAdc};
use echolock_core::{
    InputGuard, InstrumentSettings, ResponseModel, ResponseSource, SettingError,
    SpinRotatorSettings,
};
use echolock_physics::{ApparatusResponse, speed_m_per_s_from_energy_mev};

/// A controller setting (`f32`, as the controller holds it) for the host's `f64`
/// arithmetic: the number its shortest decimal form reads as, which is the value written in
/// the configuration file (for the up to seven significant digits an `f32` keeps), not the
/// `f32`'s binary value widened (`0.05f32 as f64` is 0.05000000074505806).
pub fn wide(x: f32) -> f64 {
    format!("{x:?}").parse().unwrap_or(x as f64)
}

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

/// The controller's response model (τ, f1, f2) from a measured response (a response file's),
/// checked as the controller checks its settings.
pub fn measured_response(r: &ApparatusResponse) -> Result<ResponseModel, SettingError> {
    let model = ResponseModel {
        tau_s: r.tau_s as f32,
        f1_hz: r.f1_hz as f32,
        f2_hz: r.f2_hz as f32,
    };
    model.validate()?;
    Ok(model)
}

/// The detector's valid input range: the ADC's rails (V).
pub fn input_guard(adc: &DetectorAdc) -> InputGuard {
    InputGuard {
        min: adc.min_volts(),
        max: adc.max_volts(),
    }
}

/// The spin-rotator for the configuration: its settings (`[controller]`), what it is told
/// about the instrument (in ADC volts) and the ADC's valid range. `response` overrides the
/// configured apparatus response (a measured one, from a response file); it implies
/// `response = configured`.
pub fn spin_rotator_settings(
    config: &Config,
    response: Option<ResponseModel>,
) -> Result<(SpinRotatorSettings, InstrumentSettings, InputGuard), SettingError> {
    let (_, adc) = converters(config)?;
    let mut settings = config.controller;
    let configured = settings.response == ResponseSource::Configured;
    if response.is_some() {
        settings.response = ResponseSource::Configured;
    }
    let model = response.unwrap_or_else(|| configured_response(config));
    // The delay that does not scale with the time of flight: electronics and the coil. A
    // measured response with the configured one switched off is taken as it is.
    let fixed_delay_s = if configured {
        ((config.detector.extra_delay_s + config.phase_coil.time_constant_s) as f32)
            .min(model.tau_s)
    } else {
        0.0
    };
    let a0 =
        echolock_physics::perfect_amplitude_a(echolock_physics::precession_constant_rad_per_a(
            config.phase_coil.field_integral_t_m_per_a,
            config.beam.energy_mev,
        ));
    let instrument = InstrumentSettings {
        sample_rate_hz: config.run.sample_rate_hz as f32,
        background_v: (config.detector.background_a * config.detector.electrometer_v_per_a) as f32,
        response_tau_s: model.tau_s,
        response_f1_hz: model.f1_hz,
        response_f2_hz: model.f2_hz,
        response_reference_amplitude_a: a0.abs() as f32,
        response_fixed_delay_s: fixed_delay_s,
        wavelength_spread_rel: config.beam.wavelength_spread_rel as f32,
        ac_corner_hz: config.coil_driver.ac_corner_hz as f32,
        coil_time_constant_s: config.phase_coil.time_constant_s as f32,
    };
    Ok((settings, instrument, input_guard(&adc)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_widen_to_the_number_written() {
        assert_eq!(wide(0.05), 0.05);
        assert_eq!(wide(5.0), 5.0);
        assert_eq!(wide(-1.0), -1.0);
        assert_eq!(wide(6.328e-3), 6.328e-3);
        assert!(wide(f32::NAN).is_nan());
        assert_eq!(wide(f32::INFINITY), f64::INFINITY);
    }
}
