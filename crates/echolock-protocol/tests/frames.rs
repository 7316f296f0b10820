//! Frames round-trip; the decoder survives anything; a corrupted stream loses only the
//! damaged frames and never yields a frame that was not sent.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_protocol::{
    BoardInfo, CRC, Change, Command, DecodeError, MAX_CHANGES, MAX_WIRE_BYTES, Outcome,
    PROTOCOL_VERSION, Refusal, Reply, SettingsSource, Telemetry, bounded, cobs, decode_raw, encode,
};
use echolock_protocol::{EncodeError, MAX_FRAME_BYTES};
use proptest::prelude::*;

fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        any::<f32>(),
        -10.0f32..10.0,
        Just(f32::INFINITY),
        Just(f32::NEG_INFINITY)
    ]
}

/// A board's settings record, as the protocol sees it: anything serde can write (the real
/// one is `echolock_board::BoardSettings`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct Record {
    rate_hz: f32,
    periods: u32,
    enabled: bool,
    word: heapless::String<16>,
    optional: Option<f32>,
}

/// A board's method kind.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
enum Method {
    First,
    Second,
}

type Frame = echolock_protocol::Frame<Record, Method>;
type Message = echolock_protocol::Message<Record, Method>;
type FrameDecoder = echolock_protocol::FrameDecoder<Record, Method>;

fn any_change() -> impl Strategy<Value = Change> {
    (any::<u8>(), "[ -~]{0,16}").prop_map(|(k, v): (u8, String)| Change::new(k, &v).unwrap())
}

fn any_settings() -> impl Strategy<Value = Record> {
    (
        any_f32(),
        any::<u32>(),
        any::<bool>(),
        any_text::<16>(),
        proptest::option::of(any_f32()),
    )
        .prop_map(|(rate_hz, periods, enabled, word, optional)| Record {
            rate_hz,
            periods,
            enabled,
            word,
            optional,
        })
}

fn any_text<const N: usize>() -> impl Strategy<Value = heapless::String<N>> {
    ".{0,60}".prop_map(|t: String| bounded::<N>(&t))
}

fn any_message() -> impl Strategy<Value = Message> {
    let telemetry = (
        any::<u32>(),
        any::<u16>(),
        any::<u16>(),
        any_f32(),
        any_f32(),
        any::<[bool; 3]>(),
        any::<[u32; 4]>(),
    )
        .prop_map(|(i, a, d, x, y, f, n)| {
            Message::Telemetry(Telemetry {
                sample_index: i,
                adc_code: a,
                dac_code: d,
                method: if f[0] {
                    Some(Method::First)
                } else if f[1] {
                    Some(Method::Second)
                } else {
                    None
                },
                amplitude_a: x,
                error: y,
                polarisation: x,
                phase_rad: y,
                offset_v: x,
                locked: f[0],
                holding: f[1],
                valid: f[2],
                periods: n[0],
                invalid_samples: n[1],
                overruns: n[2],
                hardware_errors: n[0] ^ n[1],
                dropped_frames: n[3],
            })
        });
    let info = || {
        (any::<u8>(), any_text(), any_text()).prop_map(|(v, f, h)| BoardInfo {
            protocol_version: v,
            firmware: f,
            hardware: h,
            settings_source: SettingsSource::StoredInvalid,
        })
    };
    let command = prop_oneof![
        Just(Command::Ping),
        Just(Command::GetSettings),
        Just(Command::RestoreDefaults),
        proptest::collection::vec(any_change(), 0..=MAX_CHANGES)
            .prop_map(|v| Command::Set(heapless::Vec::from_slice(&v).unwrap())),
    ];
    let outcome = prop_oneof![
        info().prop_map(Outcome::Pong),
        any_settings().prop_map(Outcome::Settings),
        (any_settings(), any::<bool>(), any::<bool>()).prop_map(|(settings, restarted, stored)| {
            Outcome::Applied {
                settings,
                restarted,
                stored,
            }
        }),
        (any_text(), any_text(), proptest::option::of(any_f32()))
            .prop_map(|(key, reason, limit)| { Outcome::Refused(Refusal { key, reason, limit }) }),
    ];
    prop_oneof![
        telemetry,
        info().prop_map(Message::Hello),
        (any::<u32>(), outcome)
            .prop_map(|(to_seq, outcome)| Message::Reply(Reply { to_seq, outcome })),
        command.prop_map(Message::Command),
    ]
}

