//! The messages: telemetry, the board's greeting, commands and replies.
//!
//! The protocol does not know the board's settings: a message is generic over the settings
//! record `S` (what `GetSettings` returns, in postcard) and the method kind `M` (what the
//! telemetry says is running), which the board crate defines from the controller's own
//! settings. Changes travel as `key = value` text ([`Change`]), parsed and validated by the
//! board with the same code that parses configuration files.

use serde::{Deserialize, Serialize};

/// Most changes one `Set` command carries (they are applied together or not at all).
pub const MAX_CHANGES: usize = 8;
/// Capacity of the text value of a change (bytes): enough for any `f32` in its shortest form
/// (`-1.1754944e-38`), any `u32` and any of the choices' words.
pub const VALUE_CAPACITY: usize = 16;
/// Capacity of the key of a refusal (bytes).
pub const KEY_CAPACITY: usize = 40;
/// Capacity of the reason of a refusal (bytes; longer reasons are cut at a character).
pub const REASON_CAPACITY: usize = 160;
/// Capacity of the names in [`BoardInfo`] (bytes).
pub const NAME_CAPACITY: usize = 32;

/// A message and the sequence number of its frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Frame<S, M> {
    /// Sequence number: each sender numbers its frames 0, 1, 2, … (wrapping). A receiver
    /// that sees a jump has lost frames.
    pub seq: u32,
    /// The message.
    pub message: Message<S, M>,
}

/// What a frame carries. The postcard enum index is the message's kind on the wire.
// No allocator to box the large variant into: one message is decoded at a time, in place.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message<S, M> {
    /// Board → host, every `telemetry_every_samples` samples.
    Telemetry(Telemetry<M>),
    /// Board → host, once after reset.
    Hello(BoardInfo),
    /// Board → host, the answer to a command.
    Reply(Reply<S>),
    /// Host → board.
    Command(Command),
}

/// The controller's state at one sample (board → host).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Telemetry<M> {
    /// Samples since reset (wrapping).
    pub sample_index: u32,
    /// ADC code of the sample.
    pub adc_code: u16,
    /// DAC code written for it.
    pub dac_code: u16,
    /// Method running.
    pub method: Option<M>,
    /// Sawtooth amplitude (A).
    pub amplitude_a: f32,
    /// Amplitude error of the last valid period (≈ −(a/a0 − 1)).
    pub error: f32,
    /// |P| of the last valid period.
    pub polarisation: f32,
    /// δ of the last valid period (rad).
    pub phase_rad: f32,
    /// DC level C of the last period (V at the ADC).
    pub offset_v: f32,
    /// The amplitude loop is locked.
    pub locked: bool,
    /// The loop is held (|P| below the hold threshold).
    pub holding: bool,
    /// The last period had no invalid sample.
    pub valid: bool,
    /// Completed sawtooth periods.
    pub periods: u32,
    /// Invalid (saturated) samples since reset.
    pub invalid_samples: u32,
    /// Samples the fixed-rate loop could not take on time since reset.
    pub overruns: u32,
    /// Failed ADC reads or DAC writes since reset.
    pub hardware_errors: u32,
    /// Frames dropped since reset because the link's buffer was full.
    pub dropped_frames: u32,
}

impl<M> Default for Telemetry<M> {
    fn default() -> Self {
        Telemetry {
            sample_index: 0,
            adc_code: 0,
            dac_code: 0,
            method: None,
            amplitude_a: 0.0,
            error: 0.0,
            polarisation: 0.0,
            phase_rad: 0.0,
            offset_v: 0.0,
            locked: false,
            holding: false,
            valid: false,
            periods: 0,
            invalid_samples: 0,
            overruns: 0,
            hardware_errors: 0,
            dropped_frames: 0,
        }
    }
}

/// Where the board's settings came from at reset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SettingsSource {
    /// Read back from the board's flash.
    Stored,
    /// Nothing stored: the built-in defaults.
    Defaults,
    /// A stored record was unreadable or refused: the built-in defaults.
    StoredInvalid,
}

