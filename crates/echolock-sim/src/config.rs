//! The configuration of the simulated instrument: the beam, the sample, the beam line, the
//! phase coil, the solenoids, the coil driver, the detector and the noise, and how it is
//! sampled. Each section is a section of the run configuration's TOML files (the runs crate
//! puts them together with the controller's and the run's own); every field carries its
//! unit in its name and has a documented default, the paper's instrument (PHYSICS.md §2);
//! [`InstrumentConfig::cambridge_2021`] is the 2021 Cambridge machine. Unknown keys are
//! errors (`deny_unknown_fields`), and [`InstrumentConfig::validate`] checks every range,
//! naming the key (`beam.energy_mev`), the value and what is allowed.

use serde::{Deserialize, Serialize};

/// A refused configuration value.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigError {
    /// Dotted key, e.g. `beam.energy_mev`.
    pub key: String,
    /// The offending value as written.
    pub value: String,
    /// What is allowed.
    pub allowed: String,
}

impl ConfigError {
    /// A refusal of `key = value`.
    pub fn new(key: &str, value: impl ToString, allowed: impl ToString) -> Self {
        ConfigError {
            key: key.to_string(),
            value: value.to_string(),
            allowed: allowed.to_string(),
        }
    }

    /// The key in the file's own notation: `[beam] energy_mev`.
    pub fn toml_key(&self) -> String {
        match self.key.rsplit_once('.') {
            Some((section, field)) => format!("[{section}] {field}"),
            None => self.key.clone(),
        }
    }
}

impl ConfigError {
    /// A controller setting refused by `echolock-core`, under the configuration section
    /// `section` (e.g. `controller`); a computed limit is included in the explanation.
    pub fn from_setting(section: &str, e: echolock_core::SettingError) -> Self {
        let allowed = match e.limit {
            Some(l) => format!("{} (limit {l})", e.allowed),
            None => e.allowed.to_string(),
        };
        ConfigError::new(&format!("{section}.{}", e.setting), e.value, allowed)
    }
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.key.is_empty() {
            // A run stopped by what the settings did together ([`ConfigError::run_stopped`]).
            return f.write_str(&compact_numbers(&self.allowed));
        }
        write!(
            f,
            "`{}` = {}: {}",
            self.toml_key(),
            compact(&self.value),
            compact_numbers(&self.allowed)
        )
    }
}

impl ConfigError {
    /// A run stopped because the settings together took the model out of the range where it
    /// stays finite (no single key to name): `message` says what became non-finite, where.
    pub fn run_stopped(message: impl ToString) -> Self {
        ConfigError {
            key: String::new(),
            value: String::new(),
            allowed: message.to_string(),
        }
    }
}

/// A number as a message shows it (`1e300`, not 300 digits): for values computed from the
/// settings that an explanation quotes.
pub fn show(v: f64) -> String {
    compact(&v.to_string())
}

/// An explanation with every number longer than 20 characters (a value computed from
/// extreme settings, printed in full) in scientific notation.
fn compact_numbers(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut run = String::new();
    let flush = |run: &mut String, out: &mut String| {
        // A sentence's full stop (or a dash) after the number is not part of it.
        let body = run.trim_end_matches(['.', '-', 'e']);
        match body.parse::<f64>() {
            Ok(v) if body.len() > 20 => {
                out.push_str(&compact(&v.to_string()));
                out.push_str(&run[body.len()..]);
            }
            _ => out.push_str(run),
        }
        run.clear();
    };
    for c in text.chars() {
        if c.is_ascii_digit() || c == '.' || c == '-' || (c == 'e' && !run.is_empty()) {
            run.push(c);
        } else {
            flush(&mut run, &mut out);
            out.push(c);
        }
    }
    flush(&mut run, &mut out);
    out
}

