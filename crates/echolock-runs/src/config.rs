//! The configuration of a run: the schema of the TOML files (`echolock config show` prints
//! it). Its sections are the simulated instrument's (`echolock-sim`: `[beam]`, `[sample]`,
//! `[instrument]`, `[phase_coil]`, `[solenoids]`, `[coil_driver]`, `[detector]`, `[noise]`),
//! the controllers' (`echolock-core`, each setting defined there once: `[controller]` the
//! spin-rotator, `[four_point]` the four-point method) and the runs' own (`[run]`,
//! `[calibration]` the four-point method's calibration scan, `[response]` the square-wave
//! measurement). Every field carries its unit in its name and has a documented default; the
//! defaults are the paper's instrument (PHYSICS.md §2), and [`Config::preset`] also knows the
//! 2021 Cambridge machine. A file may give only some keys; unknown keys are errors, and
//! [`Config::validate`] checks every range, naming the key, the value and what is allowed.

use echolock_core::{FourPointSettings, SpinRotatorSettings};
use echolock_sim::Instrument;
use echolock_sim::config::{
    BeamConfig, CoilDriverConfig, DetectorConfig, GeometryConfig, InstrumentConfig, NoiseConfig,
    PhaseCoilConfig, SampleConfig, Sampling, SolenoidsConfig,
};
use serde::{Deserialize, Serialize};

pub use echolock_sim::ConfigError;
use echolock_sim::config::show;

/// The whole configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// The run: duration, seed, sample rate.
    pub run: RunConfig,
    /// The atomic beam.
    pub beam: BeamConfig,
    /// The sample's effect on the polarisation.
    pub sample: SampleConfig,
    /// Fixed properties of the beam line.
    pub instrument: GeometryConfig,
    /// The phase coil.
    pub phase_coil: PhaseCoilConfig,
    /// The spin-echo solenoids.
    pub solenoids: SolenoidsConfig,
    /// DAC and current amplifier of the phase coil.
    pub coil_driver: CoilDriverConfig,
    /// Detector, electrometer and ADC.
    pub detector: DetectorConfig,
    /// The square-wave measurement of the apparatus response (`echolock response measure`).
    pub response: ResponseMeasurementConfig,
    /// Noise sources.
    pub noise: NoiseConfig,
    /// The spin-rotator controller.
    pub controller: SpinRotatorSettings,
    /// The four-point method.
    pub four_point: FourPointSettings,
    /// The four-point method's calibration scan.
    pub calibration: CalibrationConfig,
    /// A simulated spin-echo scan (`simulate --scan`).
    pub scan: crate::scan_config::ScanConfig,
}

impl Default for Config {
    /// The paper's instrument; the spin-rotator starts at 0.4 A (a0 = 0.735 A at 8 meV), so
    /// that the default run shows the loop acquiring.
    fn default() -> Self {
        let i = InstrumentConfig::default();
        Config {
            run: RunConfig::default(),
            beam: i.beam,
            sample: i.sample,
            instrument: i.geometry,
            phase_coil: i.phase_coil,
            solenoids: i.solenoids,
            coil_driver: i.coil_driver,
            detector: i.detector,
            response: ResponseMeasurementConfig::default(),
            noise: i.noise,
            controller: SpinRotatorSettings {
                initial_amplitude_a: 0.4,
                ..SpinRotatorSettings::default()
            },
            four_point: FourPointSettings::default(),
            calibration: CalibrationConfig::default(),
            scan: crate::scan_config::ScanConfig::default(),
        }
    }
}

/// `[run]`
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Simulated time (s). Default 60.
    pub duration_s: f64,
    /// Seed of every random number in the run. Default 1.
    pub seed: u64,
    /// Rate at which the instrument is driven and read, i.e. the controller's sample rate
    /// (Hz). Default 1000.
    pub sample_rate_hz: f64,
    /// Physics sub-steps per sample (resolves the coil's L/R transient and the flyback blip
    /// inside a sample interval). Default 1.
    pub substeps: u32,
    /// Write every n-th sample to the time-series CSV. Default 1.
    pub record_every: u32,
}

impl Default for RunConfig {
    fn default() -> Self {
        let s = Sampling::default();
        RunConfig {
            duration_s: 60.0,
            seed: s.seed,
            sample_rate_hz: s.sample_rate_hz,
            substeps: s.substeps,
            record_every: 1,
        }
    }
}

