//! The board's settings as they travel on the wire and sit in flash: [`BoardSettings`]
//! (all of them) and [`Setting`] (one `key = value` change). Keys are the names of the
//! `[controller]` section of the configuration files, with the unit in the name.
//!
//! The values are not validated here: the board checks a whole new set of settings with the
//! controller's own validation before it uses any of them (`echolock-board`).

use core::fmt;
use serde::{Deserialize, Serialize};

/// The measurement method the board runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum MethodKind {
    /// Continuous sawtooth rotation with lock-in read-out and amplitude feedback.
    SpinRotator,
    /// Four-point method (phase-coil current stepped through four values).
    FourPoint,
}

impl MethodKind {
    /// Name as typed on the command line.
    pub fn name(self) -> &'static str {
        match self {
            MethodKind::SpinRotator => "spin-rotator",
            MethodKind::FourPoint => "four-point",
        }
    }
}

/// Lock-in averaging of the spin-rotator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum AveragingKind {
    /// Boxcar over one sawtooth period.
    Boxcar,
    /// First-order low-pass of time constant `lowpass_time_constant_s`.
    Lowpass,
}

/// Error detector of the amplitude loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DetectorKind {
    /// The paper's: the larger 2f lock-in output.
    Paper,
    /// Phase-referenced `Re(c2 c1*)/|c1|²` (default).
    PhaseReferenced,
}

/// Every setting of the board (controller and telemetry). Units are in the names; detector
/// levels (`background_v`) are volts at the board's ADC input.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoardSettings {
    /// Measurement method.
    pub method: MethodKind,
    /// Controller sample rate (Hz).
    pub sample_rate_hz: f32,
    /// Sawtooth frequency (Hz).
    pub sawtooth_frequency_hz: f32,
    /// Lock-in averaging.
    pub averaging: AveragingKind,
    /// Low-pass time constant (s), used with `averaging = lowpass`.
    pub lowpass_time_constant_s: f32,
    /// Error detector.
    pub error_detector: DetectorKind,
    /// Divide the phase-referenced error by its phase-dependent slope.
    pub normalise_slope: bool,
    /// Sawtooth amplitude at start (A).
    pub initial_amplitude_a: f32,
    /// Lower amplitude clamp (A).
    pub min_amplitude_a: f32,
    /// Upper amplitude clamp (A).
    pub max_amplitude_a: f32,
    /// Loop bandwidth during acquisition (Hz).
    pub acquisition_bandwidth_hz: f32,
    /// Loop bandwidth once locked (Hz).
    pub tracking_bandwidth_hz: f32,
    /// Relative amplitude error below which a period counts towards lock.
    pub lock_tolerance: f32,
    /// Periods within tolerance that declare lock.
    pub lock_periods: u32,
    /// Hold the loop while |P| is below this (0 … 1).
    pub hold_threshold: f32,
    /// Detector background (V at the ADC).
    pub background_v: f32,
    /// Compensate the apparatus response (delay and two poles below).
    pub response: bool,
    /// Apparatus delay (s).
    pub response_tau_s: f32,
    /// First detector pole (Hz).
    pub response_f1_hz: f32,
    /// Second detector pole (Hz).
    pub response_f2_hz: f32,
    /// Correct |P| and δ for the response at f.
    pub correct_readout: bool,
    /// Relative wavelength spread for the envelope correction (0: none).
    pub wavelength_spread_rel: f32,
    /// Corner of the coil driver's AC coupling to pre-compensate (Hz; 0: none).
    pub ac_corner_hz: f32,
    /// Amplitude at which `response_tau_s` holds (A); once locked the flight part of the
    /// delay is rescaled by it over the amplitude (0: fixed response).
    pub response_reference_amplitude_a: f32,
    /// Part of `response_tau_s` that does not scale with the time of flight (s).
    pub response_fixed_delay_s: f32,
    /// L/R time constant of the phase coil to pre-compensate (s; 0: none).
    pub coil_time_constant_s: f32,
    /// Correct the read-out for the residual amplitude error (2f–4f fit).
    pub amplitude_correction: bool,
    /// One telemetry frame every this many samples.
    pub telemetry_every_samples: u32,
}