/// A value as a message shows it: as written for ordinary magnitudes, in scientific
/// notation for very small or large ones (`1e-300`, not 300 zeros).
fn compact(text: &str) -> String {
    match text.parse::<f64>() {
        Ok(v) if v != 0.0 && v.is_finite() && !(1e-4..1e15).contains(&v.abs()) => {
            format!("{v:e}")
        }
        _ => text.to_string(),
    }
}

impl std::error::Error for ConfigError {}

/// `[beam]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BeamConfig {
    /// Mean beam energy E0 at t = 0 (meV). Default 8 (37.1 K nozzle).
    pub energy_mev: f64,
    /// Maximum beam polarisation (polariser, analyser, transmission). Default 0.6.
    pub polarisation: f64,
    /// Relative wavelength spread σλ/λ0 of a Gaussian distribution. Default 0.0105.
    pub wavelength_spread_rel: f64,
    /// Optional tabulated distribution: relative wavelengths λ/λ0 (strictly increasing).
    /// When given (with `wavelength_table_density`), it replaces the Gaussian.
    pub wavelength_table_rel: Vec<f64>,
    /// Densities at `wavelength_table_rel` (≥ 0, any normalisation).
    pub wavelength_table_density: Vec<f64>,
    /// Spin-averaged detector current of the beam, C − background (A). Default 1e-9
    /// (the paper's 1 nA range).
    pub detector_current_a: f64,
    /// Beam-energy schedule.
    pub schedule: ScheduleConfig,
}

impl Default for BeamConfig {
    fn default() -> Self {
        BeamConfig {
            energy_mev: 8.0,
            polarisation: 0.6,
            wavelength_spread_rel: 0.0105,
            wavelength_table_rel: Vec::new(),
            wavelength_table_density: Vec::new(),
            detector_current_a: 1.0e-9,
            schedule: ScheduleConfig::default(),
        }
    }
}

/// Kind of beam-energy schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScheduleKind {
    /// Constant energy `beam.energy_mev`.
    Constant,
    /// Nozzle temperature ramp from `beam.energy_mev` to `nozzle_end_k`.
    NozzleRamp,
    /// Piecewise-linear table `times_s`, `energies_mev`.
    Table,
}

/// Shape of a nozzle ramp.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RampShape {
    /// Constant rate between start and end.
    Linear,
    /// Raised cosine: the rate rises and falls smoothly (a nozzle heater's thermal lag).
    Smooth,
}

/// `[beam.schedule]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    /// `constant` (default), `nozzle-ramp` or `table`.
    pub kind: ScheduleKind,
    /// Ramp start (s). Default 150 (the paper's `fig:changepol`).
    pub start_s: f64,
    /// Ramp duration (s). Default 150.
    pub duration_s: f64,
    /// Nozzle temperature at the end of the ramp (K). Default 44.1 (9.5 meV).
    pub nozzle_end_k: f64,
    /// Ramp shape. Default `smooth`.
    pub shape: RampShape,
    /// Table: times (s), strictly increasing.
    pub times_s: Vec<f64>,
    /// Table: energies (meV) at `times_s`; held constant outside the table.
    pub energies_mev: Vec<f64>,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig {
            kind: ScheduleKind::Constant,
            start_s: 150.0,
            duration_s: 150.0,
            nozzle_end_k: 44.1,
            shape: RampShape::Smooth,
            times_s: Vec::new(),
            energies_mev: Vec::new(),
        }
    }
}

/// Sample model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SampleModel {
    /// Fixed |S| = `polarisation`.
    Static,
    /// `|S| = polarisation · exp(−spin_echo_time_ps / lifetime_ps)`.
    QuasiElastic,
}