/// `[calibration]`: the four-point method's calibration scan of the incoming solenoid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Duration of the calibration scan (s). Default 1200 (the paper's 20 min).
    pub duration_s: f64,
    /// Half range of the incoming solenoid's current (A). Default 0.02.
    pub half_range_a: f64,
    /// Points of the scan. Default 151.
    pub points: u32,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            duration_s: 1200.0,
            half_range_a: 0.02,
            points: 151,
        }
    }
}

/// `[response]`: the square-wave measurement of the apparatus response
/// (`echolock response measure`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ResponseMeasurementConfig {
    /// Square-wave frequency (Hz). Default 10.
    pub frequency_hz: f64,
    /// Whole cycles recorded (after settling). Default 600 (60 s at 10 Hz).
    pub cycles: u32,
    /// Mean of the two phase-coil currents, the operating point I_op (A). Default 0.
    pub operating_point_a: f64,
    /// Step between the two currents, `I_hi − I_lo` (A); non-zero. Default 0.1 (a secant
    /// 0.8 % below the tangent slope at 8 meV; the weak default beam needs the signal).
    pub step_a: f64,
    /// Sampling rate of the recording (Hz); the instrument is simulated at this rate.
    /// `sample_rate_hz / frequency_hz` must be an even whole number ≥ 8. Default 5000.
    pub sample_rate_hz: f64,
    /// Square wave run before recording starts (s), rounded up to whole cycles (at least
    /// one); default (key absent): long enough for the detector, the coil and the AC
    /// coupling to settle (see [`crate::response::auto_settle_s`]).
    pub settle_s: Option<f64>,
}

impl Default for ResponseMeasurementConfig {
    fn default() -> Self {
        ResponseMeasurementConfig {
            frequency_hz: 10.0,
            cycles: 600,
            operating_point_a: 0.0,
            step_a: 0.1,
            sample_rate_hz: 5_000.0,
            settle_s: None,
        }
    }
}

impl ResponseMeasurementConfig {
    /// Check the section against the rest of the configuration (keys `response.*`).
    pub fn validate(&self, config: &Config) -> Result<(), ConfigError> {
        let fs = self.sample_rate_hz;
        if !(fs.is_finite() && fs > 0.0 && fs <= 1.0e7) {
            return Err(ConfigError::new(
                "response.sample_rate_hz",
                fs,
                "must be in (0, 1e7] Hz",
            ));
        }
        let f = self.frequency_hz;
        if !(f.is_finite() && f > 0.0) {
            return Err(ConfigError::new(
                "response.frequency_hz",
                f,
                "must be > 0 (Hz)",
            ));
        }
        let n = fs / f;
        let whole = n.round();
        if (n - whole).abs() > 1e-9 * n || whole < 8.0 || whole % 2.0 != 0.0 {
            return Err(ConfigError::new(
                "response.frequency_hz",
                f,
                format!(
                    "response.sample_rate_hz / frequency_hz must be an even whole number ≥ 8 (samples per cycle), but it is {n}"
                ),
            ));
        }
        if !(2..=10_000_000).contains(&self.cycles) {
            return Err(ConfigError::new(
                "response.cycles",
                self.cycles,
                "must be an integer in [2, 10000000]",
            ));
        }
        if whole * self.cycles as f64 > 2.0e9 {
            return Err(ConfigError::new(
                "response.cycles",
                self.cycles,
                format!(
                    "the recording would hold {} samples; at most 2e9",
                    whole * self.cycles as f64
                ),
            ));
        }
        let op = self.operating_point_a;
        if !op.is_finite() {
            return Err(ConfigError::new(
                "response.operating_point_a",
                op,
                "must be a finite number (A)",
            ));
        }
        let step = self.step_a;
        if !(step.is_finite() && step != 0.0) {
            return Err(ConfigError::new(
                "response.step_a",
                step,
                "must be finite and non-zero (A)",
            ));
        }
        let limit = config.coil_driver.current_limit_a;
        if op.abs() > limit {
            return Err(ConfigError::new(
                "response.operating_point_a",
                op,
                format!(
                    "must stay within the driver's current limit ±{} A (`[coil_driver] current_limit_a`)",
                    show(limit)
                ),
            ));
        }
        if op.abs() + 0.5 * step.abs() > limit {
            return Err(ConfigError::new(
                "response.step_a",
                step,
                format!(
                    "operating_point_a ± step_a/2 = {} … {} A must stay within the driver's current limit ±{} A (`[coil_driver] current_limit_a`)",
                    show(op - 0.5 * step.abs()),
                    show(op + 0.5 * step.abs()),
                    show(limit)
                ),
            ));
        }
        if op != 0.0 && config.coil_driver.ac_corner_hz > 0.0 {
            return Err(ConfigError::new(
                "response.operating_point_a",
                op,
                format!(
                    "the coil driver is AC-coupled (`[coil_driver] ac_corner_hz` = {} Hz) and cannot hold a DC operating point: use 0, or set ac_corner_hz = 0 (a DC-coupled supply) for this measurement",
                    config.coil_driver.ac_corner_hz
                ),
            ));
        }
        if let Some(s) = self.settle_s {
            if !(s.is_finite() && (0.0..=1.0e6).contains(&s)) {
                return Err(ConfigError::new(
                    "response.settle_s",
                    s,
                    "must be in [0, 1e6] s (or left out for the automatic choice)",
                ));
            }
        }
        Ok(())
    }