/// Who the board is (board → host, in [`Message::Hello`] and in the answer to `Ping`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoardInfo {
    /// [`crate::PROTOCOL_VERSION`] of the board.
    pub protocol_version: u8,
    /// Firmware name and version.
    pub firmware: heapless::String<NAME_CAPACITY>,
    /// Hardware (`rp2040`, `virtual`, …).
    pub hardware: heapless::String<NAME_CAPACITY>,
    /// Where the settings came from at reset.
    pub settings_source: SettingsSource,
}

/// Host → board.
// No allocator to box a `Set`'s changes into: one command is handled at a time, in place.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// Answered with [`Outcome::Pong`].
    Ping,
    /// Answered with [`Outcome::Settings`].
    GetSettings,
    /// Change settings: all of them or, if any is refused, none. Answered with
    /// [`Outcome::Applied`] or [`Outcome::Refused`].
    Set(heapless::Vec<Change, MAX_CHANGES>),
    /// Back to the built-in defaults (stored). Answered with [`Outcome::Applied`].
    RestoreDefaults,
}

/// One change of one setting: the key's position in the board's key table (which both
/// ends take from the same crate, `echolock-board`, for the same protocol version) and the
/// value as text (the text forms of the configuration files: numbers, `true`/`false`, a
/// choice's word). A refusal names the key by name.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Change {
    /// The key's position in the board's key table.
    pub key: u8,
    /// The value (`0.02`).
    pub value: heapless::String<VALUE_CAPACITY>,
}

impl Change {
    /// Key `key` (its position) `= value`, or `None` if the value is longer than
    /// [`VALUE_CAPACITY`].
    pub fn new(key: u8, value: &str) -> Option<Change> {
        Some(Change {
            key,
            value: heapless::String::try_from(value).ok()?,
        })
    }
}

/// Board → host: the answer to the command of sequence number `to_seq`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reply<S> {
    /// Sequence number of the command's frame.
    pub to_seq: u32,
    /// What happened.
    pub outcome: Outcome<S>,
}

/// Result of a command.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Outcome<S> {
    /// Answer to `Ping`.
    Pong(BoardInfo),
    /// Answer to `GetSettings`.
    Settings(S),
    /// The settings now in force.
    Applied {
        /// The settings in force.
        settings: S,
        /// The controller restarted from its initial state (the sampling changed); otherwise
        /// it kept its state with the new coefficients.
        restarted: bool,
        /// The settings were stored and survive a reset.
        stored: bool,
    },
    /// Nothing was changed.
    Refused(Refusal),
}

/// Why a command was refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Refusal {
    /// The setting at fault (one of the board's keys), or `command` for a command the board
    /// does not understand.
    pub key: heapless::String<KEY_CAPACITY>,
    /// What was wrong and what is allowed, in words.
    pub reason: heapless::String<REASON_CAPACITY>,
    /// A computed limit the value had to respect, if any.
    pub limit: Option<f32>,
}

/// `text` cut to the capacity of a heapless string at a character boundary.
pub fn bounded<const N: usize>(text: &str) -> heapless::String<N> {
    let mut s = heapless::String::new();
    for c in text.chars() {
        if s.push(c).is_err() {
            break;
        }
    }
    s
}

/// A `core::fmt::Write` into a bounded string that cuts instead of failing.
pub struct BoundedWriter<'a, const N: usize>(pub &'a mut heapless::String<N>);

impl<const N: usize> core::fmt::Write for BoundedWriter<'_, N> {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        for c in s.chars() {
            if self.0.push(c).is_err() {
                break;
            }
        }
        Ok(())
    }
}

impl Refusal {
    /// A refusal of `key` for `reason` (both cut to capacity).
    pub fn new(key: &str, reason: &str) -> Self {
        Refusal {
            key: bounded(key),
            reason: bounded(reason),
            limit: None,
        }
    }

    /// A refusal whose reason is formatted.
    pub fn formatted(key: &str, reason: core::fmt::Arguments<'_>) -> Self {
        let mut r = heapless::String::new();
        // The writer never fails; it cuts at the capacity.
        let _ = core::fmt::write(&mut BoundedWriter(&mut r), reason);
        Refusal {
            key: bounded(key),
            reason: r,
            limit: None,
        }
    }
}