/// One change of one setting.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)] // each variant is the field of `BoardSettings` of the same name
pub enum Setting {
    Method(MethodKind),
    SampleRateHz(f32),
    SawtoothFrequencyHz(f32),
    Averaging(AveragingKind),
    LowpassTimeConstantS(f32),
    ErrorDetector(DetectorKind),
    NormaliseSlope(bool),
    InitialAmplitudeA(f32),
    MinAmplitudeA(f32),
    MaxAmplitudeA(f32),
    AcquisitionBandwidthHz(f32),
    TrackingBandwidthHz(f32),
    LockTolerance(f32),
    LockPeriods(u32),
    HoldThreshold(f32),
    BackgroundV(f32),
    Response(bool),
    ResponseTauS(f32),
    ResponseF1Hz(f32),
    ResponseF2Hz(f32),
    CorrectReadout(bool),
    WavelengthSpreadRel(f32),
    AcCornerHz(f32),
    ResponseReferenceAmplitudeA(f32),
    ResponseFixedDelayS(f32),
    CoilTimeConstantS(f32),
    AmplitudeCorrection(bool),
    TelemetryEverySamples(u32),
}

/// The keys, in the order of [`BoardSettings`]'s fields, with what each takes.
pub const KEYS: [(&str, &str); 28] = [
    ("method", "spin-rotator | four-point"),
    ("sample_rate_hz", "Hz"),
    ("sawtooth_frequency_hz", "Hz"),
    ("averaging", "boxcar | lowpass"),
    ("lowpass_time_constant_s", "s"),
    ("error_detector", "paper | phase-referenced"),
    ("normalise_slope", "true | false"),
    ("initial_amplitude_a", "A"),
    ("min_amplitude_a", "A"),
    ("max_amplitude_a", "A"),
    ("acquisition_bandwidth_hz", "Hz"),
    ("tracking_bandwidth_hz", "Hz"),
    ("lock_tolerance", "relative amplitude error"),
    ("lock_periods", "periods (integer ≥ 1)"),
    ("hold_threshold", "polarisation 0 … 1"),
    ("background_v", "V at the ADC"),
    ("response", "true | false"),
    ("response_tau_s", "s"),
    ("response_f1_hz", "Hz"),
    ("response_f2_hz", "Hz"),
    ("correct_readout", "true | false"),
    ("wavelength_spread_rel", "σλ/λ0"),
    ("ac_corner_hz", "Hz"),
    ("response_reference_amplitude_a", "A (0: fixed response)"),
    ("response_fixed_delay_s", "s"),
    ("coil_time_constant_s", "s (0: no L/R compensation)"),
    ("amplitude_correction", "true | false"),
    ("telemetry_every_samples", "samples (integer ≥ 1)"),
];

/// Why a `key = value` text could not become a [`Setting`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParseSettingError {
    /// No such key.
    UnknownKey,
    /// The value is not of the key's type; the text says what the key takes.
    BadValue(&'static str),
}

fn parse_f32(v: &str) -> Result<f32, ParseSettingError> {
    v.trim()
        .parse::<f32>()
        .map_err(|_| ParseSettingError::BadValue("a number"))
}

fn parse_u32(v: &str) -> Result<u32, ParseSettingError> {
    v.trim()
        .parse::<u32>()
        .map_err(|_| ParseSettingError::BadValue("a non-negative integer"))
}

fn parse_bool(v: &str) -> Result<bool, ParseSettingError> {
    match v.trim() {
        "true" | "on" | "1" => Ok(true),
        "false" | "off" | "0" => Ok(false),
        _ => Err(ParseSettingError::BadValue("true or false")),
    }
}