    /// Samples per cycle, `sample_rate_hz / frequency_hz` (validated to be even and whole).
    pub fn samples_per_cycle(&self) -> u64 {
        (self.sample_rate_hz / self.frequency_hz).round() as u64
    }
}

/// Names of the built-in presets.
pub const PRESETS: [&str; 2] = ["paper", "cambridge-2021"];

impl Config {
    /// A built-in preset: `paper` (the default instrument, PHYSICS.md §2) or
    /// `cambridge-2021` (the machine seen in the facility's 2021 data:
    /// [`InstrumentConfig::cambridge_2021`]).
    pub fn preset(name: &str) -> Result<Config, ConfigError> {
        match name {
            "paper" => Ok(Config::default()),
            "cambridge-2021" => Ok(Config::cambridge_2021()),
            other => Err(ConfigError::new(
                "preset",
                format!("\"{other}\""),
                format!("must be one of {}", PRESETS.join(", ")),
            )),
        }
    }

    fn cambridge_2021() -> Config {
        let mut c = Config::default();
        c.set_instrument(InstrumentConfig::cambridge_2021());
        // a0 = π/Ω_p ≈ 2.02 A on this machine's phase coil.
        c.controller.initial_amplitude_a = 1.5;
        c.controller.max_amplitude_a = 4.5;
        c.four_point.base_current_a = Some(0.1);
        c
    }

    /// The simulated instrument this configuration describes, sampled at `[run]`'s rate.
    pub fn instrument(&self) -> InstrumentConfig {
        InstrumentConfig {
            sampling: Sampling {
                sample_rate_hz: self.run.sample_rate_hz,
                substeps: self.run.substeps,
                seed: self.run.seed,
            },
            beam: self.beam.clone(),
            sample: self.sample.clone(),
            geometry: self.instrument.clone(),
            phase_coil: self.phase_coil.clone(),
            solenoids: self.solenoids.clone(),
            coil_driver: self.coil_driver.clone(),
            detector: self.detector.clone(),
            noise: self.noise.clone(),
        }
    }

    /// The simulated instrument of this configuration (validated whole first).
    pub fn new_instrument(&self) -> Result<Instrument, ConfigError> {
        self.validate()?;
        Instrument::new(&self.instrument())
    }

    /// Replace the instrument's sections (and `[run]`'s sampling) by `i`'s.
    pub fn set_instrument(&mut self, i: InstrumentConfig) {
        self.run.sample_rate_hz = i.sampling.sample_rate_hz;
        self.run.substeps = i.sampling.substeps;
        self.run.seed = i.sampling.seed;
        self.beam = i.beam;
        self.sample = i.sample;
        self.instrument = i.geometry;
        self.phase_coil = i.phase_coil;
        self.solenoids = i.solenoids;
        self.coil_driver = i.coil_driver;
        self.detector = i.detector;
        self.noise = i.noise;
    }

