//! The apparatus response `h(f) = e^{−2πifτ} / ((1 + if/f1)(1 + if/f2))` normalised to unit DC
//! gain (paper eq. `transferfunction` divided by G), used to correct the 1f read-out and to
//! compensate the 1f → 2f lag in the phase-referenced error detector.

use crate::complex::Cf32;
use crate::settings::{SettingError, positive};

/// Delay and poles of the apparatus (the DC gain does not matter to the controller).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResponseModel {
    /// Pure delay τ (s), ≥ 0.
    pub tau_s: f32,
    /// First pole (Hz), > 0.
    pub f1_hz: f32,
    /// Second pole (Hz), > 0.
    pub f2_hz: f32,
}

impl ResponseModel {
    /// No delay and no poles: `h(f) = 1`.
    pub const IDENTITY: ResponseModel = ResponseModel {
        tau_s: 0.0,
        f1_hz: f32::INFINITY,
        f2_hz: f32::INFINITY,
    };

    /// Check the parameters.
    pub fn validate(&self) -> Result<(), SettingError> {
        if !(self.tau_s.is_finite() && self.tau_s >= 0.0) {
            return Err(SettingError::new(
                "response.tau_s",
                self.tau_s,
                "must be ≥ 0 (s)",
            ));
        }
        if self.f1_hz != f32::INFINITY {
            positive("response.f1_hz", self.f1_hz, "must be > 0 (Hz)")?;
        }
        if self.f2_hz != f32::INFINITY {
            positive("response.f2_hz", self.f2_hz, "must be > 0 (Hz)")?;
        }
        Ok(())
    }

    /// `h(f)` (computed in f64, rounded once).
    pub fn eval(&self, f_hz: f32) -> Cf32 {
        let f = f_hz as f64;
        let w = -core::f64::consts::TAU * f * self.tau_s as f64;
        let (dre, dim) = (libm::cos(w), libm::sin(w));
        let b1 = f / self.f1_hz as f64;
        let b2 = f / self.f2_hz as f64;
        // (1 + i b1)(1 + i b2) = (1 − b1 b2) + i (b1 + b2)
        let (pre, pim) = (1.0 - b1 * b2, b1 + b2);
        let d = pre * pre + pim * pim;
        let re = (dre * pre + dim * pim) / d;
        let im = (dim * pre - dre * pim) / d;
        Cf32::new(re as f32, im as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_one_at_five_hz() {
        let r = ResponseModel {
            tau_s: 6.328e-3,
            f1_hz: 14.61,
            f2_hz: 84.6,
        };
        let h = r.eval(5.0);
        assert!((h.norm() - 0.945).abs() < 1e-3);
        let expect = -core::f32::consts::TAU * 5.0 * 6.328e-3
            - libm::atanf(5.0 / 14.61)
            - libm::atanf(5.0 / 84.6);
        assert!((h.arg() - expect).abs() < 1e-5);
        assert_eq!(ResponseModel::IDENTITY.eval(5.0), Cf32::ONE);
        assert!(ResponseModel { tau_s: -1.0, ..r }.validate().is_err());
    }
}
