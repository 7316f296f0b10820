//! Period-synchronous average: a boxcar over exactly one sawtooth period of `N` samples,
//! evaluated once per period (integrate and dump).
//!
//! Its frequency response is `sinc`-shaped with zeros at every multiple of the sawtooth
//! frequency, so the products of a lock-in (components at 0, f, 2f, 3f, …) are separated
//! *exactly*: the ripple a first-order low-pass leaves at f, 2f, … is absent (PHYSICS.md §4).

use crate::process::Process;

/// Accumulator of one channel over one period.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PeriodAverageState {
    sum: f32,
}

/// Averages over exactly `n` samples; `n` is fixed by the sawtooth configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeriodAverage {
    inv_n: f32,
}

impl PeriodAverage {
    /// Average over `samples_per_period` samples (≥ 1).
    pub fn new(samples_per_period: u32) -> Self {
        PeriodAverage {
            inv_n: 1.0 / samples_per_period.max(1) as f32,
        }
    }
}

impl Process<(f32, bool), Option<f32>, PeriodAverageState> for PeriodAverage {
    /// Add one sample `x`; at the period's last sample (`period_end`) the mean of the period
    /// just completed, and the accumulator starts again.
    #[inline]
    fn process(&self, state: &mut PeriodAverageState, (x, period_end): (f32, bool)) -> Option<f32> {
        state.sum += x;
        if period_end {
            let m = state.sum * self.inv_n;
            state.sum = 0.0;
            Some(m)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sinusoid at any harmonic of the period averages to zero (to rounding).
    #[test]
    fn removes_every_harmonic() {
        let n = 200;
        let avg = PeriodAverage::new(n);
        for h in 1..6 {
            let mut s = PeriodAverageState::default();
            let mut m = f32::NAN;
            for k in 0..n {
                let (sn, _) = crate::trig::sin_cos_turns(h as f32 * k as f32 / n as f32 + 0.1);
                match avg.process(&mut s, (2.0 + sn, k == n - 1)) {
                    Some(mean) => m = mean,
                    None => assert!(k < n - 1),
                }
            }
            assert!((m - 2.0).abs() < 2e-6, "harmonic {h}: {m}");
        }
    }
}
