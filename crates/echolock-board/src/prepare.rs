//! Settings that passed every check, with the method built from them: a whole new set of
//! settings is validated (every field against its range, then the method's own rules) before
//! any of it is used, so a refused command changes nothing.

use crate::hardware::Hardware;
use crate::method::{Method, MethodConfig};
use crate::settings::{BoardSettings, refusal};
use echolock_protocol::Refusal;

/// Settings that passed every check, with the method built from them: ready to install.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prepared {
    /// The settings.
    pub settings: BoardSettings,
    /// The method, in its initial state.
    pub method: Method,
}

/// Check the whole of `b` for `hw` and build its method. Nothing is changed anywhere; the
/// first setting at fault is named in the refusal, with the value and what is allowed.
/// Settings the current choice does not use are checked all the same, so that switching to
/// them later cannot reveal a bad value, and a stored record is always sane.
pub fn prepare(b: &BoardSettings, hw: &Hardware) -> Result<Prepared, Refusal> {
    let config = validate(b, hw)?;
    Ok(Prepared {
        settings: *b,
        method: Method::from_config(&config),
    })
}

/// Every check of [`prepare`], and the method's coefficients, without building its state
/// (the costly part): what a board that answers a command at once and builds the method
/// afterwards needs ([`crate::plan_deferred`]).
pub fn validate(b: &BoardSettings, hw: &Hardware) -> Result<MethodConfig, Refusal> {
    b.validate().map_err(|e| refusal(&e))?;
    let fs = b.instrument.sample_rate_hz;
    if !(fs <= hw.max_sample_rate_hz) {
        let mut r = Refusal::formatted(
            "sample_rate_hz",
            format_args!(
                "`sample_rate_hz` = {fs}: must be ≤ {} (Hz), the fastest rate the {} board's loop keeps",
                hw.max_sample_rate_hz, hw.name
            ),
        );
        r.limit = Some(hw.max_sample_rate_hz);
        return Err(r);
    }
    Method::configure(b, hw)
}