/// Bitwise equality (NaN payloads included), through the encoding.
fn same(a: &Frame, b: &Frame) -> bool {
    let mut x = [0u8; MAX_WIRE_BYTES];
    let mut y = [0u8; MAX_WIRE_BYTES];
    let n = encode(a, &mut x).unwrap();
    let m = encode(b, &mut y).unwrap();
    x[..n] == y[..m]
}

fn decode_all(decoder: &mut FrameDecoder, bytes: &[u8]) -> Vec<Result<Frame, DecodeError>> {
    bytes.iter().filter_map(|&b| decoder.push(b)).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn every_frame_round_trips(seq in any::<u32>(), message in any_message()) {
        let frame = Frame { seq, message };
        let mut wire = [0u8; MAX_WIRE_BYTES];
        let n = encode(&frame, &mut wire).unwrap();
        prop_assert!(n <= MAX_WIRE_BYTES);
        prop_assert_eq!(wire[0], 0);
        prop_assert_eq!(wire[n - 1], 0);
        prop_assert!(!wire[1..n - 1].contains(&0));
        let got = decode_all(&mut FrameDecoder::synchronised(), &wire[..n]);
        prop_assert_eq!(got.len(), 1);
        let back = got[0].clone().unwrap();
        prop_assert!(same(&back, &frame), "{:?} != {:?}", back, frame);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
        let mut d = FrameDecoder::new();
        for r in decode_all(&mut d, &bytes) {
            // Random bytes passing a CRC-32 is a 2⁻³² event per block.
            prop_assert!(r.is_err());
        }
        prop_assert!(d.pending() <= MAX_WIRE_BYTES);
        let _ = decode_raw::<Record, Method>(&bytes);
    }

    #[test]
    fn a_frame_after_garbage_decodes(
        garbage in proptest::collection::vec(any::<u8>(), 0..700),
        seq in any::<u32>(),
        message in any_message(),
    ) {
        let frame = Frame { seq, message };
        let mut wire = [0u8; MAX_WIRE_BYTES];
        let n = encode(&frame, &mut wire).unwrap();
        let mut stream = garbage.clone();
        stream.extend_from_slice(&wire[..n]);
        let got = decode_all(&mut FrameDecoder::new(), &stream);
        let last = got.last().unwrap().clone().unwrap();
        prop_assert!(same(&last, &frame));
        prop_assert!(got[..got.len() - 1].iter().all(|r| r.is_err()));
    }
}

