//! Pre-emphasis for an AC-coupled coil driver: a first-order high-pass of corner `f_c`
//! between the DAC and the coil would let a held current decay; commanding
//! `u = z + d·w/(1 − e^{−w})`, `z ← z + w·d` (`w = 2π f_c Δt`) makes the high-pass output,
//! averaged over each sample interval, exactly the wanted staircase `d` (the same scheme as
//! [`crate::drive`]). `z` integrates `d`, so the wanted current must average to zero over
//! time or the command grows without bound.

use crate::process::Process;
use crate::settings::SettingError;

/// Coefficients.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PreEmphasis {
    gain: f32,
    scale: f32,
}

/// State: the integral `z` of the wanted current.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PreEmphasisState {
    z: f32,
}

impl PreEmphasis {
    /// For a high-pass corner `ac_corner_hz` (0: DC-coupled, the command is `d` itself).
    pub fn new(ac_corner_hz: f32, sample_rate_hz: f32) -> Result<Self, SettingError> {
        if !(ac_corner_hz.is_finite() && ac_corner_hz >= 0.0) {
            return Err(SettingError::new(
                "ac_corner_hz",
                ac_corner_hz,
                "must be ≥ 0 (Hz)",
            ));
        }
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(SettingError::new(
                "sample_rate_hz",
                sample_rate_hz,
                "must be > 0 (Hz)",
            ));
        }
        if ac_corner_hz > 0.0 {
            let w = core::f64::consts::TAU * ac_corner_hz as f64 / sample_rate_hz as f64;
            Ok(PreEmphasis {
                gain: w as f32,
                scale: (w / -libm::expm1(-w)) as f32,
            })
        } else {
            Ok(PreEmphasis {
                gain: 0.0,
                scale: 1.0,
            })
        }
    }

    /// Growth of `z` per sample per ampere wanted.
    pub fn gain(&self) -> f32 {
        self.gain
    }

    /// Multiplier of the wanted current in the command.
    pub fn scale(&self) -> f32 {
        self.scale
    }
}

impl Process<f32, f32, PreEmphasisState> for PreEmphasis {
    /// The command for wanted current `d_a` over the next interval.
    #[inline]
    fn process(&self, state: &mut PreEmphasisState, d_a: f32) -> f32 {
        let out = state.z + d_a * self.scale;
        state.z += self.gain * d_a;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Through the exact high-pass of the command, a held current stays held.
    #[test]
    fn holds_a_step_through_the_high_pass() {
        let (fc, fs) = (0.1f32, 1000.0f32);
        let p = PreEmphasis::new(fc, fs).unwrap();
        let mut st = PreEmphasisState::default();
        let w = core::f64::consts::TAU * fc as f64 / fs as f64;
        let decay = libm::exp(-w);
        let mut hp = 0.0f64;
        let mut worst = 0.0f64;
        for k in 0..6000 {
            let d = if (k / 1000) % 2 == 0 { 0.55f32 } else { -0.55 };
            let u = p.process(&mut st, d) as f64;
            let avg = (u - hp) * (1.0 - decay) / w;
            worst = worst.max((avg - d as f64).abs());
            hp = u + (hp - u) * decay;
        }
        assert!(worst < 2e-5, "{worst}");
        let dc = PreEmphasis::new(0.0, fs).unwrap();
        assert_eq!(dc.process(&mut PreEmphasisState::default(), 0.3), 0.3);
        assert!(PreEmphasis::new(-1.0, fs).is_err());
    }
}
