//! Sawtooth generator: a phase accumulator giving, per sample, the lock-in reference phase and
//! the unit ramp value (−1 … +1) that, times the amplitude, is the coil command.
//!
//! With a whole number `N` of samples per period the phase is the exact counter `k/N`, so the
//! period, the boxcar average and the references repeat exactly forever. Otherwise a 32-bit
//! phase accumulator gives the fractional phase (the boxcar average is then not available).

use crate::process::Process;
use crate::settings::{SettingError, positive};

/// How the phase advances.
#[derive(Clone, Copy, Debug, PartialEq)]
enum PhaseStep {
    /// `k = 0 … N−1`, exact.
    Exact { samples_per_period: u32, inv_n: f32 },
    /// 32-bit accumulator, `2^32` per period.
    Fractional { increment: u32 },
}

/// Sawtooth configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sawtooth {
    step: PhaseStep,
    samples_per_period: f32,
}

/// Sawtooth state: the phase of the next sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SawtoothState {
    count: u32,
    started: bool,
}

/// One sample of the sawtooth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SawtoothTick {
    /// Phase at the start of the sample interval, in turns (0 … 1).
    pub turns: f32,
    /// Unit ramp at the middle of the sample interval, in (−1, 1).
    pub ramp: f32,
    /// True on the first sample of a period (and on the very first sample).
    pub period_start: bool,
    /// True on the last sample of a period.
    pub period_end: bool,
}

/// `2^32` as `f32`.
const TWO_POW_32: f32 = 4_294_967_296.0;

impl Sawtooth {
    /// A sawtooth at `frequency_hz` sampled at `sample_rate_hz`. With `whole_period` the
    /// period must be a whole number of samples (to 1e-6 of a sample); the boxcar average
    /// needs that. The frequency must not exceed a tenth of the sample rate.
    pub fn new(
        frequency_hz: f32,
        sample_rate_hz: f32,
        whole_period: bool,
    ) -> Result<Self, SettingError> {
        positive("sample_rate_hz", sample_rate_hz, "must be > 0 (Hz)")?;
        positive("sawtooth_frequency_hz", frequency_hz, "must be > 0 (Hz)")?;
        let n = sample_rate_hz as f64 / frequency_hz as f64;
        if n < 10.0 {
            return Err(SettingError::new(
                "sawtooth_frequency_hz",
                frequency_hz,
                "must not exceed a tenth of the sample rate",
            )
            .with_limit(sample_rate_hz / 10.0));
        }
        let rounded = libm::round(n);
        if whole_period {
            if (n - rounded).abs() > 1e-6 || rounded > u32::MAX as f64 {
                return Err(SettingError::new(
                    "sawtooth_frequency_hz",
                    frequency_hz,
                    "the boxcar average needs a whole number of samples per period (sample_rate_hz / sawtooth_frequency_hz)",
                ));
            }
            let samples = rounded as u32;
            Ok(Sawtooth {
                step: PhaseStep::Exact {
                    samples_per_period: samples,
                    inv_n: 1.0 / samples as f32,
                },
                samples_per_period: samples as f32,
            })
        } else {
            let inc = libm::round(4_294_967_296.0 / n) as u32;
            Ok(Sawtooth {
                step: PhaseStep::Fractional {
                    increment: inc.max(1),
                },
                samples_per_period: n as f32,
            })
        }
    }

    /// Samples per period (whole in exact mode).
    pub fn samples_per_period(&self) -> f32 {
        self.samples_per_period
    }

    /// Phase advance per sample, in turns.
    pub fn step_turns(&self) -> f64 {
        match self.step {
            PhaseStep::Exact {
                samples_per_period, ..
            } => 1.0 / samples_per_period as f64,
            PhaseStep::Fractional { increment } => increment as f64 / 4_294_967_296.0,
        }
    }

    /// The whole number of samples per period, if the phase is exact.
    pub fn whole_samples_per_period(&self) -> Option<u32> {
        match self.step {
            PhaseStep::Exact {
                samples_per_period, ..
            } => Some(samples_per_period),
            PhaseStep::Fractional { .. } => None,
        }
    }
}

