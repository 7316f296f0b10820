//! From a configuration to what a controller is told about the instrument it drives, as the
//! firmware would be: the converters, the apparatus response, and the spin-rotator's
//! settings (the `[controller]` section as it is) with its [`InstrumentSettings`].

use crate::config::{Config, ConfigError};
use echolock_core::coil::{CoilDac, DetectorAdc};
use echolock_core::four_point::{FourPointInstrument, FourPointSequencer};
use echolock_core::{
    InputGuard, InstrumentSettings, ResponseModel, ResponseSource, SettingError, SpinRotator,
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

/// A refusal from the spin-rotator, under the configuration key its value comes from: the
/// `[controller]` section for the controller's own settings, the instrument's sections for
/// what the configuration tells it about the instrument.
pub fn spin_rotator_setting_error(e: SettingError) -> ConfigError {
    let key = match e.setting {
        "sample_rate_hz" => "run.sample_rate_hz".to_string(),
        "background_v" => "detector.background_a".to_string(),
        "wavelength_spread_rel" => "beam.wavelength_spread_rel".to_string(),
        "ac_corner_hz" => "coil_driver.ac_corner_hz".to_string(),
        "coil_time_constant_s" => "phase_coil.time_constant_s".to_string(),
        "input_max" => "detector.adc_full_scale_v".to_string(),
        "dac_bits" | "dac_full_scale_v" | "amps_per_volt" => format!("coil_driver.{}", e.setting),
        "adc_bits" | "adc_full_scale_v" => format!("detector.{}", e.setting),
        s if s.starts_with("response_") => "controller.response".to_string(),
        s => format!("controller.{s}"),
    };
    let mut allowed = e.allowed.to_string();
    if let Some(l) = e.limit {
        allowed.push_str(&format!(" (limit {l})"));
    }
    ConfigError::new(&key, e.value, allowed)
}

/// The spin-rotator the configuration describes, in its initial state.
pub fn spin_rotator(
    config: &Config,
    response: Option<ResponseModel>,
) -> Result<SpinRotator, ConfigError> {
    let (settings, instrument, guard) =
        spin_rotator_settings(config, response).map_err(|e| user_key_error(config, e))?;
    SpinRotator::new(&settings, &instrument, guard).map_err(|e| user_key_error(config, e))
}

/// [`spin_rotator_setting_error`], with a value derived from several keys reported under
/// the key the user set and its value: the reference amplitude a0 = π/Ω0 comes from the
/// phase coil's field integral (and the beam energy).
pub fn user_key_error(config: &Config, e: SettingError) -> ConfigError {
    if e.setting == "response_reference_amplitude_a" {
        return ConfigError::new(
            "phase_coil.field_integral_t_m_per_a",
            config.phase_coil.field_integral_t_m_per_a,
            format!(
                "gives the perfect amplitude a0 = π/Ω0 = {} A at `[beam] energy_mev` = {}, which must be finite and > 0; the paper's coil has 1.5e-5 T·m/A",
                e.value, config.beam.energy_mev
            ),
        );
    }
    spin_rotator_setting_error(e)
}

/// The rules between a configuration's sections, which each section's own check cannot see:
/// the spin-rotator is built as a run builds it, so that its refusals come before a run
/// starts, and its sawtooth must fit the DAC and the driver. (The four-point sequencer's
/// rules need the calibration's Ω_p and σ_p: a four-point run checks them with the nominal
/// values before its calibration scan.)
pub fn check(config: &Config) -> Result<(), ConfigError> {
    spin_rotator(config, None)?;
    let c = &config.controller;
    let d = &config.coil_driver;
    let dac_max = (0.5 * d.dac_full_scale_v * d.amps_per_volt.abs()).min(d.current_limit_a);
    if wide(c.max_amplitude_a) > dac_max {
        return Err(ConfigError::new(
            "controller.max_amplitude_a",
            c.max_amplitude_a,
            format!("must be ≤ {dac_max} A (what the DAC and the driver's current limit allow)"),
        ));
    }
    Ok(())
}

/// A refusal from the four-point sequencer, under the configuration key it comes from.
pub fn four_point_setting_error(e: SettingError) -> ConfigError {
    let key = match e.setting {
        "points" | "base_current_a" | "settle_s" | "dwell_s" => format!("four_point.{}", e.setting),
        "ac_corner_hz" => "coil_driver.ac_corner_hz".into(),
        "max_command_a" => "coil_driver.current_limit_a".into(),
        "omega_rad_per_a" | "envelope_width_a" => "calibration.points".into(),
        other => format!("four_point.{other}"),
    };
    let mut allowed = e.allowed.to_string();
    if let Some(l) = e.limit {
        allowed.push_str(&format!(" (limit {l})"));
    }
    if e.setting == "base_current_a" && e.allowed.contains("AC-coupled") {
        allowed.push_str(
            "; omit `[four_point] base_current_a` for a centred set, or make the driver DC-coupled with `[coil_driver] ac_corner_hz = 0`",
        );
    }
    ConfigError::new(&key, e.value, allowed)
}

/// What the sequencer is told about the instrument, for the phase coil's Ω_p and σ_p.
fn sequencer_instrument(
    config: &Config,
    omega_p: f64,
    sigma_p: f64,
) -> Result<(FourPointInstrument, InputGuard), ConfigError> {
    let (dac, adc) = converters(config).map_err(four_point_setting_error)?;
    let max_command = dac
        .max_current_a()
        .min(config.coil_driver.current_limit_a as f32);
    let instrument = FourPointInstrument {
        sample_rate_hz: config.run.sample_rate_hz as f32,
        omega_rad_per_a: omega_p as f32,
        envelope_width_a: sigma_p as f32,
        response: Some(configured_response(config)),
        background_v: (config.detector.background_a * config.detector.electrometer_v_per_a) as f32,
        ac_corner_hz: if config.controller.ac_compensation {
            config.coil_driver.ac_corner_hz as f32
        } else {
            0.0
        },
        max_command_a: max_command,
    };
    Ok((instrument, input_guard(&adc)))
}

/// The four-point sequencer for the configuration and the phase coil's Ω_p and σ_p.
pub fn four_point_sequencer(
    config: &Config,
    omega_p: f64,
    sigma_p: f64,
) -> Result<FourPointSequencer, ConfigError> {
    let (instrument, guard) = sequencer_instrument(config, omega_p, sigma_p)?;
    FourPointSequencer::new(&config.four_point, &instrument, guard)
        .map_err(four_point_setting_error)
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