impl Setting {
    /// Parse `key = value` (the text forms of [`KEYS`]).
    pub fn parse(key: &str, value: &str) -> Result<Setting, ParseSettingError> {
        use Setting as S;
        let v = value.trim();
        Ok(match key.trim() {
            "method" => S::Method(match v {
                "spin-rotator" => MethodKind::SpinRotator,
                "four-point" => MethodKind::FourPoint,
                _ => return Err(ParseSettingError::BadValue("spin-rotator or four-point")),
            }),
            "sample_rate_hz" => S::SampleRateHz(parse_f32(v)?),
            "sawtooth_frequency_hz" => S::SawtoothFrequencyHz(parse_f32(v)?),
            "averaging" => S::Averaging(match v {
                "boxcar" => AveragingKind::Boxcar,
                "lowpass" => AveragingKind::Lowpass,
                _ => return Err(ParseSettingError::BadValue("boxcar or lowpass")),
            }),
            "lowpass_time_constant_s" => S::LowpassTimeConstantS(parse_f32(v)?),
            "error_detector" => S::ErrorDetector(match v {
                "paper" => DetectorKind::Paper,
                "phase-referenced" => DetectorKind::PhaseReferenced,
                _ => return Err(ParseSettingError::BadValue("paper or phase-referenced")),
            }),
            "normalise_slope" => S::NormaliseSlope(parse_bool(v)?),
            "initial_amplitude_a" => S::InitialAmplitudeA(parse_f32(v)?),
            "min_amplitude_a" => S::MinAmplitudeA(parse_f32(v)?),
            "max_amplitude_a" => S::MaxAmplitudeA(parse_f32(v)?),
            "acquisition_bandwidth_hz" => S::AcquisitionBandwidthHz(parse_f32(v)?),
            "tracking_bandwidth_hz" => S::TrackingBandwidthHz(parse_f32(v)?),
            "lock_tolerance" => S::LockTolerance(parse_f32(v)?),
            "lock_periods" => S::LockPeriods(parse_u32(v)?),
            "hold_threshold" => S::HoldThreshold(parse_f32(v)?),
            "background_v" => S::BackgroundV(parse_f32(v)?),
            "response" => S::Response(parse_bool(v)?),
            "response_tau_s" => S::ResponseTauS(parse_f32(v)?),
            "response_f1_hz" => S::ResponseF1Hz(parse_f32(v)?),
            "response_f2_hz" => S::ResponseF2Hz(parse_f32(v)?),
            "correct_readout" => S::CorrectReadout(parse_bool(v)?),
            "wavelength_spread_rel" => S::WavelengthSpreadRel(parse_f32(v)?),
            "ac_corner_hz" => S::AcCornerHz(parse_f32(v)?),
            "response_reference_amplitude_a" => S::ResponseReferenceAmplitudeA(parse_f32(v)?),
            "response_fixed_delay_s" => S::ResponseFixedDelayS(parse_f32(v)?),
            "coil_time_constant_s" => S::CoilTimeConstantS(parse_f32(v)?),
            "amplitude_correction" => S::AmplitudeCorrection(parse_bool(v)?),
            "telemetry_every_samples" => S::TelemetryEverySamples(parse_u32(v)?),
            _ => return Err(ParseSettingError::UnknownKey),
        })
    }

