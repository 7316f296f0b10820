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

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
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
