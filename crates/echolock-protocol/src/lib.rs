//! Wire protocol between the echolock board and the host: telemetry from the board,
//! commands to it and its replies, in versioned, numbered, checksummed frames. `no_std`, no
//! allocation; the same code runs in the firmware, the virtual board and the logger.
//!
//! # Conventions (written once, here)
//!
//! * Units are SI with the unit in every name (`amplitude_a`, `phase_rad`, `offset_v`);
//!   detector levels are volts at the board's ADC input; angles in radians with the
//!   controller's conventions (`echolock-core`).
//! * Every sender numbers its own frames `seq = 0, 1, 2, …` (wrapping at 2³²); the board
//!   counts every frame it produces, including the ones it had to drop because the link was
//!   full, so a receiver sees every loss as a jump in `seq`.
//! * A frame the decoder cannot verify is dropped, never guessed at.
//!
//! # Wire format (protocol version 2)
//!
//! A frame on the wire is
//!
//! ```text
//! 0x00 ‖ COBS( version ‖ seq ‖ message ‖ crc32 ) ‖ 0x00
//! ```
//!
//! | field | bytes | encoding |
//! |---|---|---|
//! | delimiter | 1 | `0x00`, also sent *before* each frame so that a receiver joining mid-stream, or after garbage, is in step at the next frame |
//! | `version` | 1 | [`PROTOCOL_VERSION`] = 2, a raw byte (checked before anything else is read) |
//! | `seq` | 1–5 | `u32`, postcard varint (LEB128) |
//! | `message` | 1–~300 | postcard: varint enum index, then the fields in declaration order (`f32` little-endian 4 bytes, `u16`/`u32` varint, `bool` 1 byte, `Option` 1 byte tag, strings and vectors a varint length then the bytes) |
//! | `crc32` | 4 | CRC-32/ISO-HDLC (zlib's) of `version ‖ seq ‖ message`, little-endian |
//! | delimiter | 1 | `0x00` |
//!
//! COBS (consistent overhead byte stuffing) removes every zero from the block, so `0x00`
//! only ever delimits; it adds one byte per 254. Decoded frames are at most
//! [`MAX_FRAME_BYTES`] long.
//!
//! Messages (the enum index is the first byte of `message`):
//!
//! | index | message | direction | content |
//! |---|---|---|---|
//! | 0 | [`Message::Telemetry`] | board → host | [`Telemetry`]: sample index, ADC and DAC codes, method, amplitude (A), error, \|P\|, δ (rad), C (V), locked / holding / valid, periods, invalid samples, overruns, hardware errors, dropped frames |
//! | 1 | [`Message::Hello`] | board → host | [`BoardInfo`], once after reset |
//! | 2 | [`Message::Reply`] | board → host | [`Reply`]: the `seq` of the command it answers and an [`Outcome`]: `Pong`, `Settings`, `Applied { settings, restarted, stored }` or `Refused { key, reason, limit }` |
//! | 3 | [`Message::Command`] | host → board | [`Command`]: `Ping`, `GetSettings`, `Set([Change; ≤ 8])` (each the key's position in the board's key table and the value as text), `RestoreDefaults` |
//!
//! The settings record of `Settings` and `Applied`, and the method kind of the telemetry,
//! are the board's (`echolock-board`: the controller's settings from `echolock-core` plus
//! the board's own), so the protocol is generic over them: `Frame<S, M>`. Version 2 (this
//! one) carries changes as a key position and a text value, and the record as the board
//! defines it; version 1 had a fixed table of 28 typed settings.
//!
//! A `Set` is applied whole or not at all: the board validates the complete new settings
//! before it uses any. An intact frame whose message the board does not know (a newer host)
//! is answered `Refused { key: "command" }`.
//!
//! # Decoding
//!
//! [`FrameDecoder`] takes bytes one at a time and returns a frame or a [`DecodeError`] at each
//! delimiter. Bytes between two delimiters that are not a valid frame (bit errors, garbage,
//! a frame cut short) are reported and dropped; the next frame decodes normally. A corrupted
//! frame passes the CRC with probability 2⁻³².
//!
//! ```
//! use echolock_protocol::{encode, Command, Frame, FrameDecoder, Message, MAX_WIRE_BYTES};
//! // A board whose settings record is one number and whose method kind is a byte.
//! let frame: Frame<f32, u8> = Frame { seq: 7, message: Message::Command(Command::Ping) };
//! let mut wire = [0u8; MAX_WIRE_BYTES];
//! let n = encode(&frame, &mut wire).unwrap();
//! let mut decoder = FrameDecoder::<f32, u8>::synchronised();
//! let got: Vec<_> = wire[..n].iter().filter_map(|&b| decoder.push(b)).collect();
//! assert_eq!(got, vec![Ok(frame)]);
//! ```
#![no_std]

pub mod cobs;
pub mod frame;
pub mod message;

/// Version of the wire format this crate speaks (the first byte of every frame).
pub const PROTOCOL_VERSION: u8 = 2;

pub use frame::{
    CRC, DecodeError, EncodeError, FrameDecoder, MAX_FRAME_BYTES, MAX_WIRE_BYTES, decode_raw,
    encode,
};
pub use message::{
    BoardInfo, Change, Command, Frame, MAX_CHANGES, Message, Outcome, Refusal, Reply,
    SettingsSource, Telemetry, VALUE_CAPACITY, bounded,
};
