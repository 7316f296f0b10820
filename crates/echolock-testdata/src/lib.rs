//! Where the Cambridge facility's data live: `../shared/data/cambridge` beside the
//! workspace root (GPL-3.0 data, never copied into the repository; data README).
//!
//! Tests that need the data call [`locate`] with their `CARGO_MANIFEST_DIR`: it walks up to
//! the workspace root, so it works from any crate of any clone or worktree. When the folder
//! is absent the tests skip with a message, unless `ECHOLOCK_REQUIRE_FACILITY_DATA=1` (as in
//! CI), in which case [`locate`] returns an error and they fail.

use std::path::{Path, PathBuf};

/// Environment variable that turns a missing data folder into a failure.
pub const REQUIRE_ENV: &str = "ECHOLOCK_REQUIRE_FACILITY_DATA";

/// The workspace root above `manifest_dir`: the nearest ancestor whose `Cargo.toml` declares
/// `[workspace]`.
pub fn workspace_root(manifest_dir: &Path) -> Option<PathBuf> {
    manifest_dir.ancestors().find_map(|d| {
        let toml = std::fs::read_to_string(d.join("Cargo.toml")).ok()?;
        toml.lines()
            .any(|l| l.trim() == "[workspace]")
            .then(|| d.to_path_buf())
    })
}

/// The expected location of the Cambridge data for a crate at `manifest_dir`.
pub fn expected_dir(manifest_dir: &Path) -> PathBuf {
    let root = workspace_root(manifest_dir).unwrap_or_else(|| manifest_dir.to_path_buf());
    root.join("..")
        .join("shared")
        .join("data")
        .join("cambridge")
}

/// `Ok(Some(dir))` if the data are there; `Ok(None)` (skip) if not; `Err` (fail) if not and
/// `ECHOLOCK_REQUIRE_FACILITY_DATA=1`.
pub fn locate(manifest_dir: &str) -> Result<Option<PathBuf>, String> {
    let dir = expected_dir(Path::new(manifest_dir));
    if dir.join("README.md").is_file() {
        return Ok(Some(dir));
    }
    let required = std::env::var(REQUIRE_ENV).is_ok_and(|v| v == "1");
    if required {
        Err(format!(
            "the Cambridge facility data are required ({REQUIRE_ENV}=1) but {} is absent",
            dir.display()
        ))
    } else {
        Ok(None)
    }
}

/// Environment variable naming a file where every skipped test appends a line (set by
/// `scripts/test`, which lists them at the end: a test harness captures what passing tests
/// print, so a skip would otherwise go unseen).
pub const SKIP_LOG_ENV: &str = "ECHOLOCK_SKIP_LOG";

/// Record a skipped test: `message` on standard error and, when [`SKIP_LOG_ENV`] names a
/// file, appended to it as one line.
pub fn record_skip(message: &str) {
    eprintln!("{message}");
    if let Some(path) = std::env::var_os(SKIP_LOG_ENV) {
        append_skip(Path::new(&path), message);
    }
}

/// Append `message` to the skip log `path` as one line (newlines become spaces); a log
/// that cannot be written is left alone (the message was printed).
fn append_skip(path: &Path, message: &str) {
    {
        use std::io::Write;
        // The whole line in one write: test binaries run in parallel, and `writeln!` on a
        // file writes the text and its newline separately, so two skips could interleave
        // on one line (seen: "…failure)SKIPPED …"). A single append of a short line is not
        // split.
        let line = message.replace('\n', " ") + "\n";
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
        {
            let _ = f.write_all(line.as_bytes());
        }
    }
}

/// The message a test prints when it skips for want of the data, recorded by
/// [`record_skip`] (the caller prints it again, or panics with it when it must not skip).
pub fn skip_message(test: &str, manifest_dir: &str) -> String {
    let m = format!(
        "SKIPPED {test}: the Cambridge facility data are not at {} (set {REQUIRE_ENV}=1 to make this a failure)",
        expected_dir(Path::new(manifest_dir)).display()
    );
    record_skip(&m);
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skips_are_appended_to_the_log() {
        let log = std::env::temp_dir().join(format!("echolock-skips-{}.txt", std::process::id()));
        let _ = std::fs::remove_file(&log);
        append_skip(&log, "SKIPPED one: because\nof two lines");
        append_skip(&log, "SKIPPED two: why");
        let text = std::fs::read_to_string(&log).unwrap();
        assert_eq!(
            text,
            "SKIPPED one: because of two lines\nSKIPPED two: why\n"
        );
        let _ = std::fs::remove_file(&log);
    }

    /// Skips recorded at once from many places (test binaries run in parallel) each stay
    /// one whole line.
    #[test]
    fn concurrent_skips_stay_whole_lines() {
        let log = std::env::temp_dir().join(format!(
            "echolock-skips-concurrent-{}.txt",
            std::process::id()
        ));
        let _ = std::fs::remove_file(&log);
        let threads: Vec<_> = (0..8)
            .map(|t| {
                let log = log.clone();
                std::thread::spawn(move || {
                    for k in 0..200 {
                        append_skip(&log, &format!("SKIPPED thread {t} number {k}: a reason"));
                    }
                })
            })
            .collect();
        for t in threads {
            t.join().unwrap();
        }
        let text = std::fs::read_to_string(&log).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1600);
        for l in lines {
            assert!(
                l.starts_with("SKIPPED thread ")
                    && l.ends_with(": a reason")
                    && l.matches("SKIPPED").count() == 1,
                "{l}"
            );
        }
        let _ = std::fs::remove_file(&log);
    }

    #[test]
    fn finds_the_workspace_root() {
        let root = workspace_root(Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap();
        assert!(root.join("crates").is_dir());
        assert!(
            expected_dir(Path::new(env!("CARGO_MANIFEST_DIR"))).ends_with("shared/data/cambridge")
        );
    }
}