/// `[sample]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SampleConfig {
    /// `static` (default) or `quasi-elastic`.
    pub model: SampleModel,
    /// |sample factor| in [0, 1] (elastic amplitude for `quasi-elastic`). Default 0.597, so
    /// the measured |P| = 0.6 × 0.597 = 0.3582 (the paper's value).
    pub polarisation: f64,
    /// Phase of the sample factor (rad). Default 0.4.
    pub phase_rad: f64,
    /// Spin-echo time t_SE (ps) for `quasi-elastic`. Default 0.
    pub spin_echo_time_ps: f64,
    /// Relaxation time τ (ps) for `quasi-elastic`. Default 100.
    pub lifetime_ps: f64,
    /// Optional: the polarisation vanishes from this time (s)…
    pub vanish_start_s: Option<f64>,
    /// …for this long (s) (a hold scenario).
    pub vanish_duration_s: Option<f64>,
}

impl Default for SampleConfig {
    fn default() -> Self {
        SampleConfig {
            model: SampleModel::Static,
            polarisation: 0.597,
            phase_rad: 0.4,
            spin_echo_time_ps: 0.0,
            lifetime_ps: 100.0,
            vanish_start_s: None,
            vanish_duration_s: None,
        }
    }
}

/// `[instrument]`: the beam line's geometry and alignment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GeometryConfig {
    /// Fixed spin phase of the instrument (misalignment, stray fields), added to the sample's
    /// phase (rad). Default 0.
    pub phase_offset_rad: f64,
    /// Flight path from the phase coil to the detector (m). Default 4.7.
    pub flight_path_m: f64,
}

impl Default for GeometryConfig {
    fn default() -> Self {
        GeometryConfig {
            phase_offset_rad: 0.0,
            flight_path_m: 4.7,
        }
    }
}

/// `[phase_coil]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhaseCoilConfig {
    /// Field integral per amp B_p (T·m/A). Default 1.5e-5 (Ω0 = 4.273 rad/A at 8 meV).
    pub field_integral_t_m_per_a: f64,
    /// Time constant of the coil current's response to a step of the command (s): the L/R of
    /// the coil as the current amplifier drives it; 0 for an ideal coil. Default 2e-5 (a
    /// current-feedback amplifier). At the flyback it sets the width of the "blip" (the spin
    /// turning back through a whole rotation); longer ones bias the locked amplitude by
    /// a phase-dependent amount (≈ ±0.5 % at 1e-4 s, ±0.09 % at 2e-5 s, for 1 kHz sampling).
    pub time_constant_s: f64,
}

impl Default for PhaseCoilConfig {
    fn default() -> Self {
        PhaseCoilConfig {
            field_integral_t_m_per_a: 1.5e-5,
            time_constant_s: 2.0e-5,
        }
    }
}

/// `[solenoids]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolenoidsConfig {
    /// Incoming solenoid field integral per amp (T·m/A). Default 7.26e-3 (Cambridge).
    pub incoming_field_integral_t_m_per_a: f64,
    /// Outgoing solenoid field integral per amp (T·m/A). Default 7.26e-3.
    pub outgoing_field_integral_t_m_per_a: f64,
    /// Incoming solenoid current (A). Default 0.
    pub incoming_current_a: f64,
    /// Outgoing solenoid current (A), precessing the other way. Default 0.
    pub outgoing_current_a: f64,
}

impl Default for SolenoidsConfig {
    fn default() -> Self {
        SolenoidsConfig {
            incoming_field_integral_t_m_per_a: 7.26e-3,
            outgoing_field_integral_t_m_per_a: 7.26e-3,
            incoming_current_a: 0.0,
            outgoing_current_a: 0.0,
        }
    }
}

/// `[coil_driver]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoilDriverConfig {
    /// DAC resolution (bits). Default 12 (MCP4725).
    pub dac_bits: u32,
    /// DAC full scale (V). Default 5.
    pub dac_full_scale_v: f64,
    /// Current amplifier transconductance (A/V). Default 0.428.
    pub amps_per_volt: f64,
    /// Corner of the AC coupling (Hz); 0 for DC coupling. Default 0.1.
    pub ac_corner_hz: f64,
    /// Output current limit (A). Default 1.
    pub current_limit_a: f64,
}

