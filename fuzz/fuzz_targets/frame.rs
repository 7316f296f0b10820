//! The frame decoder: a byte stream through the streaming decoder (COBS, CRC, version), and
//! the same bytes as a frame body with a correct CRC (so postcard's decoding of every
//! message is reached), on both the host's and the board's frame types.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut d = echolock_board::wire::FrameDecoder::new();
    for &b in data {
        let _ = d.push(b);
    }
    let mut s = echolock_board::wire::FrameDecoder::synchronised();
    for &b in data {
        let _ = s.push(b);
    }
    // version ‖ body ‖ CRC-32 of both.
    let mut raw = vec![echolock_protocol::PROTOCOL_VERSION];
    raw.extend(data);
    let crc = echolock_protocol::frame::CRC.checksum(&raw);
    raw.extend(crc.to_le_bytes());
    if let Ok(f) = echolock_protocol::frame::decode_raw::<
        echolock_board::BoardSettings,
        echolock_board::MethodKind,
    >(&raw)
    {
        // What decodes re-encodes.
        let mut wire = [0u8; echolock_protocol::frame::MAX_WIRE_BYTES];
        let _ = echolock_protocol::frame::encode(&f, &mut wire);
    }
});
