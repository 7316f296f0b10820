//! Pre-compensation of the phase coil's L/R lag. The current amplifier drives a coil of
//! inductance L and resistance R: with the command held at `u` over an interval of length
//! `h`, the current relaxes towards `u`, `i(t) = u + (i0 − u) e^{−t/τ}` (`τ = L/R`), and
//! averages `u + (i0 − u) α` over the interval, `α = (τ/h)(1 − e^{−h/τ})`. Commanding
//!
//! `u = (d − α i0) / (1 − α)`
//!
//! makes that interval mean exactly the wanted staircase value `d`, so the coil's lag leaves
//! no trace in what the beam sees (without it, the flyback of the sawtooth is smeared over
//! ~τ, which biases the 1f and 2f harmonics). The compensator tracks `i0` with the same
//! exact exponential the coil obeys. The largest command is `|d|(1 + α)/(1 − α)`, at the
//! flyback; for the default coil (τ = 20 µs) at 1 kHz that is 4 % above the amplitude.

use crate::process::Process;
use crate::settings::SettingError;

/// Coefficients (identity for τ = 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoilLag {
    alpha: f32,
    decay: f32,
    inv_one_minus_alpha: f32,
}

/// State: the coil current at the start of the next interval (A).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CoilLagState {
    current_a: f32,
}

impl CoilLag {
    /// For a coil of time constant `time_constant_s` (0: no compensation) sampled at
    /// `sample_rate_hz`.
    pub fn new(time_constant_s: f32, sample_rate_hz: f32) -> Result<Self, SettingError> {
        if !(time_constant_s.is_finite() && time_constant_s >= 0.0) {
            return Err(SettingError::new(
                "coil_time_constant_s",
                time_constant_s,
                "must be ≥ 0 (s; 0: no L/R compensation)",
            ));
        }
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(SettingError::new(
                "sample_rate_hz",
                sample_rate_hz,
                "must be > 0 (Hz)",
            ));
        }
        let h = 1.0 / sample_rate_hz as f64;
        // Beyond τ = h/4 the first command after a step overshoots by more than 50 %, which
        // no real driver has the headroom for: such a coil is too slow for the sample rate.
        if time_constant_s as f64 > 0.25 * h {
            return Err(SettingError::new(
                "coil_time_constant_s",
                time_constant_s,
                "must be at most a quarter of the sample interval (the compensating command would exceed the driver's range)",
            )
            .with_limit((0.25 * h) as f32));
        }
        if time_constant_s == 0.0 {
            return Ok(CoilLag {
                alpha: 0.0,
                decay: 0.0,
                inv_one_minus_alpha: 1.0,
            });
        }
        let x = h / time_constant_s as f64;
        let decay = libm::exp(-x);
        let alpha = -libm::expm1(-x) / x;
        Ok(CoilLag {
            alpha: alpha as f32,
            decay: decay as f32,
            inv_one_minus_alpha: (1.0 / (1.0 - alpha)) as f32,
        })
    }

    /// Fraction α of the start-of-interval current in the interval mean (0 without lag).
    pub fn alpha(&self) -> f32 {
        self.alpha
    }

    /// Largest |command| per ampere of wanted current, `(1 + α)/(1 − α)` (a full reversal).
    pub fn headroom(&self) -> f32 {
        (1.0 + self.alpha) * self.inv_one_minus_alpha
    }
}

impl Process<f32, f32, CoilLagState> for CoilLag {
    /// The command for wanted interval-mean current `d_a`.
    #[inline]
    fn process(&self, state: &mut CoilLagState, d_a: f32) -> f32 {
        if self.alpha == 0.0 {
            return d_a;
        }
        let i0 = state.current_a;
        let u = (d_a - self.alpha * i0) * self.inv_one_minus_alpha;
        state.current_a = u + (i0 - u) * self.decay;
        u
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Through the exact L/R lag (in f64), the interval means are the wanted staircase; the
    /// uncompensated lag misses a reversal by α of its size.
    #[test]
    fn interval_means_are_the_staircase() {
        let (tau, fs) = (2.0e-5f32, 1000.0f32);
        let lag = CoilLag::new(tau, fs).unwrap();
        let x = (1.0 / fs as f64) / tau as f64;
        let (decay, alpha) = (libm::exp(-x), -libm::expm1(-x) / x);
        let mut st = CoilLagState::default();
        let (mut i, mut i_plain) = (0.0f64, 0.0f64);
        let (mut worst, mut worst_plain) = (0.0f64, 0.0f64);
        for k in 0..400 {
            // A 200-sample sawtooth of amplitude 0.9 A with its flyback.
            let d = 0.9 * ((k % 200) as f64 / 199.5 - 0.5) * 2.0;
            let u = lag.process(&mut st, d as f32) as f64;
            let mean = u + (i - u) * alpha;
            i = u + (i - u) * decay;
            let mean_plain = d + (i_plain - d) * alpha;
            i_plain = d + (i_plain - d) * decay;
            if k > 0 {
                worst = worst.max((mean - d).abs());
                worst_plain = worst_plain.max((mean_plain - d).abs());
            }
        }
        assert!(worst < 1e-6, "compensated {worst}");
        assert!(
            (worst_plain - 1.8 * alpha).abs() < 1e-3,
            "plain {worst_plain}"
        );
        assert!((lag.headroom() as f64 - (1.0 + alpha) / (1.0 - alpha)).abs() < 1e-6);
    }

    #[test]
    fn zero_is_identity_and_bad_values_are_refused() {
        let lag = CoilLag::new(0.0, 1000.0).unwrap();
        assert_eq!(lag.process(&mut CoilLagState::default(), 0.37), 0.37);
        assert_eq!(lag.headroom(), 1.0);
        for bad in [-1e-6, f32::NAN, 3e-4] {
            let e = CoilLag::new(bad, 1000.0).unwrap_err();
            assert_eq!(e.setting, "coil_time_constant_s", "{bad}");
        }
    }
}