impl Default for CoilDriverConfig {
    fn default() -> Self {
        CoilDriverConfig {
            dac_bits: 12,
            dac_full_scale_v: 5.0,
            amps_per_volt: 0.428,
            ac_corner_hz: 0.1,
            current_limit_a: 1.0,
        }
    }
}

/// `[detector]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// First detector pole (Hz); `inf` for none. Default 14.61 (Table I).
    pub f1_hz: f64,
    /// Second detector pole (Hz); `inf` for none. Default 84.6 (Table I).
    pub f2_hz: f64,
    /// Delay beyond the time of flight (electronics) (s). Default 0.
    pub extra_delay_s: f64,
    /// Detector background current (A). Default 6e-13 (Cambridge data).
    pub background_a: f64,
    /// Electrometer gain (V/A). Default 2.4e9.
    pub electrometer_v_per_a: f64,
    /// ADC resolution (bits). Default 10.
    pub adc_bits: u32,
    /// ADC full scale (V). Default 5.
    pub adc_full_scale_v: f64,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig {
            f1_hz: 14.61,
            f2_hz: 84.6,
            extra_delay_s: 0.0,
            background_a: 6.0e-13,
            electrometer_v_per_a: 2.4e9,
            adc_bits: 10,
            adc_full_scale_v: 5.0,
        }
    }
}

/// `[noise]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Master switch. Default true.
    pub enabled: bool,
    /// Effective count rate at the mean detector signal C (s⁻¹): counting (Poisson) noise,
    /// so that a 1-s average of C has relative spread `1/√rate`. 0 disables it.
    /// Default 3.6e5 (the Cambridge data: 0.17 % of C per 1-s reading).
    pub count_rate_per_s: f64,
    /// White electronic noise density at the electrometer input (A/√Hz). Default 1e-13.
    pub electronic_noise_a_per_rt_hz: f64,
    /// Relative rms of the slow beam-intensity drift. Default 0.002.
    pub intensity_drift_rel: f64,
    /// Correlation time of the intensity drift (s). Default 60.
    pub intensity_drift_time_s: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig {
            enabled: true,
            count_rate_per_s: 3.6e5,
            electronic_noise_a_per_rt_hz: 1.0e-13,
            intensity_drift_rel: 0.002,
            intensity_drift_time_s: 60.0,
        }
    }
}

/// The whole simulated instrument, and how it is sampled.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct InstrumentConfig {
    /// How the instrument is driven and read.
    pub sampling: Sampling,
    /// `[beam]`
    pub beam: BeamConfig,
    /// `[sample]`
    pub sample: SampleConfig,
    /// `[instrument]`
    pub geometry: GeometryConfig,
    /// `[phase_coil]`
    pub phase_coil: PhaseCoilConfig,
    /// `[solenoids]`
    pub solenoids: SolenoidsConfig,
    /// `[coil_driver]`
    pub coil_driver: CoilDriverConfig,
    /// `[detector]`
    pub detector: DetectorConfig,
    /// `[noise]`
    pub noise: NoiseConfig,
}

/// How the instrument is sampled (keys of the `[run]` section).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sampling {
    /// Rate at which the instrument is driven and read, the controller's sample rate (Hz).
    /// Default 1000.
    pub sample_rate_hz: f64,
    /// Physics sub-steps per sample (resolves the coil's L/R transient and the flyback blip
    /// inside a sample interval). Default 1.
    pub substeps: u32,
    /// Seed of every random number of the instrument. Default 1.
    pub seed: u64,
}

impl Default for Sampling {
    fn default() -> Self {
        Sampling {
            sample_rate_hz: 1000.0,
            substeps: 1,
            seed: 1,
        }
    }
}