impl Process<(), SawtoothTick, SawtoothState> for Sawtooth {
    /// Advance by one sample.
    #[inline]
    fn process(&self, state: &mut SawtoothState, (): ()) -> SawtoothTick {
        match self.step {
            PhaseStep::Exact {
                samples_per_period,
                inv_n,
            } => {
                let k = state.count;
                let turns = k as f32 * inv_n;
                let ramp = (2 * k + 1) as f32 * inv_n - 1.0;
                let next = k + 1;
                let period_end = next >= samples_per_period;
                state.count = if period_end { 0 } else { next };
                state.started = true;
                SawtoothTick {
                    turns,
                    ramp,
                    period_start: k == 0,
                    period_end,
                }
            }
            PhaseStep::Fractional { increment } => {
                let acc = state.count;
                let turns = acc as f32 / TWO_POW_32;
                let ramp = 2.0 * (turns + 0.5 * increment as f32 / TWO_POW_32) - 1.0;
                let (next, wrapped) = acc.overflowing_add(increment);
                let period_start = !state.started || acc < increment;
                state.count = next;
                state.started = true;
                SawtoothTick {
                    turns,
                    ramp,
                    period_start,
                    period_end: wrapped,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_ramp_has_zero_mean_and_spans_minus_one_to_one() {
        let s = Sawtooth::new(5.0, 1000.0, true).unwrap();
        assert_eq!(s.whole_samples_per_period(), Some(200));
        let mut st = SawtoothState::default();
        let mut sum = 0.0f64;
        let mut ends = 0;
        for k in 0..400 {
            let t = s.process(&mut st, ());
            assert_eq!(t.period_start, k % 200 == 0);
            assert_eq!(t.period_end, k % 200 == 199);
            assert!(t.ramp > -1.0 && t.ramp < 1.0);
            sum += t.ramp as f64;
            ends += t.period_end as u32;
        }
        assert!(sum.abs() < 1e-4);
        assert_eq!(ends, 2);
    }

    #[test]
    fn fractional_period_wraps_at_the_right_rate() {
        let s = Sawtooth::new(7.0, 1000.0, false).unwrap();
        let mut st = SawtoothState::default();
        let mut ends = 0;
        for _ in 0..100_000 {
            ends += s.process(&mut st, ()).period_end as u32;
        }
        assert!((ends as i32 - 700).abs() <= 1, "{ends}");
    }

    /// A fractional-mode period that is a power of two of samples (1000/128 Hz at 1 kHz:
    /// the phase increment 2³²/128 is exact) wraps exactly onto zero: each period then starts
    /// once and ends once, at the same samples as exact mode's.
    #[test]
    fn fractional_period_of_whole_samples_starts_once() {
        let s = Sawtooth::new(1000.0 / 128.0, 1000.0, false).unwrap();
        assert_eq!(s.whole_samples_per_period(), None);
        assert_eq!(s.step_turns(), 1.0 / 128.0);
        let mut st = SawtoothState::default();
        for k in 0..512 {
            let t = s.process(&mut st, ());
            assert_eq!(t.period_start, k % 128 == 0, "sample {k}");
            assert_eq!(t.period_end, k % 128 == 127, "sample {k}");
            assert_eq!(t.turns, (k % 128) as f32 / 128.0, "sample {k}");
        }
    }

    #[test]
    fn refuses_bad_frequencies() {
        assert_eq!(
            Sawtooth::new(5.0, 1003.0, true).unwrap_err().setting,
            "sawtooth_frequency_hz"
        );
        assert!(Sawtooth::new(5.0, 1003.0, false).is_ok());
        let e = Sawtooth::new(101.0, 1000.0, false).unwrap_err();
        assert_eq!(e.limit, Some(100.0));
        assert!(Sawtooth::new(0.0, 1000.0, false).is_err());
        assert_eq!(
            Sawtooth::new(5.0, 0.0, false).unwrap_err().setting,
            "sample_rate_hz"
        );
    }
}
