//! The board's settings: the controller's own ([`SpinRotatorSettings`], what the controller
//! is told about the instrument ([`InstrumentSettings`]), both defined once in
//! `echolock-core`), and the board's ([`BoardOptions`]: the method and the telemetry rate).
//! They travel as one record ([`BoardSettings`]) in `GetSettings` replies and in flash, and
//! are changed by key: one flat namespace of keys, the fields' names, with their units.
//!
//! A key's value is text in the configuration file's notation (numbers, `true`/`false`, a
//! choice's word); the tables ([`keys`]) say what each takes and what range is allowed.

use echolock_core::settings::{Key, SetError, SettingError};
use echolock_core::{InstrumentSettings, SpinRotatorSettings};
use echolock_protocol::Refusal;
use serde::{Deserialize, Serialize};

echolock_core::choice! {
    /// The measurement method the board runs (setting `method`).
    pub enum MethodKind {
        /// Continuous sawtooth rotation with lock-in read-out and amplitude feedback.
        SpinRotator = "spin-rotator",
        /// Four-point method (phase-coil current stepped through four values).
        FourPoint = "four-point",
    }
}

/// Telemetry frames per sample by default: one every 10 samples (100 frames/s at 1 kHz,
/// about 4 kB/s on the link).
pub const DEFAULT_TELEMETRY_EVERY_SAMPLES: u32 = 10;

echolock_core::settings! {
    /// The board's own settings.
    pub struct BoardOptions {
        /// Measurement method: `spin-rotator` (default) or `four-point`.
        method: MethodKind = MethodKind::SpinRotator, "", any, restart;
        /// One telemetry frame every this many samples.
        telemetry_every_samples: u32 = DEFAULT_TELEMETRY_EVERY_SAMPLES, "samples", int(1, 1000000);
    }
}

/// Every setting of the board. Detector levels (`background_v`) are volts at the board's ADC.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BoardSettings {
    /// The board's own settings.
    pub board: BoardOptions,
    /// The spin-rotator controller's settings.
    pub controller: SpinRotatorSettings,
    /// What the controller is told about the instrument.
    pub instrument: InstrumentSettings,
}

/// Every key of the board, in the order of the tables: the board's, the controller's, the
/// instrument's.
pub fn keys() -> impl Iterator<Item = &'static Key> + Clone {
    BoardOptions::KEYS
        .iter()
        .chain(SpinRotatorSettings::KEYS.iter())
        .chain(InstrumentSettings::KEYS.iter())
}

/// The position of `name` in [`keys`] (what a change on the wire carries).
pub fn key_index(name: &str) -> Option<u8> {
    keys()
        .position(|k| k.name == name)
        .and_then(|i| u8::try_from(i).ok())
}

/// The row of `key`, if the board has it.
pub fn key(name: &str) -> Option<&'static Key> {
    keys().find(|k| k.name == name)
}

impl BoardSettings {
    /// Set `key` from its text form (nothing validated beyond the type).
    pub fn set_text(&mut self, key: &str, text: &str) -> Result<(), SetError> {
        match self.board.set_text(key, text) {
            Err(SetError::UnknownKey) => {}
            other => return other,
        }
        match self.controller.set_text(key, text) {
            Err(SetError::UnknownKey) => {}
            other => return other,
        }
        self.instrument.set_text(key, text)
    }

    /// Write the text form of `key`'s value; `None` for an unknown key.
    pub fn write_text(&self, key: &str, w: &mut dyn core::fmt::Write) -> Option<core::fmt::Result> {
        self.board
            .write_text(key, w)
            .or_else(|| self.controller.write_text(key, w))
            .or_else(|| self.instrument.write_text(key, w))
    }

    /// Check every setting against its declared range (the rules between settings are
    /// checked when the method is built).
    pub fn validate(&self) -> Result<(), SettingError> {
        self.board.validate()?;
        self.controller.validate()?;
        self.instrument.validate()
    }

    /// Whether going from `self` to `new` restarts the method from its initial state (a
    /// change of method, of the sampling or of the state's meaning); otherwise the method
    /// keeps its state and only its coefficients change.
    pub fn needs_restart(&self, new: &BoardSettings) -> bool {
        self.board.restarts(&new.board)
            || self.controller.needs_restart(&new.controller)
            || self.instrument.restarts(&new.instrument)
    }
}

/// The built-in defaults: the controller's defaults (the paper's instrument), spin-rotator.
pub fn default_settings() -> BoardSettings {
    BoardSettings::default()
}

/// A refusal from the controller's validation (the core's setting names are the board's
/// keys).
pub fn refusal(e: &SettingError) -> Refusal {
    let mut r = Refusal::formatted(
        e.setting,
        format_args!("`{}` = {}: {}", e.setting, e.value, e.allowed),
    );
    r.limit = e.limit;
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_unique_and_reach_every_table() {
        for (i, a) in keys().enumerate() {
            assert_eq!(keys().skip(i + 1).find(|b| b.name == a.name), None);
        }
        let mut s = default_settings();
        for (k, v) in [
            ("method", "four-point"),
            ("tracking_bandwidth_hz", "0.02"),
            ("background_v", "0.1"),
        ] {
            s.set_text(k, v).unwrap();
        }
        assert_eq!(s.board.method, MethodKind::FourPoint);
        assert_eq!(s.controller.tracking_bandwidth_hz, 0.02);
        assert_eq!(s.instrument.background_v, 0.1);
        assert_eq!(s.set_text("gain", "1"), Err(SetError::UnknownKey));
        assert_eq!(
            s.set_text("lock_periods", "-1"),
            Err(SetError::BadValue("a whole number ≥ 0"))
        );
        let mut text = heapless::String::<32>::new();
        s.write_text("method", &mut text).unwrap().unwrap();
        assert_eq!(text.as_str(), "four-point");
        assert!(s.needs_restart(&default_settings()));
    }
}