impl InstrumentConfig {
    /// The 2021 Cambridge machine as its data show it: phase coil Ω_p = 1.557 rad/A,
    /// solenoid Ω_in ≈ 2064.7 rad/A, C ≈ 1.75e-10 A.
    pub fn cambridge_2021() -> InstrumentConfig {
        let mut c = InstrumentConfig::default();
        // beam_2021-06-23T10-22-19: E0 = 8.025 meV; field-integral ratio 1326 ⇒ the phase coil
        // has B_p = 7.26e-3 / 1326 T·m/A, Ω_p ≈ 1.557 rad/A, a0 = π/Ω_p ≈ 2.02 A.
        c.beam.energy_mev = 8.025;
        c.beam.wavelength_spread_rel = 0.0113;
        c.beam.detector_current_a = 1.75e-10;
        c.sample.polarisation = 0.53;
        c.sample.phase_rad = 0.0;
        c.phase_coil.field_integral_t_m_per_a = 7.26e-3 / 1326.0;
        c.phase_coil.time_constant_s = 2.0e-4;
        // A Raspberry Pi Pico driver: 16-bit external DAC, ±5 A amplifier, 12-bit 3.3 V ADC.
        c.coil_driver.dac_bits = 16;
        c.coil_driver.amps_per_volt = 2.0;
        c.coil_driver.current_limit_a = 5.0;
        c.detector.electrometer_v_per_a = 1.0e10;
        c.detector.adc_bits = 12;
        c.detector.adc_full_scale_v = 3.3;
        c
    }

    /// Check every value; the first problem is reported with its key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.sampling;
        positive("run.sample_rate_hz", r.sample_rate_hz, "Hz")?;
        if r.sample_rate_hz > 1.0e7 {
            return Err(ConfigError::new(
                "run.sample_rate_hz",
                r.sample_rate_hz,
                "must be ≤ 1e7 Hz",
            ));
        }
        int_range("run.substeps", r.substeps, 1, 1000)?;

        let b = &self.beam;
        energy("beam.energy_mev", b.energy_mev)?;
        unit_interval("beam.polarisation", b.polarisation)?;
        range(
            "beam.wavelength_spread_rel",
            b.wavelength_spread_rel,
            0.0,
            0.5,
            "must be in [0, 0.5]",
        )?;
        if b.wavelength_table_rel.len() != b.wavelength_table_density.len() {
            return Err(ConfigError::new(
                "beam.wavelength_table_density",
                format!("{} values", b.wavelength_table_density.len()),
                format!(
                    "must have as many values as beam.wavelength_table_rel ({})",
                    b.wavelength_table_rel.len()
                ),
            ));
        }
        for &x in &b.wavelength_table_rel {
            // λ/λ0: a wavelength is positive, and a table reaching 10 λ0 is far outside any
            // beam (the model's phases scale with it).
            if !(x.is_finite() && x > 0.0 && x <= 10.0) {
                return Err(ConfigError::new(
                    "beam.wavelength_table_rel",
                    x,
                    "every relative wavelength λ/λ0 must be in (0, 10]",
                ));
            }
        }
        if !b.wavelength_table_rel.is_empty() {
            echolock_physics::distribution::Tabulated::new(
                b.wavelength_table_rel.clone(),
                b.wavelength_table_density.clone(),
            )
            .map_err(|e| ConfigError::new("beam.wavelength_table_rel", "[…]", e))?;
        }
        range(
            "beam.detector_current_a",
            b.detector_current_a,
            1e-18,
            1e-3,
            "must be in [1e-18, 1e-3] A (the paper's beam gives 1e-9 A)",
        )?;

