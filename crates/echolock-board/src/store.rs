//! The settings journal kept in non-volatile storage (a flash sector): records appended one
//! after another, each in a slot of its own, the newest (highest sequence number) in force.
//!
//! A slot is [`SLOT`] bytes (a flash page); a record in it:
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `ELKJ` |
//! | 1 | record version (3) |
//! | 4 | sequence number, little-endian (1, 2, …) |
//! | 2 | length `n` of the body, little-endian |
//! | n | postcard of [`BoardSettings`] |
//! | 4 | CRC-32/ISO-HDLC of everything before, little-endian |
//!
//! Saving the settings in force changes nothing (no write, no erase). Otherwise the record
//! goes into the first erased slot after the last one used; only when none is left is the
//! area erased (every [`slots`] writes). A write cut short (power lost while programming)
//! leaves a slot that fails its CRC: it is skipped, and the previous record stays in force.
//! An erased area is [`RecordError::Empty`]; an area with something in it but no intact
//! record is [`RecordError::Corrupt`], and the board falls back to its defaults. A record is
//! only ever used after the whole of it has been validated like a command. (Version 2, one
//! `ELKS` record at the start of the area, is still read, as sequence number 0.)

use crate::hardware::SettingsStore;
use crate::settings::BoardSettings;
use echolock_protocol::CRC;

/// Bytes of one slot (one flash page): a record's largest size.
pub const SLOT: usize = 256;
/// Bytes of the journal (one 4 kB flash sector, 16 slots).
pub const JOURNAL_BYTES: usize = 4096;
/// The largest record (bytes).
pub const RECORD_CAPACITY: usize = SLOT;
const MAGIC: [u8; 4] = *b"ELKJ";
const RECORD_VERSION: u8 = 3;
const HEADER: usize = 11;
const OLD_MAGIC: [u8; 4] = *b"ELKS";
const OLD_VERSION: u8 = 2;
const OLD_HEADER: usize = 7;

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

/// Slots in a store.
pub fn slots<S: SettingsStore>(store: &S) -> usize {
    store.capacity() / SLOT
}

/// Encode `settings` as record number `seq`; returns the slot's bytes and the record's length.
pub fn encode_record_seq(settings: &BoardSettings, seq: u32) -> Option<([u8; SLOT], usize)> {
    let mut buf = [0xFFu8; SLOT];
    buf[..4].copy_from_slice(&MAGIC);
    buf[4] = RECORD_VERSION;
    buf[5..9].copy_from_slice(&seq.to_le_bytes());
    let n = postcard::to_slice(settings, &mut buf[HEADER..SLOT - 4])
        .ok()?
        .len();
    buf[9..11].copy_from_slice(&(n as u16).to_le_bytes());
    let end = HEADER + n;
    let crc = CRC.checksum(&buf[..end]);
    buf[end..end + 4].copy_from_slice(&crc.to_le_bytes());
    Some((buf, end + 4))
}

/// Encode `settings` as record number 1.
pub fn encode_record(settings: &BoardSettings) -> Option<([u8; SLOT], usize)> {
    encode_record_seq(settings, 1)
}

fn checked_body(bytes: &[u8], header: usize, n: usize) -> Result<BoardSettings, RecordError> {
    let end = header + n;
    if end + 4 > bytes.len() {
        return Err(RecordError::Corrupt);
    }
    let crc = u32::from_le_bytes([bytes[end], bytes[end + 1], bytes[end + 2], bytes[end + 3]]);
    if CRC.checksum(&bytes[..end]) != crc {
        return Err(RecordError::Corrupt);
    }
    postcard::from_bytes::<BoardSettings>(&bytes[header..end]).map_err(|_| RecordError::Corrupt)
}