    /// The key of this setting.
    pub fn key(&self) -> &'static str {
        KEYS[self.index()].0
    }

    fn index(&self) -> usize {
        use Setting as S;
        match self {
            S::Method(_) => 0,
            S::SampleRateHz(_) => 1,
            S::SawtoothFrequencyHz(_) => 2,
            S::Averaging(_) => 3,
            S::LowpassTimeConstantS(_) => 4,
            S::ErrorDetector(_) => 5,
            S::NormaliseSlope(_) => 6,
            S::InitialAmplitudeA(_) => 7,
            S::MinAmplitudeA(_) => 8,
            S::MaxAmplitudeA(_) => 9,
            S::AcquisitionBandwidthHz(_) => 10,
            S::TrackingBandwidthHz(_) => 11,
            S::LockTolerance(_) => 12,
            S::LockPeriods(_) => 13,
            S::HoldThreshold(_) => 14,
            S::BackgroundV(_) => 15,
            S::Response(_) => 16,
            S::ResponseTauS(_) => 17,
            S::ResponseF1Hz(_) => 18,
            S::ResponseF2Hz(_) => 19,
            S::CorrectReadout(_) => 20,
            S::WavelengthSpreadRel(_) => 21,
            S::AcCornerHz(_) => 22,
            S::ResponseReferenceAmplitudeA(_) => 23,
            S::ResponseFixedDelayS(_) => 24,
            S::CoilTimeConstantS(_) => 25,
            S::AmplitudeCorrection(_) => 26,
            S::TelemetryEverySamples(_) => 27,
        }
    }
}

/// The value of a setting, for display: `Display` prints it as [`Setting::parse`] reads it.
impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use Setting as S;
        match *self {
            S::Method(m) => f.write_str(m.name()),
            S::Averaging(AveragingKind::Boxcar) => f.write_str("boxcar"),
            S::Averaging(AveragingKind::Lowpass) => f.write_str("lowpass"),
            S::ErrorDetector(DetectorKind::Paper) => f.write_str("paper"),
            S::ErrorDetector(DetectorKind::PhaseReferenced) => f.write_str("phase-referenced"),
            S::NormaliseSlope(b)
            | S::Response(b)
            | S::CorrectReadout(b)
            | S::AmplitudeCorrection(b) => write!(f, "{b}"),
            S::LockPeriods(n) | S::TelemetryEverySamples(n) => write!(f, "{n}"),
            S::SampleRateHz(x)
            | S::SawtoothFrequencyHz(x)
            | S::LowpassTimeConstantS(x)
            | S::InitialAmplitudeA(x)
            | S::MinAmplitudeA(x)
            | S::MaxAmplitudeA(x)
            | S::AcquisitionBandwidthHz(x)
            | S::TrackingBandwidthHz(x)
            | S::LockTolerance(x)
            | S::HoldThreshold(x)
            | S::BackgroundV(x)
            | S::ResponseTauS(x)
            | S::ResponseF1Hz(x)
            | S::ResponseF2Hz(x)
            | S::WavelengthSpreadRel(x)
            | S::AcCornerHz(x)
            | S::ResponseReferenceAmplitudeA(x)
            | S::ResponseFixedDelayS(x)
            | S::CoilTimeConstantS(x) => write!(f, "{x}"),
        }
    }
}

impl BoardSettings {
    /// These settings with `change` applied (nothing is validated).
    pub fn with(&self, change: &Setting) -> BoardSettings {
        use Setting as S;
        let mut s = *self;
        match *change {
            S::Method(v) => s.method = v,
            S::SampleRateHz(v) => s.sample_rate_hz = v,
            S::SawtoothFrequencyHz(v) => s.sawtooth_frequency_hz = v,
            S::Averaging(v) => s.averaging = v,
            S::LowpassTimeConstantS(v) => s.lowpass_time_constant_s = v,
            S::ErrorDetector(v) => s.error_detector = v,
            S::NormaliseSlope(v) => s.normalise_slope = v,
            S::InitialAmplitudeA(v) => s.initial_amplitude_a = v,
            S::MinAmplitudeA(v) => s.min_amplitude_a = v,
            S::MaxAmplitudeA(v) => s.max_amplitude_a = v,
            S::AcquisitionBandwidthHz(v) => s.acquisition_bandwidth_hz = v,
            S::TrackingBandwidthHz(v) => s.tracking_bandwidth_hz = v,
            S::LockTolerance(v) => s.lock_tolerance = v,
            S::LockPeriods(v) => s.lock_periods = v,
            S::HoldThreshold(v) => s.hold_threshold = v,
            S::BackgroundV(v) => s.background_v = v,
            S::Response(v) => s.response = v,
            S::ResponseTauS(v) => s.response_tau_s = v,
            S::ResponseF1Hz(v) => s.response_f1_hz = v,
            S::ResponseF2Hz(v) => s.response_f2_hz = v,
            S::CorrectReadout(v) => s.correct_readout = v,
            S::WavelengthSpreadRel(v) => s.wavelength_spread_rel = v,
            S::AcCornerHz(v) => s.ac_corner_hz = v,
            S::ResponseReferenceAmplitudeA(v) => s.response_reference_amplitude_a = v,
            S::ResponseFixedDelayS(v) => s.response_fixed_delay_s = v,
            S::CoilTimeConstantS(v) => s.coil_time_constant_s = v,
            S::AmplitudeCorrection(v) => s.amplitude_correction = v,
            S::TelemetryEverySamples(v) => s.telemetry_every_samples = v,
        }
        s
    }