/// `version ‖ payload ‖ CRC`, framed: an intact frame with arbitrary content.
fn framed(payload: &[u8]) -> Vec<u8> {
    let mut raw = vec![PROTOCOL_VERSION];
    raw.extend_from_slice(payload);
    raw.extend_from_slice(&CRC.checksum(&raw).to_le_bytes());
    let mut wire = vec![0u8; cobs::max_encoded_len(raw.len()) + 2];
    let n = cobs::encode(&raw, &mut wire[1..]).unwrap();
    wire.truncate(n + 2);
    wire[n + 1] = 0;
    wire
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2048))]

    /// Arbitrary content behind a *valid* CRC reaches the message decoder (postcard): it
    /// must come out as a frame or a named error, never a panic, whatever the bytes.
    #[test]
    fn arbitrary_payloads_behind_a_valid_crc_never_panic(
        payload in proptest::collection::vec(any::<u8>(), 0..300),
    ) {
        let got = decode_all(&mut FrameDecoder::synchronised(), &framed(&payload));
        prop_assert!(got.len() <= 1);
        for r in got {
            match r {
                Ok(f) => {
                    // Whatever decoded re-encodes to a frame that decodes to itself.
                    let mut wire = [0u8; MAX_WIRE_BYTES];
                    if let Ok(n) = encode(&f, &mut wire) {
                        let again = decode_all(&mut FrameDecoder::synchronised(), &wire[..n]);
                        prop_assert!(same(again[0].as_ref().unwrap(), &f));
                    }
                }
                Err(e) => prop_assert!(
                    matches!(e, DecodeError::Malformed | DecodeError::UnknownMessage { .. } | DecodeError::TooShort | DecodeError::TooLong),
                    "{e:?}"
                ),
            }
        }
    }

    /// Valid frames with random damage (bit flips, insertions, deletions, truncation): every
    /// block the decoder accepts is exactly a frame that was sent.
    #[test]
    fn mutated_frames_are_never_accepted_changed(
        seq in any::<u32>(),
        message in any_message(),
        edits in proptest::collection::vec((0usize..400, any::<u8>(), 0u8..4), 1..6),
    ) {
        let frame = Frame { seq, message };
        let mut wire = [0u8; MAX_WIRE_BYTES];
        let n = encode(&frame, &mut wire).unwrap();
        let mut bytes = wire[..n].to_vec();
        for (at, value, kind) in edits {
            let at = at % bytes.len();
            match kind {
                0 => bytes[at] ^= value | 1,
                1 => bytes.insert(at, value),
                2 => { bytes.remove(at); }
                _ => bytes.truncate(at.max(1)),
            }
            if bytes.is_empty() { bytes.push(0); }
        }
        for f in decode_all(&mut FrameDecoder::synchronised(), &bytes).into_iter().flatten() {
            prop_assert!(same(&f, &frame), "a damaged frame was accepted: {:?}", f);
        }
    }
}

#[test]
fn intact_frames_of_another_version_or_kind_are_named() {
    let decode = |raw: &[u8]| decode_raw::<Record, Method>(raw);
    // Version 1 (the fixed settings table before the settings were defined once).
    let mut raw = vec![1u8, 5, 3, 0];
    raw.extend_from_slice(&CRC.checksum(&raw).to_le_bytes());
    assert_eq!(decode(&raw), Err(DecodeError::Version(1)));
    // Version 2, seq 300, message index 9 (no such message).
    let mut raw = vec![2u8, 0xAC, 0x02, 9];
    raw.extend_from_slice(&CRC.checksum(&raw).to_le_bytes());
    assert_eq!(decode(&raw), Err(DecodeError::UnknownMessage { seq: 300 }));
    // Trailing bytes after a valid message are refused too.
    let mut raw = vec![2u8, 1, 3, 0, 0xEE];
    raw.extend_from_slice(&CRC.checksum(&raw).to_le_bytes());
    assert_eq!(decode(&raw), Err(DecodeError::UnknownMessage { seq: 1 }));
}

/// The documented CRC is CRC-32/ISO-HDLC (zlib's): its check value over "123456789".
#[test]
fn the_crc_is_crc32_iso_hdlc() {
    assert_eq!(CRC.checksum(b"123456789"), 0xCBF4_3926);
}

/// A frame byte for byte against the wire-format table: `0x00 ‖ COBS(version 2 ‖ seq 7 ‖
/// Command (3) ‖ Ping (0) ‖ CRC-32 LE) ‖ 0x00`.
#[test]
fn a_ping_frame_byte_for_byte() {
    let frame = Frame {
        seq: 7,
        message: Message::Command(Command::Ping),
    };
    let mut wire = [0u8; MAX_WIRE_BYTES];
    let n = encode(&frame, &mut wire).unwrap();
    let raw = [2u8, 7, 3, 0];
    let crc = CRC.checksum(&raw).to_le_bytes();
    let mut plain = raw.to_vec();
    plain.extend_from_slice(&crc);
    // COBS: the zero (Ping's index) splits the block into [2, 7, 3] and the CRC.
    let mut expect = vec![0u8, 4, 2, 7, 3];
    let tail: Vec<u8> = crc.to_vec();
    assert!(!tail.contains(&0), "this CRC has no zero byte");
    expect.push(tail.len() as u8 + 1);
    expect.extend_from_slice(&tail);
    expect.push(0);
    assert_eq!(&wire[..n], &expect[..]);
}

