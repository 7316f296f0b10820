//! Standard output that never panics: `println!` panics when the reader has gone away
//! (`echolock … --json | head`); here a closed pipe ends the program quietly and any other
//! write error is reported on standard error with exit code 1.

use std::io::Write;

/// Print a line to standard output.
pub fn line(text: &str) {
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{text}").and_then(|_| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("echolock: cannot write to standard output: {e}");
        std::process::exit(1);
    }
}

/// Print text to standard output as is (no newline added).
pub fn text(text: &str) {
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("echolock: cannot write to standard output: {e}");
        std::process::exit(1);
    }
}

/// `println!` that never panics.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => { $crate::out::line(&format!($($arg)*)) };
}

/// A command's result: its JSON summary (with `--json`), or a one-line summary and the files
/// written.
pub fn report(
    json_out: bool,
    v: &serde_json::Value,
    written: &[std::path::PathBuf],
    line: impl FnOnce() -> String,
) {
    if json_out {
        crate::say!("{}", serde_json::to_string_pretty(v).unwrap_or_default());
    } else {
        crate::say!("{}", line());
        for p in written {
            crate::say!("  wrote {}", p.display());
        }
    }
}
