//! How much memory the facility readers may use.
//!
//! Every reader bounds what it allocates twice: by what the file can hold (a length is
//! checked against the bytes that remain before anything is allocated) and by one cap, the
//! **memory limit**, [`DEFAULT_MAX_MEMORY_BYTES`] (512 MiB) unless the program sets another
//! ([`set_max_memory_bytes`]; the CLI's `--max-memory`). The limit counts the file's bytes,
//! the inflated bytes of a compressed `.mat` variable while it is parsed, and every value
//! kept (an `f64` per number whatever its storage type, the nodes of structs and cells). A
//! file that would need more is refused in one line that says how much it needs; nothing
//! grows beyond the limit first.

use std::io::Read;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The memory limit unless set otherwise: 512 MiB. The facility's largest files need a few
/// MB; a hostile file is refused long before the machine runs short.
pub const DEFAULT_MAX_MEMORY_BYTES: usize = 512 << 20;

static MAX_MEMORY_BYTES: AtomicUsize = AtomicUsize::new(DEFAULT_MAX_MEMORY_BYTES);

/// The memory limit in force (bytes).
pub fn max_memory_bytes() -> usize {
    MAX_MEMORY_BYTES.load(Ordering::Relaxed)
}

/// Set the memory limit for every later read (bytes).
pub fn set_max_memory_bytes(bytes: usize) {
    MAX_MEMORY_BYTES.store(bytes, Ordering::Relaxed);
}

/// `bytes` in words: `512 MiB`, `1.5 GiB`, `208 B`.
pub fn human_bytes(bytes: u128) -> String {
    const UNITS: [&str; 5] = ["KiB", "MiB", "GiB", "TiB", "PiB"];
    if bytes < 1024 {
        return format!("{bytes} B");
    }
    let mut v = bytes as f64 / 1024.0;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if v >= 100.0 || v.fract() == 0.0 {
        format!("{v:.0} {}", UNITS[u])
    } else {
        format!("{v:.3} {}", UNITS[u])
            .replace(".000 ", " ")
            .to_string()
    }
}

/// Parse a size with an optional unit (`512M`, `1G`, `1GiB`, `2e9`, `4096`): binary units
/// (`K`, `M`, `G`, `T`, with or without `iB`/`B`).
pub fn parse_bytes(text: &str) -> Result<usize, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| c.is_ascii_alphabetic() && c != 'e' && c != 'E')
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let scale: f64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "k" | "kb" | "kib" => 1024.0,
        "m" | "mb" | "mib" => 1024.0 * 1024.0,
        "g" | "gb" | "gib" => 1024.0 * 1024.0 * 1024.0,
        "t" | "tb" | "tib" => 1024.0f64.powi(4),
        _ => return Err(format!("unknown unit {unit:?} (use K, M, G or T)")),
    };
    let v: f64 = number
        .trim()
        .parse()
        .map_err(|_| format!("{number:?} is not a number"))?;
    let bytes = v * scale;
    if !bytes.is_finite() || bytes < 1.0 || bytes > usize::MAX as f64 {
        return Err("must be at least 1 byte".into());
    }
    Ok(bytes as usize)
}

/// Read a whole file whose contents may take up to `expansion` times their size once parsed,
/// refusing it (before reading it all) when that exceeds the memory limit. The error is the
/// message, without the file's name.
pub fn read_file(path: &Path, expansion: usize) -> Result<Vec<u8>, String> {
    let limit = max_memory_bytes();
    let allowed = (limit / expansion.max(1)) as u64;
    let too_big = |size: u64| {
        format!(
            "{} file: reading it could take up to {}, more than the memory limit of {} (raise it with --max-memory)",
            human_bytes(size as u128),
            human_bytes(size as u128 * expansion.max(1) as u128),
            human_bytes(limit as u128)
        )
    };
    let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    if let Ok(meta) = file.metadata() {
        if meta.is_dir() {
            return Err("is a folder, not a file".into());
        }
        if meta.len() > allowed {
            return Err(too_big(meta.len()));
        }
    }
    // A device or a pipe has no size: read at most one byte more than allowed.
    let mut bytes = Vec::new();
    file.take(allowed + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| e.to_string())?;
    if bytes.len() as u64 > allowed {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// Read a whole text file (UTF-8), as [`read_file`].
pub fn read_text(path: &Path, expansion: usize) -> Result<String, String> {
    let bytes = read_file(path, expansion)?;
    String::from_utf8(bytes).map_err(|e| format!("not UTF-8 text ({e})"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_read_and_print() {
        assert_eq!(parse_bytes("512M"), Ok(512 << 20));
        assert_eq!(parse_bytes("1GiB"), Ok(1 << 30));
        assert_eq!(parse_bytes("4096"), Ok(4096));
        assert_eq!(parse_bytes("1.5k"), Ok(1536));
        assert_eq!(parse_bytes("2e3"), Ok(2000));
        assert!(parse_bytes("0").is_err());
        assert!(parse_bytes("12 parsecs").is_err());
        assert_eq!(human_bytes(208), "208 B");
        assert_eq!(human_bytes(512 << 20), "512 MiB");
        assert_eq!(human_bytes(3 << 29), "1.500 GiB");
    }

    #[test]
    fn a_device_is_read_no_further_than_the_limit() {
        // /dev/zero has no size and never ends.
        let e = read_file(Path::new("/dev/zero"), 1 << 20).unwrap_err();
        assert!(e.contains("memory limit"), "{e}");
    }
}