/// Decode one slot: the record's sequence number and settings.
pub fn decode_slot(bytes: &[u8]) -> Result<(u32, BoardSettings), RecordError> {
    if bytes.iter().all(|&b| b == 0xFF) {
        return Err(RecordError::Empty);
    }
    if bytes.len() >= HEADER + 4 && bytes[..4] == MAGIC && bytes[4] == RECORD_VERSION {
        let seq = u32::from_le_bytes([bytes[5], bytes[6], bytes[7], bytes[8]]);
        let n = u16::from_le_bytes([bytes[9], bytes[10]]) as usize;
        return checked_body(bytes, HEADER, n).map(|s| (seq, s));
    }
    if bytes.len() >= OLD_HEADER + 4 && bytes[..4] == OLD_MAGIC && bytes[4] == OLD_VERSION {
        let n = u16::from_le_bytes([bytes[5], bytes[6]]) as usize;
        return checked_body(bytes, OLD_HEADER, n).map(|s| (0, s));
    }
    Err(RecordError::Corrupt)
}

/// Decode a record from the bytes of one slot.
pub fn decode_record(bytes: &[u8]) -> Result<BoardSettings, RecordError> {
    decode_slot(bytes).map(|(_, s)| s)
}

/// What a scan of the journal found.
struct Scan {
    /// The newest intact record.
    latest: Option<(u32, BoardSettings)>,
    /// The first slot after the last one that is not erased.
    next_free: usize,
    /// Some slot holds something.
    any_used: bool,
}

fn scan<S: SettingsStore>(store: &mut S) -> Result<Scan, RecordError> {
    let mut buf = [0u8; SLOT];
    let mut out = Scan {
        latest: None,
        next_free: 0,
        any_used: false,
    };
    for i in 0..slots(store) {
        store
            .read(i * SLOT, &mut buf)
            .map_err(|_| RecordError::Unreadable)?;
        match decode_slot(&buf) {
            Err(RecordError::Empty) => continue,
            Ok((seq, s)) => {
                if out.latest.is_none_or(|(best, _)| seq >= best) {
                    out.latest = Some((seq, s));
                }
            }
            Err(_) => {}
        }
        out.any_used = true;
        out.next_free = i + 1;
    }
    Ok(out)
}

/// Read the settings in force from `store`: its newest intact record.
pub fn load<S: SettingsStore>(store: &mut S) -> Result<BoardSettings, RecordError> {
    let s = scan(store)?;
    match s.latest {
        Some((_, settings)) => Ok(settings),
        None if s.any_used => Err(RecordError::Corrupt),
        None => Err(RecordError::Empty),
    }
}

/// Keep `settings` in `store`; true on success (also when they are the ones in force
/// already, which writes nothing).
pub fn save<S: SettingsStore>(store: &mut S, settings: &BoardSettings) -> bool {
    let Ok(s) = scan(store) else { return false };
    if let Some((_, latest)) = s.latest
        && latest == *settings
    {
        return true;
    }
    let seq = s.latest.map_or(1, |(q, _)| q.wrapping_add(1));
    let Some((buf, n)) = encode_record_seq(settings, seq) else {
        return false;
    };
    let mut slot = s.next_free;
    if slot >= slots(store) {
        if store.erase().is_err() {
            return false;
        }
        slot = 0;
    }
    store.program(slot * SLOT, &buf[..n]).is_ok()
}

/// A store in RAM of `N` bytes (tests; a virtual board without `--flash`), with flash's
/// rules: programming only clears bits, erasing sets them all. Starts erased.
#[derive(Clone, Debug)]
pub struct MemoryStore<const N: usize = JOURNAL_BYTES> {
    /// The bytes held.
    pub bytes: [u8; N],
    /// Programs so far.
    pub writes: u32,
    /// Erases so far.
    pub erases: u32,
    /// Make every program and erase fail (to test a failing flash).
    pub fail_writes: bool,
    /// Cut the power during the next program after this many bytes (a torn write): the
    /// program fails with only those bytes written.
    pub cut_after: Option<usize>,
}