    /// Check every value; the first problem is reported with its key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.run;
        positive("run.duration_s", r.duration_s, "s")?;
        if r.duration_s > 1.0e7 {
            return Err(ConfigError::new(
                "run.duration_s",
                r.duration_s,
                "must be ≤ 1e7 s",
            ));
        }
        if r.record_every < 1 {
            return Err(ConfigError::new(
                "run.record_every",
                r.record_every,
                "must be a whole number ≥ 1",
            ));
        }
        self.instrument().validate()?;
        self.response.validate(self)?;
        self.validate_controller()?;
        self.validate_four_point()?;
        self.scan.validate()
    }

    /// `[controller]`: every setting against its range (the rules between settings, and
    /// against the instrument, are the controller's own: [`crate::controller::check`]).
    fn validate_controller(&self) -> Result<(), ConfigError> {
        self.controller
            .validate()
            .map_err(|e| ConfigError::from_setting("controller", e))
    }

    /// `[four_point]` (against its ranges, `echolock-core`; the sequencer's own rules are
    /// checked by [`crate::controller::check`]) and `[calibration]`.
    fn validate_four_point(&self) -> Result<(), ConfigError> {
        let f = &self.four_point;
        f.validate()
            .map_err(|e| ConfigError::from_setting("four_point", e))?;
        // Checked here, not only by the sequencer a four-point run builds: a file is refused
        // whatever method runs it.
        let settle = f.settle_s;
        if settle != -1.0 && !(settle.is_finite() && (0.0..=1e6).contains(&settle)) {
            return Err(ConfigError::new(
                "four_point.settle_s",
                settle,
                "must be in [0, 1e6] s, or -1 for the time the apparatus response needs",
            ));
        }
        if let Some(b) = f.base_current_a {
            let limit = self.coil_driver.current_limit_a;
            if !(b.is_finite() && f64::from(b.abs()) <= limit) {
                return Err(ConfigError::new(
                    "four_point.base_current_a",
                    b,
                    format!(
                        "must be within the driver's current limit ±{} A (`[coil_driver] current_limit_a`), or left out for the centred default",
                        show(limit)
                    ),
                ));
            }
        }
        let k = &self.calibration;
        positive("calibration.duration_s", k.duration_s, "s")?;
        if k.duration_s > 1.0e7 {
            return Err(ConfigError::new(
                "calibration.duration_s",
                k.duration_s,
                "must be ≤ 1e7 s",
            ));
        }
        positive("calibration.half_range_a", k.half_range_a, "A")?;
        if k.half_range_a > 100.0 {
            return Err(ConfigError::new(
                "calibration.half_range_a",
                k.half_range_a,
                "must be ≤ 100 A (the solenoids' currents, `[solenoids] incoming_current_a`, are at most ±100 A)",
            ));
        }
        if !(16..=100_000).contains(&k.points) {
            return Err(ConfigError::new(
                "calibration.points",
                k.points,
                "must be an integer in [16, 100000]",
            ));
        }
        Ok(())
    }
}

fn positive(key: &str, v: f64, unit: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(key, v, format!("must be > 0 ({unit})")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_presets_are_valid() {
        for p in PRESETS {
            Config::preset(p).unwrap().validate().unwrap();
        }
        assert_eq!(Config::preset("nope").unwrap_err().key, "preset");
    }

    #[test]
    fn errors_name_the_key() {
        let mut c = Config::default();
        c.beam.energy_mev = -3.0;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "beam.energy_mev");
        assert_eq!(
            e.to_string(),
            "`[beam] energy_mev` = -3: must be in [0.5, 200] (meV)"
        );
        let mut c = Config::default();
        c.run.sample_rate_hz = 0.0;
        assert_eq!(c.validate().unwrap_err().key, "run.sample_rate_hz");
        let mut c = Config::default();
        c.controller.sawtooth_frequency_hz = 150.0;
        c.validate().unwrap();
        assert_eq!(
            crate::controller::check(&c).unwrap_err().key,
            "controller.sawtooth_frequency_hz"
        );
        let mut c = Config::default();
        c.controller.max_amplitude_a = 1.5;
        assert_eq!(
            crate::controller::check(&c).unwrap_err().key,
            "controller.max_amplitude_a"
        );
        let mut c = Config::default();
        c.controller.lock_periods = 0;
        assert_eq!(c.validate().unwrap_err().key, "controller.lock_periods");
        let mut c = Config::default();
        c.four_point.points = 2;
        assert_eq!(c.validate().unwrap_err().key, "four_point.points");
        let mut c = Config::default();
        c.calibration.points = 3;
        assert_eq!(c.validate().unwrap_err().key, "calibration.points");
    }

    #[test]
    fn toml_round_trip_and_partial_files() {
        let c = Config::default();
        let text = toml::to_string(&c).unwrap();
        let back: Config = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
        let partial: Config = toml::from_str("[beam]\nenergy_mev = 9.0\n").unwrap();
        assert_eq!(partial.beam.energy_mev, 9.0);
        assert_eq!(partial.beam.polarisation, 0.6);
        assert!(toml::from_str::<Config>("[beam]\nenergy = 9.0\n").is_err());
        let c: Config =
            toml::from_str("[controller]\naveraging = \"lowpass\"\nerror_detector = \"paper\"\n")
                .unwrap();
        assert_eq!(c.controller.averaging, echolock_core::Averaging::Lowpass);
        assert!(
            toml::from_str::<Config>("[controller]\naveraging = \"median\"\n")
                .unwrap_err()
                .to_string()
                .contains("boxcar | lowpass")
        );
    }
}
