//! First-order low-pass `H(s) = 1/(T s + 1)` (paper, section S3.A), discretised exactly for a
//! piecewise-constant input: `y ← y + α (x − y)` with `α = 1 − e^{−Δt/T}`.

use crate::process::Process;
use crate::settings::{SettingError, positive};

/// Coefficient of a first-order low-pass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lowpass {
    alpha: f32,
}

/// State (output) of a first-order low-pass.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LowpassState {
    /// Current output.
    pub y: f32,
}

impl Lowpass {
    /// A low-pass of time constant `time_constant_s` sampled at `sample_rate_hz`.
    pub fn new(time_constant_s: f32, sample_rate_hz: f32) -> Result<Self, SettingError> {
        positive("time_constant_s", time_constant_s, "must be > 0 (s)")?;
        positive("sample_rate_hz", sample_rate_hz, "must be > 0 (Hz)")?;
        let dt_over_t = 1.0 / (sample_rate_hz as f64 * time_constant_s as f64);
        Ok(Lowpass {
            alpha: (1.0 - libm::exp(-dt_over_t)) as f32,
        })
    }

    /// The update coefficient α.
    pub fn alpha(&self) -> f32 {
        self.alpha
    }
}

impl Process<f32, f32, LowpassState> for Lowpass {
    /// Feed one sample; returns the new output.
    #[inline]
    fn process(&self, state: &mut LowpassState, x: f32) -> f32 {
        state.y += self.alpha * (x - state.y);
        state.y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Step response after k samples is exactly 1 − e^{−kΔt/T} (up to f32 rounding).
    #[test]
    fn step_response_is_exact_discretisation() {
        let lp = Lowpass::new(0.05, 1000.0).unwrap();
        let mut s = LowpassState::default();
        for k in 1..=200 {
            let y = lp.process(&mut s, 1.0);
            let expect = 1.0 - libm::exp(-(k as f64) * 1e-3 / 0.05);
            assert!((y as f64 - expect).abs() < 2e-6, "k={k}");
        }
    }

    #[test]
    fn bad_time_constant_is_refused() {
        let e = Lowpass::new(0.0, 1000.0).unwrap_err();
        assert_eq!(e.setting, "time_constant_s");
        assert!(Lowpass::new(f32::NAN, 1000.0).is_err());
        assert_eq!(
            Lowpass::new(1.0, -1.0).unwrap_err().setting,
            "sample_rate_hz"
        );
    }
}
