//! Errors of the command line and their exit codes.

use std::fmt;

/// An error to report on one line, with its exit code.
#[derive(Debug)]
pub struct CliError {
    message: String,
    code: i32,
}

impl CliError {
    /// Bad input (exit code 2).
    pub fn input(e: impl fmt::Display) -> Self {
        CliError {
            message: one_line(&e.to_string()),
            code: 2,
        }
    }

    /// Any other failure (exit code 1).
    pub fn failure(e: impl fmt::Display) -> Self {
        CliError {
            message: one_line(&e.to_string()),
            code: 1,
        }
    }

    /// A file operation that failed.
    pub fn io(path: &std::path::Path, e: std::io::Error) -> Self {
        CliError::failure(format!("{}: {e}", path.display()))
    }

    /// The exit code.
    pub fn code(&self) -> i32 {
        self.code
    }
}

/// Longest message printed (characters); the middle of a longer one is left out.
const MAX_MESSAGE_CHARS: usize = 2000;

/// Longest word of a message left whole (characters): file paths stay whole, a value echoed
/// from the input, however long, is cut with its length.
const MAX_WORD_CHARS: usize = 256;

/// The message on one line, every word of it at most [`MAX_WORD_CHARS`] long (longer ones
/// cut by `format::truncated`), the whole at most [`MAX_MESSAGE_CHARS`].
fn one_line(s: &str) -> String {
    let line = s
        .split_whitespace()
        .map(|w| {
            if w.chars().count() > MAX_WORD_CHARS {
                crate::format::truncated(w)
            } else {
                w.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join(" ");
    let n = line.chars().count();
    if n <= MAX_MESSAGE_CHARS {
        return line;
    }
    let head: String = line.chars().take(MAX_MESSAGE_CHARS / 2).collect();
    let tail: String = line.chars().skip(n - MAX_MESSAGE_CHARS / 2).collect();
    format!(
        "{head} … ({} characters left out) … {tail}",
        n - MAX_MESSAGE_CHARS
    )
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl From<echolock_runs::ConfigError> for CliError {
    fn from(e: echolock_runs::ConfigError) -> Self {
        CliError::input(e)
    }
}

impl From<echolock_plot::PlotError> for CliError {
    fn from(e: echolock_plot::PlotError) -> Self {
        CliError::failure(e)
    }
}

impl std::error::Error for CliError {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_stay_short() {
        let e = CliError::input(format!(
            "`[beam] x` = {}: must be a number",
            "9".repeat(3 << 20)
        ));
        assert!(e.to_string().len() < 200, "{e}");
        assert!(e.to_string().ends_with("must be a number"), "{e}");
        let e = CliError::input("word ".repeat(100_000));
        assert!(e.to_string().chars().count() < MAX_MESSAGE_CHARS + 60);
        assert_eq!(CliError::input("a\n  b").to_string(), "a b");
    }
}