        let s = &b.schedule;
        match s.kind {
            ScheduleKind::Constant => {}
            ScheduleKind::NozzleRamp => {
                non_negative("beam.schedule.start_s", s.start_s, "s")?;
                positive("beam.schedule.duration_s", s.duration_s, "s")?;
                positive("beam.schedule.nozzle_end_k", s.nozzle_end_k, "K")?;
                energy(
                    "beam.schedule.nozzle_end_k",
                    echolock_physics::energy_mev_from_nozzle_k(s.nozzle_end_k),
                )
                .map_err(|_| {
                    ConfigError::new(
                        "beam.schedule.nozzle_end_k",
                        s.nozzle_end_k,
                        "must give an energy in [0.5, 200] meV (2.3 … 928 K)",
                    )
                })?;
            }
            ScheduleKind::Table => {
                if s.times_s.len() < 2 || s.times_s.len() != s.energies_mev.len() {
                    return Err(ConfigError::new(
                        "beam.schedule.energies_mev",
                        format!(
                            "{} values for {} times",
                            s.energies_mev.len(),
                            s.times_s.len()
                        ),
                        "needs at least 2 times and one energy per time",
                    ));
                }
                for w in s.times_s.windows(2) {
                    if !(w[1] > w[0]) || !w[0].is_finite() || !w[1].is_finite() {
                        return Err(ConfigError::new(
                            "beam.schedule.times_s",
                            w[1],
                            "must be finite and strictly increasing",
                        ));
                    }
                }
                for &e in &s.energies_mev {
                    energy("beam.schedule.energies_mev", e)?;
                }
            }
        }

        let sa = &self.sample;
        unit_interval("sample.polarisation", sa.polarisation)?;
        phase("sample.phase_rad", sa.phase_rad)?;
        if sa.model == SampleModel::QuasiElastic {
            non_negative("sample.spin_echo_time_ps", sa.spin_echo_time_ps, "ps")?;
            positive("sample.lifetime_ps", sa.lifetime_ps, "ps")?;
        }
        match (sa.vanish_start_s, sa.vanish_duration_s) {
            (None, None) => {}
            (Some(t), Some(d)) => {
                non_negative("sample.vanish_start_s", t, "s")?;
                positive("sample.vanish_duration_s", d, "s")?;
            }
            (Some(_), None) => {
                return Err(ConfigError::new(
                    "sample.vanish_duration_s",
                    "(missing)",
                    "must be given together with sample.vanish_start_s",
                ));
            }
            (None, Some(_)) => {
                return Err(ConfigError::new(
                    "sample.vanish_start_s",
                    "(missing)",
                    "must be given together with sample.vanish_duration_s",
                ));
            }
        }

        phase(
            "instrument.phase_offset_rad",
            self.geometry.phase_offset_rad,
        )?;
        range(
            "instrument.flight_path_m",
            self.geometry.flight_path_m,
            0.0,
            100.0,
            "must be in [0, 100] m",
        )?;

        let pc = &self.phase_coil;
        // Positive: a negative one flips δ (and the lock detector with it); a coil wired the
        // other way round is a sign of the current, not of the field integral.
        let b = pc.field_integral_t_m_per_a;
        if !(b.is_finite() && b > 0.0) {
            return Err(ConfigError::new(
                "phase_coil.field_integral_t_m_per_a",
                b,
                "must be > 0 (T·m/A); a coil wired the other way round is a sign of its current (`[coil_driver] amps_per_volt`), not of the field integral",
            ));
        }
        if b > 0.1 {
            return Err(ConfigError::new(
                "phase_coil.field_integral_t_m_per_a",
                b,
                "must be ≤ 0.1 T·m/A (the paper's phase coil has 1.5e-5, the spin-echo solenoids 7.26e-3; more turns the spin thousands of times per mA)",
            ));
        }
        range(
            "phase_coil.time_constant_s",
            pc.time_constant_s,
            0.0,
            0.1,
            "must be in [0, 0.1] s",
        )?;

        let so = &self.solenoids;
        for (key, v) in [
            (
                "solenoids.incoming_field_integral_t_m_per_a",
                so.incoming_field_integral_t_m_per_a,
            ),
            (
                "solenoids.outgoing_field_integral_t_m_per_a",
                so.outgoing_field_integral_t_m_per_a,
            ),
        ] {
            range(
                key,
                v,
                0.0,
                1.0,
                "must be in [0, 1] T·m/A (Cambridge: 7.26e-3); a solenoid wired the other way round is a sign of its current, not of the field integral",
            )?;
        }
        for (key, v) in [
            ("solenoids.incoming_current_a", so.incoming_current_a),
            ("solenoids.outgoing_current_a", so.outgoing_current_a),
        ] {
            range(key, v, -100.0, 100.0, "must be in [-100, 100] A")?;
        }

