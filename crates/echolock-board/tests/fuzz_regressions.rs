//! Every input the `frame` fuzzer ever crashed on (`fuzz/regressions/frame/`), replayed as
//! the fuzz target runs it: through the streaming decoder, and as a frame body with a good
//! CRC.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

#[test]
fn frame_regressions() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/frame");
    for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        {
            continue;
        }
        let data = std::fs::read(&p).unwrap();
        let mut d = echolock_board::wire::FrameDecoder::new();
        for &b in &data {
            let _ = d.push(b);
        }
        let mut raw = vec![echolock_protocol::PROTOCOL_VERSION];
        raw.extend(&data);
        let crc = echolock_protocol::frame::CRC.checksum(&raw);
        raw.extend(crc.to_le_bytes());
        if let Ok(f) = echolock_protocol::frame::decode_raw::<
            echolock_board::BoardSettings,
            echolock_board::MethodKind,
        >(&raw)
        {
            let mut wire = [0u8; echolock_protocol::frame::MAX_WIRE_BYTES];
            let _ = echolock_protocol::frame::encode(&f, &mut wire);
        }
    }
}
