//! Framing: `0x00 ‖ COBS(version ‖ postcard(seq, message) ‖ CRC-32) ‖ 0x00`, and the
//! streaming decoder that finds frames in a byte stream, resynchronising at every `0x00`.

use crate::PROTOCOL_VERSION;
use crate::cobs;
use crate::message::{Frame, Message};
use core::marker::PhantomData;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// CRC-32 (ISO-HDLC: the Ethernet / zlib CRC, reflected, init and xor-out `0xFFFF_FFFF`).
pub const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Largest decoded frame: version, postcard body and CRC (bytes).
pub const MAX_FRAME_BYTES: usize = 320;
/// Largest frame on the wire, with COBS overhead and both delimiters (bytes).
pub const MAX_WIRE_BYTES: usize = cobs::max_encoded_len(MAX_FRAME_BYTES) + 2;

/// Why a frame could not be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EncodeError {
    /// The message does not fit [`MAX_FRAME_BYTES`] or the output buffer.
    TooLong,
}

/// Encode `frame` for the wire into `out` (at least [`MAX_WIRE_BYTES`] long to be safe);
/// returns the number of bytes written, delimiters included.
pub fn encode<S: Serialize, M: Serialize>(
    frame: &Frame<S, M>,
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    let mut raw = [0u8; MAX_FRAME_BYTES];
    raw[0] = PROTOCOL_VERSION;
    let body_len = postcard::to_slice(frame, &mut raw[1..MAX_FRAME_BYTES - 4])
        .map_err(|_| EncodeError::TooLong)?
        .len();
    let n = 1 + body_len;
    let crc = CRC.checksum(&raw[..n]);
    raw[n..n + 4].copy_from_slice(&crc.to_le_bytes());
    let n = n + 4;
    if out.len() < cobs::max_encoded_len(n) + 2 {
        return Err(EncodeError::TooLong);
    }
    out[0] = 0;
    let m = cobs::encode(&raw[..n], &mut out[1..]).ok_or(EncodeError::TooLong)?;
    out[1 + m] = 0;
    Ok(m + 2)
}

/// Why the bytes between two delimiters are not a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// Bytes before the first delimiter the decoder saw: the tail of a frame it joined in
    /// the middle of (not an error of the link).
    Unsynchronised,
    /// Longer than any frame: discarded up to the next delimiter.
    TooLong,
    /// Not valid COBS.
    Cobs,
    /// Shorter than version + sequence number + CRC.
    TooShort,
    /// The CRC does not match: a corrupted frame.
    Crc,
    /// Intact, but of a protocol version this decoder does not speak.
    Version(u8),
    /// Intact (CRC good) but the header cannot be read.
    Malformed,
    /// Intact with a readable sequence number, but a message this decoder does not know
    /// (a newer peer, or a command this board does not have).
    UnknownMessage {
        /// Sequence number of the frame, so that a refusal can answer it.
        seq: u32,
    },
}

impl DecodeError {
    /// A corrupted frame (CRC, COBS, length), as opposed to an intact frame that was not
    /// understood or the first partial frame.
    pub fn is_corruption(&self) -> bool {
        matches!(
            self,
            DecodeError::TooLong | DecodeError::Cobs | DecodeError::TooShort | DecodeError::Crc
        )
    }
}

impl core::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            DecodeError::Unsynchronised => f.write_str("bytes before the first frame delimiter"),
            DecodeError::TooLong => write!(f, "frame longer than {MAX_FRAME_BYTES} bytes"),
            DecodeError::Cobs => f.write_str("invalid COBS encoding"),
            DecodeError::TooShort => f.write_str("frame too short"),
            DecodeError::Crc => f.write_str("CRC mismatch"),
            DecodeError::Version(v) => write!(
                f,
                "protocol version {v} (this side speaks version {PROTOCOL_VERSION})"
            ),
            DecodeError::Malformed => f.write_str("unreadable frame header"),
            DecodeError::UnknownMessage { seq } => write!(f, "unknown message in frame {seq}"),
        }
    }
}

