//! Loading a response file (`echolock response fit --out DIR` writes `DIR/response.json`)
//! for `echolock simulate --response FILE`.

use crate::error::CliError;
use echolock_analysis::response::file::parse;
use echolock_core::response::ResponseModel;
use std::path::Path;

/// The controller's response model (τ, f1, f2) from a response file; errors name the file
/// and the field (exit code 2).
pub fn load(path: &Path) -> Result<ResponseModel, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::input(format!("{}: cannot read: {e}", path.display())))?;
    let c = parse(&text).map_err(|e| CliError::input(format!("{}: {e}", path.display())))?;
    let r = c.response;
    let model = ResponseModel {
        tau_s: r.tau_s as f32,
        f1_hz: r.f1_hz as f32,
        f2_hz: r.f2_hz as f32,
    };
    model.validate().map_err(|e| {
        CliError::input(format!(
            "{}: `{}` = {}: {}",
            path.display(),
            e.setting.trim_start_matches("response."),
            e.value,
            e.allowed
        ))
    })?;
    Ok(model)
}