/// xorshift64*: a fixed-seed generator for the corruption test.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn uniform(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn telemetry(i: u32) -> Frame {
    Frame {
        seq: i,
        message: Message::Telemetry(Telemetry {
            sample_index: i * 10,
            adc_code: (i * 37 % 4096) as u16,
            dac_code: (i * 91 % 4096) as u16,
            method: Some(Method::First),
            amplitude_a: 0.55 + 1e-4 * (i % 100) as f32,
            error: -1e-3,
            polarisation: 0.36,
            phase_rad: 0.4,
            offset_v: 1.2,
            locked: i % 3 == 0,
            holding: false,
            valid: true,
            periods: i / 20,
            invalid_samples: 0,
            overruns: 0,
            hardware_errors: 0,
            dropped_frames: 0,
        }),
    }
}

/// Bit errors at 10⁻³ per byte plus bursts of inserted garbage: no corrupted frame is
/// accepted, every intact frame is, and the decoder is back in step at the next frame.
#[test]
fn corrupted_stream_loses_only_damaged_frames() {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let frames = 200_000u32;
    let mut stream = Vec::new();
    let mut damaged = vec![false; frames as usize];
    let mut bit_errors = 0u64;
    let mut garbage_bursts = 0u64;
    let mut wire = [0u8; MAX_WIRE_BYTES];
    for i in 0..frames {
        let n = encode(&telemetry(i), &mut wire).unwrap();
        for &b in &wire[..n] {
            let mut b = b;
            if rng.uniform() < 1e-3 {
                b ^= 1 << (rng.next() % 8);
                bit_errors += 1;
                damaged[i as usize] = true;
            }
            stream.push(b);
        }
        if rng.uniform() < 2e-3 {
            // Garbage between frames, zeros included (e.g. a glitch on the line).
            let len = 1 + rng.next() % 64;
            for _ in 0..len {
                stream.push(rng.next() as u8);
            }
            garbage_bursts += 1;
        }
    }
    let mut d = FrameDecoder::synchronised();
    let mut accepted = vec![false; frames as usize];
    let mut errors = 0u64;
    for &b in &stream {
        match d.push(b) {
            Some(Ok(f)) => {
                assert!(f.seq < frames, "a frame that was never sent: {f:?}");
                assert!(
                    same(&f, &telemetry(f.seq)),
                    "corrupted frame {} accepted",
                    f.seq
                );
                assert!(!accepted[f.seq as usize], "frame {} twice", f.seq);
                accepted[f.seq as usize] = true;
            }
            Some(Err(e)) => {
                assert!(
                    e.is_corruption()
                        || matches!(e, DecodeError::Version(_))
                        || matches!(e, DecodeError::UnknownMessage { .. })
                        || e == DecodeError::Malformed,
                    "{e:?}"
                );
                errors += 1;
            }
            None => {}
        }
    }
    let lost = accepted.iter().filter(|a| !**a).count();
    let damaged_count = damaged.iter().filter(|d| **d).count();
    eprintln!(
        "{frames} frames, {bit_errors} bit errors, {garbage_bursts} garbage bursts: \
         {damaged_count} damaged, {lost} lost, {errors} errors counted"
    );
    assert!(bit_errors > 5_000 && garbage_bursts > 100);
    // Every frame has a delimiter of its own on both sides, so a damaged frame (or garbage
    // glued to it) costs that frame only: the decoder is in step again at the next one.
    for i in 0..frames as usize {
        assert_eq!(accepted[i], !damaged[i], "frame {i}");
    }
    assert_eq!(lost, damaged_count);
    assert!(errors as usize >= damaged_count, "errors not counted");
}

