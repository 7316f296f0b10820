//! Lock-in amplifier at harmonic `n` of the sawtooth (paper Fig. S4, `fig:lockinamp`): the
//! detector signal is multiplied by `cos(nψ)` and `sin(nψ)` and each product is averaged,
//! either over exactly one period (boxcar, exact) or by a first-order low-pass (the paper's).
//!
//! Outputs follow the crate convention `X_n = 2⟨y cos nψ⟩`, `Y_n = 2⟨y sin nψ⟩`, so that a
//! signal `y = X cos(nψ) + Y sin(nψ)` gives back `(X, Y)`.

use crate::complex::Cf32;
use crate::lowpass::{Lowpass, LowpassState};
use crate::period_average::{PeriodAverage, PeriodAverageState};
use crate::process::Process;

/// Averaging of the two products.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LockinAveraging {
    /// Integrate and dump over exactly one period.
    Period(PeriodAverage),
    /// First-order low-pass, output every sample.
    Lowpass(Lowpass),
}

/// Lock-in configuration: the averaging of its two lanes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lockin {
    averaging: LockinAveraging,
}

/// Lock-in state: both lanes and the latest output.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LockinState {
    cos_period: PeriodAverageState,
    sin_period: PeriodAverageState,
    cos_lp: LowpassState,
    sin_lp: LowpassState,
    /// Latest output `(X, Y)` as `X + iY`.
    pub output: Cf32,
}

impl Lockin {
    /// A lock-in with the given averaging.
    pub fn new(averaging: LockinAveraging) -> Self {
        Lockin { averaging }
    }
}

/// One lock-in input: the sample `y`, the reference `(sin nψ, cos nψ)`, and whether it is
/// the last sample of a sawtooth period.
pub type LockinInput = (f32, (f32, f32), bool);

impl Process<LockinInput, Option<Cf32>, LockinState> for Lockin {
    /// Feed one sample `y` with the reference `(sin nψ, cos nψ)`; `period_end` marks the last
    /// sample of a sawtooth period. Returns `Some((X, Y))` when a new output is available
    /// (every sample for the low-pass, at the end of each period for the boxcar).
    #[inline]
    fn process(
        &self,
        state: &mut LockinState,
        (y, reference, period_end): LockinInput,
    ) -> Option<Cf32> {
        let (s, c) = reference;
        let pc = 2.0 * y * c;
        let ps = 2.0 * y * s;
        match &self.averaging {
            LockinAveraging::Period(avg) => {
                let x = avg.process(&mut state.cos_period, (pc, period_end));
                let y = avg.process(&mut state.sin_period, (ps, period_end));
                match (x, y) {
                    (Some(x), Some(y)) => {
                        state.output = Cf32::new(x, y);
                        Some(state.output)
                    }
                    _ => None,
                }
            }
            LockinAveraging::Lowpass(lp) => {
                let x = lp.process(&mut state.cos_lp, pc);
                let yy = lp.process(&mut state.sin_lp, ps);
                state.output = Cf32::new(x, yy);
                Some(state.output)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trig::sin_cos_turns;

    /// Returns the last output and the mean output over the last period.
    fn run(lockin: &Lockin, harmonic: u32, n: u32, periods: u32) -> (Cf32, Cf32) {
        let mut st = LockinState::default();
        let mut out = Cf32::default();
        let mut mean = Cf32::default();
        for p in 0..periods {
            for k in 0..n {
                let turns = k as f32 / n as f32;
                // y = 1 + 0.3 cos ψ + 0.2 sin ψ + 0.05 cos 2ψ − 0.07 sin 2ψ + 0.02 cos 3ψ
                let (s1, c1) = sin_cos_turns(turns);
                let (s2, c2) = sin_cos_turns(2.0 * turns);
                let (_, c3) = sin_cos_turns(3.0 * turns);
                let y = 1.0 + 0.3 * c1 + 0.2 * s1 + 0.05 * c2 - 0.07 * s2 + 0.02 * c3;
                let r = sin_cos_turns(harmonic as f32 * turns);
                if let Some(o) = lockin.process(&mut st, (y, r, k == n - 1)) {
                    if p == periods - 1 {
                        out = o;
                        mean = mean + o.scale(1.0 / n as f32);
                    }
                }
            }
        }
        (out, mean)
    }

    #[test]
    fn boxcar_separates_harmonics_exactly() {
        let l = Lockin::new(LockinAveraging::Period(PeriodAverage::new(200)));
        let (o1, _) = run(&l, 1, 200, 1);
        assert!(
            (o1.re - 0.3).abs() < 1e-5 && (o1.im - 0.2).abs() < 1e-5,
            "{o1:?}"
        );
        let (o2, _) = run(&l, 2, 200, 1);
        assert!(
            (o2.re - 0.05).abs() < 1e-5 && (o2.im + 0.07).abs() < 1e-5,
            "{o2:?}"
        );
    }

    #[test]
    fn lowpass_leaves_ripple_but_converges_on_average() {
        let l = Lockin::new(LockinAveraging::Lowpass(Lowpass::new(1.0, 1000.0).unwrap()));
        let (last, mean) = run(&l, 1, 200, 50);
        // Ripple of order 2/(2π f T) ≈ 0.06 (from the DC level) remains in each sample …
        assert!((last - Cf32::new(0.3, 0.2)).norm() > 0.02, "{last:?}");
        // … and averages out over a period.
        assert!((mean - Cf32::new(0.3, 0.2)).norm() < 2e-3, "{mean:?}");
    }
}
