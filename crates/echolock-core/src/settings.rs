//! Validation errors for physical settings.

/// A setting that was refused: its name, the offending value and what is allowed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SettingError {
    /// Name of the setting, as in the configuration file (e.g. `time_constant_s`).
    pub setting: &'static str,
    /// The value given.
    pub value: f32,
    /// What is allowed, in words (e.g. `must be > 0 (s)`).
    pub allowed: &'static str,
    /// A computed limit the value had to respect, if any (e.g. the largest stable gain).
    pub limit: Option<f32>,
}

impl SettingError {
    /// A refusal of `setting = value`, which `allowed` explains.
    pub const fn new(setting: &'static str, value: f32, allowed: &'static str) -> Self {
        SettingError {
            setting,
            value,
            allowed,
            limit: None,
        }
    }

    /// The same refusal with the computed limit attached.
    pub const fn with_limit(mut self, limit: f32) -> Self {
        self.limit = Some(limit);
        self
    }
}

impl core::fmt::Display for SettingError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "`{}` = {}: {}", self.setting, self.value, self.allowed)?;
        if let Some(l) = self.limit {
            write!(f, " (limit {l})")?;
        }
        Ok(())
    }
}

impl core::error::Error for SettingError {}

/// `Ok(())` if `value` is finite and strictly positive.
pub(crate) fn positive(
    setting: &'static str,
    value: f32,
    unit: &'static str,
) -> Result<(), SettingError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(SettingError::new(setting, value, unit))
    }
}

/// `Ok(())` if `value` is finite and in `[lo, hi]`.
pub(crate) fn in_range(
    setting: &'static str,
    value: f32,
    lo: f32,
    hi: f32,
    allowed: &'static str,
) -> Result<(), SettingError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(SettingError::new(setting, value, allowed))
    }
}
