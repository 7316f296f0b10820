//! Helpers shared by the integration tests: the binary, a fresh scratch folder, a run, and
//! its JSON output.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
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