    /// Every setting as a [`Setting`], in the order of [`KEYS`].
    pub fn entries(&self) -> [Setting; 28] {
        use Setting as S;
        [
            S::Method(self.method),
            S::SampleRateHz(self.sample_rate_hz),
            S::SawtoothFrequencyHz(self.sawtooth_frequency_hz),
            S::Averaging(self.averaging),
            S::LowpassTimeConstantS(self.lowpass_time_constant_s),
            S::ErrorDetector(self.error_detector),
            S::NormaliseSlope(self.normalise_slope),
            S::InitialAmplitudeA(self.initial_amplitude_a),
            S::MinAmplitudeA(self.min_amplitude_a),
            S::MaxAmplitudeA(self.max_amplitude_a),
            S::AcquisitionBandwidthHz(self.acquisition_bandwidth_hz),
            S::TrackingBandwidthHz(self.tracking_bandwidth_hz),
            S::LockTolerance(self.lock_tolerance),
            S::LockPeriods(self.lock_periods),
            S::HoldThreshold(self.hold_threshold),
            S::BackgroundV(self.background_v),
            S::Response(self.response),
            S::ResponseTauS(self.response_tau_s),
            S::ResponseF1Hz(self.response_f1_hz),
            S::ResponseF2Hz(self.response_f2_hz),
            S::CorrectReadout(self.correct_readout),
            S::WavelengthSpreadRel(self.wavelength_spread_rel),
            S::AcCornerHz(self.ac_corner_hz),
            S::ResponseReferenceAmplitudeA(self.response_reference_amplitude_a),
            S::ResponseFixedDelayS(self.response_fixed_delay_s),
            S::CoilTimeConstantS(self.coil_time_constant_s),
            S::AmplitudeCorrection(self.amplitude_correction),
            S::TelemetryEverySamples(self.telemetry_every_samples),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_parses_and_prints_back() {
        let examples = [
            "four-point",
            "1000",
            "5",
            "lowpass",
            "0.5",
            "paper",
            "false",
            "0.6",
            "0.02",
            "1",
            "0.5",
            "0.01",
            "0.05",
            "3",
            "0.05",
            "0.1",
            "true",
            "0.006",
            "14.61",
            "84.6",
            "true",
            "0.0105",
            "0.1",
            "0.735",
            "2e-5",
            "2e-5",
            "true",
            "10",
        ];
        for ((key, _), v) in KEYS.iter().zip(examples) {
            let s = Setting::parse(key, v).unwrap();
            assert_eq!(s.key(), *key);
            let mut text = heapless::String::<32>::new();
            core::fmt::write(&mut text, format_args!("{s}")).unwrap();
            assert_eq!(Setting::parse(key, &text), Ok(s));
        }
        assert_eq!(
            Setting::parse("gain", "1"),
            Err(ParseSettingError::UnknownKey)
        );
        assert_eq!(
            Setting::parse("lock_periods", "-1"),
            Err(ParseSettingError::BadValue("a non-negative integer"))
        );
    }
}
