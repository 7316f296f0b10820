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

/// The message a test prints when it skips.
pub fn skip_message(test: &str, manifest_dir: &str) -> String {
    format!(
        "SKIPPED {test}: the Cambridge facility data are not at {} (set {REQUIRE_ENV}=1 to make this a failure)",
        expected_dir(Path::new(manifest_dir)).display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_workspace_root() {
        let root = workspace_root(Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap();
        assert!(root.join("crates").is_dir());
        assert!(
            expected_dir(Path::new(env!("CARGO_MANIFEST_DIR"))).ends_with("shared/data/cambridge")
        );
    }
}
