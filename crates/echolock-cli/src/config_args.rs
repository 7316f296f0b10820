//! The configuration options every command that simulates takes.

use crate::error::CliError;
use clap::Args;
use std::path::PathBuf;

/// Configuration options shared by every subcommand.
#[derive(Args, Debug, Clone)]
pub struct ConfigArgs {
    /// Configuration file (TOML); keys it does not give keep their defaults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Base preset the file is applied on: `paper` (default) or `cambridge-2021`.
    #[arg(long, value_name = "NAME")]
    pub preset: Option<String>,
}

impl ConfigArgs {
    /// Load and validate.
    pub fn load(&self) -> Result<echolock_runs::Config, CliError> {
        echolock_runs::load(self.config.as_deref(), self.preset.as_deref()).map_err(CliError::input)
    }
}
