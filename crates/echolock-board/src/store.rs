//! The settings record kept in non-volatile storage:
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `ELKS` |
//! | 1 | record version (1) |
//! | 2 | length `n` of the body, little-endian |
//! | n | postcard of [`BoardSettings`] |
//! | 4 | CRC-32/ISO-HDLC of everything before, little-endian |
//!
//! An erased area (all `0xFF`), a bad CRC or a body that does not decode are reported, and
//! the board falls back to its defaults; a record is only ever used after the whole of it
//! has been validated like a command.

use crate::hardware::SettingsStore;
use crate::settings::BoardSettings;
use echolock_protocol::CRC;

/// Bytes reserved for the record.
pub const RECORD_CAPACITY: usize = 256;
const MAGIC: [u8; 4] = *b"ELKS";
/// Version 2: the settings record as `echolock-board` defines it (protocol version 2).
const RECORD_VERSION: u8 = 2;
const HEADER: usize = 7;

/// Why no settings could be read back.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordError {
    /// Nothing stored (erased).
    Empty,
    /// Something is stored but it is not an intact record of this version.
    Corrupt,
    /// The store could not be read.
    Unreadable,
}

/// Encode `settings` as a record; returns the buffer and the record's length.
pub fn encode_record(settings: &BoardSettings) -> Option<([u8; RECORD_CAPACITY], usize)> {
    let mut buf = [0xFFu8; RECORD_CAPACITY];
    buf[..4].copy_from_slice(&MAGIC);
    buf[4] = RECORD_VERSION;
    let n = postcard::to_slice(settings, &mut buf[HEADER..RECORD_CAPACITY - 4])
        .ok()?
        .len();
    buf[5..7].copy_from_slice(&(n as u16).to_le_bytes());
    let end = HEADER + n;
    let crc = CRC.checksum(&buf[..end]);
    buf[end..end + 4].copy_from_slice(&crc.to_le_bytes());
    Some((buf, end + 4))
}

/// Decode a record from the stored bytes.
pub fn decode_record(bytes: &[u8]) -> Result<BoardSettings, RecordError> {
    if bytes.iter().all(|&b| b == 0xFF) {
        return Err(RecordError::Empty);
    }
    if bytes.len() < HEADER + 4 || bytes[..4] != MAGIC || bytes[4] != RECORD_VERSION {
        return Err(RecordError::Corrupt);
    }
    let n = u16::from_le_bytes([bytes[5], bytes[6]]) as usize;
    let end = HEADER + n;
    if end + 4 > bytes.len() {
        return Err(RecordError::Corrupt);
    }
    let crc = u32::from_le_bytes([bytes[end], bytes[end + 1], bytes[end + 2], bytes[end + 3]]);
    if CRC.checksum(&bytes[..end]) != crc {
        return Err(RecordError::Corrupt);
    }
    match postcard::from_bytes::<BoardSettings>(&bytes[HEADER..end]) {
        Ok(s) => Ok(s),
        Err(_) => Err(RecordError::Corrupt),
    }
}

/// Read the record from `store`.
pub fn load<S: SettingsStore>(store: &mut S) -> Result<BoardSettings, RecordError> {
    let mut buf = [0u8; RECORD_CAPACITY];
    store.read(&mut buf).map_err(|_| RecordError::Unreadable)?;
    decode_record(&buf)
}

/// Write `settings` to `store`; true on success.
pub fn save<S: SettingsStore>(store: &mut S, settings: &BoardSettings) -> bool {
    match encode_record(settings) {
        Some((buf, n)) => store.write(&buf[..n]).is_ok(),
        None => false,
    }
}

/// A store in RAM (tests; a virtual board without `--flash`). Starts erased.
#[derive(Clone, Debug)]
pub struct MemoryStore {
    /// The bytes held.
    pub bytes: [u8; RECORD_CAPACITY],
    /// Writes so far.
    pub writes: u32,
    /// Make every write fail (to test a failing flash).
    pub fail_writes: bool,
}

impl Default for MemoryStore {
    fn default() -> Self {
        MemoryStore {
            bytes: [0xFF; RECORD_CAPACITY],
            writes: 0,
            fail_writes: false,
        }
    }
}

/// A [`MemoryStore`] write that was made to fail.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StoreFailed;

impl SettingsStore for MemoryStore {
    type Error = StoreFailed;

    fn read(&mut self, buf: &mut [u8]) -> Result<(), StoreFailed> {
        let n = buf.len().min(self.bytes.len());
        buf[..n].copy_from_slice(&self.bytes[..n]);
        buf[n..].fill(0xFF);
        Ok(())
    }

    fn write(&mut self, record: &[u8]) -> Result<(), StoreFailed> {
        if self.fail_writes || record.len() > self.bytes.len() {
            return Err(StoreFailed);
        }
        self.bytes.fill(0xFF);
        self.bytes[..record.len()].copy_from_slice(record);
        self.writes += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::default_settings;

    #[test]
    fn records_round_trip_and_damage_is_detected() {
        let mut store = MemoryStore::default();
        assert_eq!(load(&mut store), Err(RecordError::Empty));
        let mut s = default_settings();
        s.controller.centre_offset_rel = 0.123;
        assert!(save(&mut store, &s));
        assert_eq!(load(&mut store), Ok(s));
        for i in 0..60 {
            let mut damaged = store.clone();
            damaged.bytes[i] ^= 0x10;
            assert_eq!(load(&mut damaged), Err(RecordError::Corrupt), "byte {i}");
        }
        // A write cut short (power lost while programming): the tail reads erased.
        let mut cut = store.clone();
        cut.bytes[30..].fill(0xFF);
        assert_eq!(load(&mut cut), Err(RecordError::Corrupt));
    }
}