impl<const N: usize> Default for MemoryStore<N> {
    fn default() -> Self {
        MemoryStore {
            bytes: [0xFF; N],
            writes: 0,
            erases: 0,
            fail_writes: false,
            cut_after: None,
        }
    }
}

/// A [`MemoryStore`] write that was made to fail.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StoreFailed;

impl<const N: usize> SettingsStore for MemoryStore<N> {
    type Error = StoreFailed;

    fn capacity(&self) -> usize {
        N
    }

    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), StoreFailed> {
        for (i, b) in buf.iter_mut().enumerate() {
            *b = self.bytes.get(offset + i).copied().unwrap_or(0xFF);
        }
        Ok(())
    }

    fn program(&mut self, offset: usize, bytes: &[u8]) -> Result<(), StoreFailed> {
        if self.fail_writes || offset + bytes.len() > N {
            return Err(StoreFailed);
        }
        let n = self
            .cut_after
            .take()
            .map_or(bytes.len(), |c| c.min(bytes.len()));
        for (i, &b) in bytes[..n].iter().enumerate() {
            self.bytes[offset + i] &= b;
        }
        if n < bytes.len() {
            return Err(StoreFailed);
        }
        self.writes += 1;
        Ok(())
    }

    fn erase(&mut self) -> Result<(), StoreFailed> {
        if self.fail_writes {
            return Err(StoreFailed);
        }
        self.bytes.fill(0xFF);
        self.erases += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::default_settings;

    #[test]
    fn records_round_trip_and_damage_is_detected() {
        let mut store = MemoryStore::<JOURNAL_BYTES>::default();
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

    /// The journal: the settings in force are written once (unchanged ones not again), each
    /// change goes into the next slot, the area is erased only when full, a torn write
    /// keeps the previous record, and a version-2 record is still read.
    #[test]
    fn the_journal_appends_skips_unchanged_and_survives_a_torn_write() {
        let mut store = MemoryStore::<JOURNAL_BYTES>::default();
        let mut s = default_settings();
        for k in 0..40u32 {
            s.controller.centre_offset_rel = 0.01 * (k % 20) as f32;
            assert!(save(&mut store, &s));
            assert!(save(&mut store, &s), "unchanged: nothing written");
            assert_eq!(load(&mut store), Ok(s));
        }
        assert_eq!(store.writes, 40);
        assert_eq!(store.erases, 2, "erased once per 16 records");

        let before = load(&mut store).unwrap();
        for cut in [0usize, 1, 10, 40, 100] {
            let mut torn = store.clone();
            let mut next = before;
            next.controller.lock_periods += 1;
            torn.cut_after = Some(cut);
            assert!(!save(&mut torn, &next));
            assert_eq!(load(&mut torn), Ok(before), "cut after {cut} bytes");
            // And the journal goes on past the torn slot.
            assert!(save(&mut torn, &next));
            assert_eq!(load(&mut torn), Ok(next));
        }

        let mut old = MemoryStore::<JOURNAL_BYTES>::default();
        let mut v2 = [0xFFu8; SLOT];
        v2[..4].copy_from_slice(&OLD_MAGIC);
        v2[4] = OLD_VERSION;
        let n = postcard::to_slice(&before, &mut v2[OLD_HEADER..SLOT - 4])
            .unwrap()
            .len();
        v2[5..7].copy_from_slice(&(n as u16).to_le_bytes());
        let crc = CRC.checksum(&v2[..OLD_HEADER + n]);
        v2[OLD_HEADER + n..OLD_HEADER + n + 4].copy_from_slice(&crc.to_le_bytes());
        old.bytes[..SLOT].copy_from_slice(&v2);
        assert_eq!(load(&mut old), Ok(before));
        let mut s2 = before;
        s2.controller.lock_periods = 9;
        assert!(save(&mut old, &s2));
        assert_eq!(load(&mut old), Ok(s2));
    }
}
