//! The `echolock` command line as a library: one module per command (`commands/`), the
//! figures of results (`plots/`), the board link, and what the commands write (CSV and JSON).
//!
//! The binary (`src/main.rs`) parses the arguments and calls [`commands`]; the Python package
//! (`crates/echolock-py`) calls the same functions, so that its results are the command
//! line's, key for key and bit for bit.

#[macro_use]
pub mod out;
pub mod commands;
pub mod config_args;
pub mod error;
pub mod files;
pub mod format;
pub mod link;
pub mod plots;
pub mod progress;
pub mod table;
