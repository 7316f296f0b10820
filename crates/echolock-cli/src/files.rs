//! Files the commands write: output folders and JSON summaries.

use crate::error::CliError;
use std::path::{Path, PathBuf};

/// Where a simulated run writes, and what.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// The output folder.
    pub dir: PathBuf,
    /// Print the JSON summary to standard output (and nothing else).
    pub json: bool,
    /// Write the per-sample time series.
    pub series: bool,
    /// Draw the figures.
    pub figures: bool,
}

/// Create the output folder (and its parents).
pub fn prepare_dir(dir: &Path) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))
}

/// Write `v` as pretty JSON with a final newline.
pub fn write_json(path: &Path, v: &serde_json::Value) -> Result<(), CliError> {
    let text = serde_json::to_string_pretty(v).map_err(CliError::failure)?;
    std::fs::write(path, text + "\n").map_err(|e| CliError::io(path, e))
}