        let d = &self.coil_driver;
        int_range("coil_driver.dac_bits", d.dac_bits, 1, 16)?;
        volts("coil_driver.dac_full_scale_v", d.dac_full_scale_v)?;
        let g = d.amps_per_volt;
        if !(g.is_finite() && (1e-6..=1e3).contains(&g.abs())) {
            return Err(ConfigError::new(
                "coil_driver.amps_per_volt",
                g,
                "must be in [1e-6, 1e3] A/V, or its negative for a coil wired the other way round",
            ));
        }
        non_negative("coil_driver.ac_corner_hz", d.ac_corner_hz, "Hz")?;
        range(
            "coil_driver.current_limit_a",
            d.current_limit_a,
            f64::MIN_POSITIVE,
            1e3,
            "must be in (0, 1000] A",
        )?;

        let de = &self.detector;
        pole("detector.f1_hz", de.f1_hz)?;
        pole("detector.f2_hz", de.f2_hz)?;
        range(
            "detector.extra_delay_s",
            de.extra_delay_s,
            0.0,
            1.0,
            "must be in [0, 1] s",
        )?;
        range(
            "detector.background_a",
            de.background_a,
            0.0,
            1e-3,
            "must be in [0, 1e-3] A",
        )?;
        range(
            "detector.electrometer_v_per_a",
            de.electrometer_v_per_a,
            1.0,
            1e15,
            "must be in [1, 1e15] V/A",
        )?;
        int_range("detector.adc_bits", de.adc_bits, 1, 16)?;
        volts("detector.adc_full_scale_v", de.adc_full_scale_v)?;
        // The mean signal must be inside the ADC's range and above its resolution: outside,
        // every sample reads the same code (a rail, or zero) and nothing can be measured.
        let mean_v = (self.beam.detector_current_a + de.background_a) * de.electrometer_v_per_a;
        let step_v = de.adc_full_scale_v / f64::from(1u32 << de.adc_bits);
        if mean_v >= de.adc_full_scale_v {
            return Err(ConfigError::new(
                "beam.detector_current_a",
                self.beam.detector_current_a,
                format!(
                    "with `[detector] background_a` = {} A and `electrometer_v_per_a` = {} V/A the mean signal is {} V, at or above the ADC's full scale `[detector] adc_full_scale_v` = {} V: every sample would saturate",
                    show(de.background_a),
                    show(de.electrometer_v_per_a),
                    show(mean_v),
                    show(de.adc_full_scale_v)
                ),
            ));
        }
        if self.beam.detector_current_a * de.electrometer_v_per_a < step_v {
            return Err(ConfigError::new(
                "beam.detector_current_a",
                self.beam.detector_current_a,
                format!(
                    "times `[detector] electrometer_v_per_a` = {} V/A gives {} V, less than one ADC step ({} V): every sample would read the same code",
                    show(de.electrometer_v_per_a),
                    show(self.beam.detector_current_a * de.electrometer_v_per_a),
                    show(step_v)
                ),
            ));
        }

        let n = &self.noise;
        non_negative("noise.count_rate_per_s", n.count_rate_per_s, "s⁻¹")?;
        range(
            "noise.electronic_noise_a_per_rt_hz",
            n.electronic_noise_a_per_rt_hz,
            0.0,
            1e-6,
            "must be in [0, 1e-6] A/√Hz (the paper's electrometer: 1e-13)",
        )?;
        range(
            "noise.intensity_drift_rel",
            n.intensity_drift_rel,
            0.0,
            0.5,
            "must be in [0, 0.5]",
        )?;
        positive(
            "noise.intensity_drift_time_s",
            n.intensity_drift_time_s,
            "s",
        )?;

        Ok(())
    }
}