/// The shortest frame is version, a one-byte `seq`, a one-byte message and the CRC: 7
/// bytes. Anything shorter is `TooShort` even with a valid CRC; 7 bytes are read.
#[test]
fn frames_shorter_than_seven_bytes_are_too_short() {
    let decode = |raw: &[u8]| decode_raw::<Record, Method>(raw);
    for len in 0..7usize {
        let mut raw: Vec<u8> = [2u8, 5, 9][..len.saturating_sub(4).min(3)].to_vec();
        if len >= 4 {
            raw.extend_from_slice(&CRC.checksum(&raw).to_le_bytes());
        } else {
            raw.resize(len, 0x11);
        }
        assert_eq!(raw.len(), len);
        assert_eq!(decode(&raw), Err(DecodeError::TooShort), "{len} bytes");
    }
    let mut raw = vec![2u8, 5, 9];
    raw.extend_from_slice(&CRC.checksum(&raw).to_le_bytes());
    assert_eq!(decode(&raw), Err(DecodeError::UnknownMessage { seq: 5 }));
}

/// A settings record of `len` bytes, for frames of a chosen length.
type Blob = heapless::Vec<u8, 400>;

/// `Reply { to_seq: 1, Settings(blob) }` with a blob of `len` bytes `0x55`, and its raw
/// frame as the wire-format table spells it: version 2, seq (one byte), Reply (2), to_seq 1,
/// Settings (1), the length as a two-byte varint, the bytes, the CRC: `len + 11` bytes (for
/// 128 ≤ len < 16384). The `seq` is chosen so that no byte of the CRC is zero: the frame then
/// has no zero at all and COBS adds its largest overhead.
fn blob_frame(len: usize) -> (echolock_protocol::Frame<Blob, Method>, Vec<u8>) {
    assert!((128..16384).contains(&len));
    let blob: Blob = core::iter::repeat_n(0x55, len).collect();
    for seq in 1..100u8 {
        let mut raw = vec![2, seq, 2, 1, 1, (len as u8 & 0x7F) | 0x80, (len >> 7) as u8];
        raw.extend_from_slice(&blob);
        let crc = CRC.checksum(&raw).to_le_bytes();
        raw.extend_from_slice(&crc);
        if !raw.contains(&0) {
            assert_eq!(raw.len(), len + 11);
            let frame = echolock_protocol::Frame {
                seq: seq.into(),
                message: echolock_protocol::Message::Reply(Reply {
                    to_seq: 1,
                    outcome: Outcome::Settings(blob),
                }),
            };
            return (frame, raw);
        }
    }
    unreachable!("some seq below 100 has a CRC without zero bytes")
}

/// The largest frame, `MAX_FRAME_BYTES` raw bytes without a zero, is `MAX_WIRE_BYTES` on the
/// wire (320 + one COBS code per 254 bytes + the final code + two delimiters = 324), fits an
/// output buffer of exactly that size (not one byte less) and decodes; one raw byte more is
/// refused by the encoder, and by the decoder when it arrives anyway.
#[test]
fn the_largest_frame_fits_exactly() {
    assert_eq!(MAX_FRAME_BYTES, 320);
    let (frame, raw) = blob_frame(MAX_FRAME_BYTES - 11);
    assert_eq!(raw.len(), MAX_FRAME_BYTES);
    let mut wire = vec![0u8; MAX_WIRE_BYTES];
    let n = encode(&frame, &mut wire).unwrap();
    assert_eq!((n, MAX_WIRE_BYTES), (324, 324));
    // Byte for byte: the raw frame between the delimiters.
    let mut block = wire[1..n - 1].to_vec();
    let k = cobs::decode_in_place(&mut block).unwrap();
    assert_eq!(&block[..k], &raw[..]);
    let mut short = vec![0u8; MAX_WIRE_BYTES - 1];
    assert_eq!(encode(&frame, &mut short), Err(EncodeError::TooLong));
    let mut d = echolock_protocol::FrameDecoder::<Blob, Method>::synchronised();
    let got: Vec<_> = wire[..n].iter().filter_map(|&b| d.push(b)).collect();
    assert_eq!(got, vec![Ok(frame)]);

    let (frame, raw) = blob_frame(MAX_FRAME_BYTES - 10);
    assert_eq!(
        encode(&frame, &mut vec![0u8; 1000]),
        Err(EncodeError::TooLong)
    );
    // Sent anyway (a peer with a larger limit): 321 decoded bytes, intact, are refused.
    let mut block = vec![0u8; cobs::max_encoded_len(raw.len())];
    let m = cobs::encode(&raw, &mut block).unwrap();
    let mut d = echolock_protocol::FrameDecoder::<Blob, Method>::synchronised();
    let got: Vec<_> = block[..m]
        .iter()
        .chain(&[0u8])
        .filter_map(|&b| d.push(b))
        .collect();
    assert_eq!(got, vec![Err(DecodeError::TooLong)]);
}

