//! Period-synchronous average: a boxcar over exactly one sawtooth period of `N` samples,
//! evaluated once per period (integrate and dump).
//!
//! Its frequency response is `sinc`-shaped with zeros at every multiple of the sawtooth
//! frequency, so the products of a lock-in (components at 0, f, 2f, 3f, …) are separated
//! *exactly*: the ripple a first-order low-pass leaves at f, 2f, … is absent (PHYSICS.md §4).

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

    /// Add one sample.
    #[inline]
    pub fn accumulate(&self, state: &mut PeriodAverageState, x: f32) {
        state.sum += x;
    }

    /// The mean of the period just completed; resets the accumulator.
    #[inline]
    pub fn dump(&self, state: &mut PeriodAverageState) -> f32 {
        let m = state.sum * self.inv_n;
        state.sum = 0.0;
        m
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
            for k in 0..n {
                let (sn, _) = crate::trig::sin_cos_turns(h as f32 * k as f32 / n as f32 + 0.1);
                avg.accumulate(&mut s, 2.0 + sn);
            }
            let m = avg.dump(&mut s);
            assert!((m - 2.0).abs() < 2e-6, "harmonic {h}: {m}");
        }
    }
}