/// A phase (rad): beyond ±1000 rad an f64 keeps too few digits of the turn for the model's
/// cosines to mean anything (and 2π is a whole turn).
fn phase(key: &str, v: f64) -> Result<(), ConfigError> {
    range(
        key,
        v,
        -1e3,
        1e3,
        "must be in [-1000, 1000] rad (2π is a whole turn)",
    )
}

/// A converter's full scale (V).
fn volts(key: &str, v: f64) -> Result<(), ConfigError> {
    range(key, v, 1e-3, 1e3, "must be in [1e-3, 1000] V")
}

fn positive(key: &str, v: f64, unit: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(key, v, format!("must be > 0 ({unit})")))
    }
}

fn non_negative(key: &str, v: f64, unit: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(key, v, format!("must be ≥ 0 ({unit})")))
    }
}

fn unit_interval(key: &str, v: f64) -> Result<(), ConfigError> {
    range(key, v, 0.0, 1.0, "must be in [0, 1]")
}

fn range(key: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::new(key, v, allowed))
    }
}

fn energy(key: &str, v: f64) -> Result<(), ConfigError> {
    range(key, v, 0.5, 200.0, "must be in [0.5, 200] (meV)")
}

fn pole(key: &str, v: f64) -> Result<(), ConfigError> {
    if v > 0.0 && !v.is_nan() {
        Ok(())
    } else {
        Err(ConfigError::new(
            key,
            v,
            "must be > 0 (Hz), or inf for no pole",
        ))
    }
}

fn int_range(key: &str, v: u32, lo: u32, hi: u32) -> Result<(), ConfigError> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::new(
            key,
            v,
            format!("must be an integer in [{lo}, {hi}]"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_the_cambridge_machine_are_valid() {
        InstrumentConfig::default().validate().unwrap();
        InstrumentConfig::cambridge_2021().validate().unwrap();
    }

    #[test]
    fn errors_name_the_key() {
        let mut c = InstrumentConfig::default();
        c.beam.energy_mev = -3.0;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "beam.energy_mev");
        assert_eq!(
            e.to_string(),
            "`[beam] energy_mev` = -3: must be in [0.5, 200] (meV)"
        );
        let mut c = InstrumentConfig::default();
        c.sampling.sample_rate_hz = 0.0;
        assert_eq!(c.validate().unwrap_err().key, "run.sample_rate_hz");
        let mut c = InstrumentConfig::default();
        c.beam.schedule.kind = ScheduleKind::Table;
        assert_eq!(c.validate().unwrap_err().key, "beam.schedule.energies_mev");
    }

    #[test]
    fn long_numbers_in_explanations_are_compact() {
        let e = ConfigError::new(
            "response.frequency_hz",
            1e300,
            format!("it is {} samples, or {}.", 1e300, 5e-300),
        );
        assert_eq!(
            e.to_string(),
            "`[response] frequency_hz` = 1e300: it is 1e300 samples, or 5e-300."
        );
        let e = ConfigError::new("a.b", 1, "in [-100, 100] A, 0.25 and 1e-3 stay, 2.4e9 too");
        assert!(
            e.to_string()
                .ends_with("in [-100, 100] A, 0.25 and 1e-3 stay, 2.4e9 too")
        );
        assert_eq!(
            ConfigError::run_stopped(format!("x {} y", -1e300)).to_string(),
            "x -1e300 y"
        );
    }

    #[test]
    fn sections_round_trip_through_toml() {
        let b = BeamConfig::default();
        let text = toml::to_string(&b).unwrap();
        assert_eq!(toml::from_str::<BeamConfig>(&text).unwrap(), b);
        let partial: BeamConfig = toml::from_str("energy_mev = 9.0\n").unwrap();
        assert_eq!(partial.energy_mev, 9.0);
        assert_eq!(partial.polarisation, 0.6);
        assert!(toml::from_str::<BeamConfig>("energy = 9.0\n").is_err());
    }
}