/// `pending` counts the bytes of the open block: up to the buffer's size, then it stays
/// there (the block is over-long), and back to 0 at a delimiter.
#[test]
fn pending_counts_the_open_block() {
    let mut d = FrameDecoder::synchronised();
    assert_eq!(d.pending(), 0);
    for k in 1..=MAX_WIRE_BYTES + 5 {
        assert_eq!(decode_all(&mut d, &[0x42]), vec![]);
        assert_eq!(d.pending(), k.min(MAX_WIRE_BYTES));
    }
    assert_eq!(decode_all(&mut d, &[0]), vec![Err(DecodeError::TooLong)]);
    assert_eq!(d.pending(), 0);
}

/// The errors' messages, as the logger prints them.
#[test]
fn decode_errors_say_what_happened() {
    let text = |e: DecodeError| e.to_string();
    assert_eq!(text(DecodeError::Crc), "CRC mismatch");
    assert_eq!(text(DecodeError::TooLong), "frame longer than 320 bytes");
    assert_eq!(
        text(DecodeError::Version(1)),
        "protocol version 1 (this side speaks version 2)"
    );
    assert_eq!(
        text(DecodeError::UnknownMessage { seq: 9 }),
        "unknown message in frame 9"
    );
}

/// Texts are cut to capacity at a character boundary: never a partial UTF-8 sequence.
#[test]
fn texts_are_cut_at_a_character() {
    assert_eq!(bounded::<8>("ping").as_str(), "ping");
    // "é" is two bytes: "hé" is 3, and the "l" that would make 4 of a 3-byte string is cut.
    assert_eq!(bounded::<3>("héllo").as_str(), "hé");
    assert_eq!(bounded::<2>("hé").as_str(), "h");
    let r = Refusal::formatted("gain", format_args!("{} above {:.1}", 7, 2.5));
    assert_eq!((r.key.as_str(), r.reason.as_str()), ("gain", "7 above 2.5"));
    assert_eq!(r.limit, None);
    let long = "ü".repeat(100); // 200 bytes
    let r = Refusal::formatted("k", format_args!("{long}"));
    assert_eq!(r.reason.len(), 160);
    assert_eq!(r.reason.as_str(), "ü".repeat(80));
    let r = Refusal::new(&"x".repeat(50), &long);
    assert_eq!((r.key.len(), r.reason.len()), (40, 160));
}

/// Corruption (a damaged block: length, COBS, CRC) is told apart from intact frames that are
/// not understood and from the partial frame before the first delimiter: the logger counts
/// only the first kind as link errors.
#[test]
fn corruption_is_told_apart_from_frames_not_understood() {
    for e in [
        DecodeError::TooLong,
        DecodeError::Cobs,
        DecodeError::TooShort,
        DecodeError::Crc,
    ] {
        assert!(e.is_corruption(), "{e:?}");
    }
    for e in [
        DecodeError::Unsynchronised,
        DecodeError::Version(1),
        DecodeError::Malformed,
        DecodeError::UnknownMessage { seq: 3 },
    ] {
        assert!(!e.is_corruption(), "{e:?}");
    }
}
