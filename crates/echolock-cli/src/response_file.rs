//! Loading a response file (`echolock response fit --out DIR` writes `DIR/response.json`)
//! for `echolock simulate --response FILE`.

use crate::error::CliError;
use echolock_analysis::response::file::{ResponseFileContents, parse};
use echolock_core::response::ResponseModel;
use std::path::Path;

/// The parsed response file; errors name the file (exit code 2).
pub fn contents(path: &Path) -> Result<ResponseFileContents, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::input(format!("{}: cannot read: {e}", path.display())))?;
    parse(&text).map_err(|e| CliError::input(format!("{}: {e}", path.display())))
}

/// The four-point settling time (s) for a dwell of `dwell_s` from a response file: the
/// shortest wait after which the response's residual, averaged over the dwell, biases a
/// point by at most 1e-5 of the step, at the slow corner (2σ) of the fit's uncertainties.
pub fn four_point_settle_s(path: &Path, dwell_s: f64) -> Result<f64, CliError> {
    let c = contents(path)?;
    echolock_analysis::response::settling::settling_from_file_s(&c, dwell_s, 1e-5, 2.0)
        .map_err(|e| CliError::input(format!("{}: {e}", path.display())))
}

/// The controller's response model (τ, f1, f2) from a response file; errors name the file
/// and the field (exit code 2).
pub fn load(path: &Path) -> Result<ResponseModel, CliError> {
    let c = contents(path)?;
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
