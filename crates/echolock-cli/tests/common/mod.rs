//! Helpers shared by the integration tests: the binary, a fresh scratch folder, a run, and
//! its JSON output.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `echolock` binary of this build.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_echolock"))
}

/// An empty scratch folder for test `name` of this test file and process.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "echolock-{}-{}-{name}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Run the binary with `args`.
pub fn run(args: &[&str]) -> Output {
    bin().args(args).output().unwrap()
}

/// `echolock log --port PORT --out OUT --json`, run until the link ends (or its own end).
pub fn log_to_end(port: &str, out: &Path) -> Output {
    run(&["log", "--port", port, "--out", s(out), "--json"])
}

/// The JSON on standard output of a run that must have succeeded.
pub fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Every child of this test process waited for so far stayed under 1 GB of resident memory
/// (issue 18; `getrusage`: the largest peak of the children waited for).
pub fn children_under_1gb() {
    use nix::sys::resource::{UsageWho, getrusage};
    let peak = getrusage(UsageWho::RUSAGE_CHILDREN).unwrap().max_rss() as u64 * 1024;
    eprintln!(
        "peak RSS of the children so far: {:.1} MB",
        peak as f64 / 1e6
    );
    assert!(peak < 1_000_000_000, "peak RSS {peak} bytes");
}

/// The Cambridge data folder, or None (the test skips, with the message recorded) when it is
/// absent; a failure when `ECHOLOCK_REQUIRE_FACILITY_DATA=1`.
pub fn facility_data(test: &str) -> Option<PathBuf> {
    match echolock_testdata::locate(env!("CARGO_MANIFEST_DIR")) {
        Ok(Some(d)) => Some(d),
        Ok(None) => {
            eprintln!(
                "{}",
                echolock_testdata::skip_message(test, env!("CARGO_MANIFEST_DIR"))
            );
            None
        }
        Err(e) => panic!("{e}"),
    }
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}