/// Decode one frame from its decoded bytes (`version ‖ body ‖ CRC`, without COBS).
pub fn decode_raw<S: DeserializeOwned, M: DeserializeOwned>(
    raw: &[u8],
) -> Result<Frame<S, M>, DecodeError> {
    if raw.len() < 1 + 1 + 1 + 4 {
        return Err(DecodeError::TooShort);
    }
    let (payload, crc_bytes) = raw.split_at(raw.len() - 4);
    let crc = u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
    if CRC.checksum(payload) != crc {
        return Err(DecodeError::Crc);
    }
    if payload[0] != PROTOCOL_VERSION {
        return Err(DecodeError::Version(payload[0]));
    }
    let body = &payload[1..];
    let (seq, rest) = postcard::take_from_bytes::<u32>(body).map_err(|_| DecodeError::Malformed)?;
    match postcard::take_from_bytes::<Message<S, M>>(rest) {
        Ok((message, [])) => Ok(Frame { seq, message }),
        _ => Err(DecodeError::UnknownMessage { seq }),
    }
}

/// Streaming decoder: feed it bytes as they arrive, one at a time; it returns a result at
/// every delimiter that closes a non-empty block. It holds one frame's worth of bytes, never
/// allocates and never panics, whatever it is fed: a damaged or over-long block is reported
/// and dropped, and decoding starts afresh after the next `0x00`.
///
/// `S` and `M` are the board's settings record and method kind (see [`crate::message`]).
#[derive(Clone, Debug)]
pub struct FrameDecoder<S, M> {
    buf: [u8; MAX_WIRE_BYTES],
    len: usize,
    overflow: bool,
    synchronised: bool,
    frames: PhantomData<fn() -> Frame<S, M>>,
}

impl<S: DeserializeOwned, M: DeserializeOwned> Default for FrameDecoder<S, M> {
    fn default() -> Self {
        Self::new()
    }
}

impl<S: DeserializeOwned, M: DeserializeOwned> FrameDecoder<S, M> {
    /// A decoder that treats the bytes before the first delimiter as
    /// [`DecodeError::Unsynchronised`] (it may have joined the stream inside a frame).
    pub const fn new() -> Self {
        FrameDecoder {
            buf: [0; MAX_WIRE_BYTES],
            len: 0,
            overflow: false,
            synchronised: false,
            frames: PhantomData,
        }
    }

    /// A decoder that knows it starts at a frame boundary (e.g. on a fresh link).
    pub const fn synchronised() -> Self {
        let mut d = Self::new();
        d.synchronised = true;
        d
    }

    /// Feed one byte. `None` until a delimiter closes a non-empty block.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame<S, M>, DecodeError>> {
        if byte != 0 {
            if self.len < self.buf.len() {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            return None;
        }
        let len = core::mem::replace(&mut self.len, 0);
        let overflow = core::mem::replace(&mut self.overflow, false);
        let was_synchronised = core::mem::replace(&mut self.synchronised, true);
        if len == 0 && !overflow {
            return None;
        }
        if !was_synchronised {
            return Some(Err(DecodeError::Unsynchronised));
        }
        if overflow {
            return Some(Err(DecodeError::TooLong));
        }
        let block = &mut self.buf[..len];
        let n = match cobs::decode_in_place(block) {
            Ok(n) => n,
            Err(_) => return Some(Err(DecodeError::Cobs)),
        };
        if n > MAX_FRAME_BYTES {
            return Some(Err(DecodeError::TooLong));
        }
        Some(decode_raw(&block[..n]))
    }

    /// Bytes held of a frame not yet closed.
    pub fn pending(&self) -> usize {
        self.len
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{Command, Frame, Message};

    /// The CRC the protocol table documents, CRC-32/ISO-HDLC: its check value (the CRC of
    /// the ASCII digits "123456789", from the CRC catalogue; zlib's `crc32` gives the same).
    #[test]
    fn the_crc_is_crc32_iso_hdlc() {
        assert_eq!(CRC.checksum(b"123456789"), 0xCBF4_3926);
        assert_eq!(CRC.checksum(b""), 0);
    }

    /// A frame byte for byte as the protocol table in the crate's documentation spells it:
    /// `Ping` (Command = message 3, Ping = command 0) with seq 7 is the raw block
    /// `02 07 03 00` and its CRC `d1 52 2f a5` (little-endian `0xa52f52d1`, computed with
    /// Python's `zlib.crc32`), COBS-encoded between delimiters.
    #[test]
    fn a_frame_byte_for_byte() {
        let frame: Frame<f32, u8> = Frame {
            seq: 7,
            message: Message::Command(Command::Ping),
        };
        let mut wire = [0u8; crate::MAX_WIRE_BYTES];
        let n = crate::encode(&frame, &mut wire).unwrap();
        assert_eq!(
            &wire[..n],
            &[
                0x00, 0x04, 0x02, 0x07, 0x03, 0x05, 0xd1, 0x52, 0x2f, 0xa5, 0x00
            ]
        );
    }
}
