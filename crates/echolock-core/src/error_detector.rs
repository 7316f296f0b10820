//! Error detectors of the amplitude loop.
//!
//! Over one period of a sawtooth of amplitude `a = a0 (1 + x)` the detector signal is
//! `y = C + A cos((1 + x) ψ − δ)` (crate conventions), and to first order in `x`
//!
//! ```text
//! X1 + iY1 = A e^{iδ},   X2 = (2/3) x A cos δ,   Y2 = (4/3) x A sin δ
//! ```
//!
//! (the integrals `⟨ψ sin ψ cos 2ψ⟩ = −1/3` and `⟨ψ cos ψ sin 2ψ⟩ = 2/3`). Hence:
//!
//! * **`paper`** (`fig:modelfirstlevel`: "the maximum of either the sin or cos lock-in"):
//!   `e = −max(X2, Y2) / C'`. Its slope against `x` is `−(2/3)|P| cos δ` or `−(4/3)|P| sin δ`,
//!   whichever product is larger, so it is a monotonic error with the right sign only where
//!   `cos δ' > 0` and `sin δ' > 0` for the phase `δ'` seen at 2f (the spin phase minus the
//!   apparatus lag at 2f). For opposite signs `e` has the same sign on both sides of `a0`
//!   (the loop walks away); where both are negative the feedback is positive. It locks for
//!   about a quarter of all sample phases.
//! * **`phase-referenced`** (default): `e = −Re(c2 c1* · h1/h2) / |c1|²` with `c_n = X_n − iY_n`
//!   and `h_n` the apparatus response at `n f` (compensating the 1f → 2f lag). To first order
//!   `e = −x (1 − cos 2δ / 3)`, negative feedback for every δ with a slope between 2/3 and
//!   4/3; dividing by `1 − cos 2δ / 3` (δ from the same period) makes `e ≈ −x` for every
//!   phase, so the loop gain no longer depends on the sample. It is also independent of the
//!   beam intensity and of |P| (a ratio of two harmonics).
//!
//!   Beyond first order the normalised error is, for *every* δ, the same function of `x`
//!   (found numerically and then in closed form from the exact Fourier coefficients of the
//!   ramp, `c_k ∝ (−1)^{k+1} sin(πx) [e^{−iδ}/(1+x−k) + e^{iδ}/(1+x+k)]`):
//!
//!   `e(x) = −3x(x + 2) / (2(1 − x)(3 + x))`,
//!
//!   monotonic from `3/8` at `a = 0` to `−∞` at `a = 2a0`. Its inverse
//!   `x̂ = (√(9 − 30e + 16e²) − (3 − 2e)) / (3 − 2e)` turns one period's error into the
//!   amplitude error itself, so the loop can take a full Newton step `a ← a/(1 + x̂)` from
//!   anywhere in `0 < a < 2a0` (the detector then reports `−x̂`).

use crate::complex::Cf32;
use crate::process::Process;

crate::choice! {
    /// Which error detector drives the amplitude loop (setting `error_detector`).
    pub enum ErrorDetectorKind {
        /// The paper's: the larger of the 2f cosine and sine lock-in outputs.
        Paper = "paper",
        /// `Re(c2 c1*)/|c1|²` with the 1f → 2f lag compensated (default).
        PhaseReferenced = "phase-referenced",
    }
}

/// Error detector configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorDetector {
    /// Kind.
    pub kind: ErrorDetectorKind,
    /// Divide the phase-referenced error by its phase-dependent slope `1 − cos 2δ / 3` and
    /// linearise it (report `−x̂`, the inverse of the universal error curve).
    pub normalise_slope: bool,
}

/// Error detector state: the lag compensation `h(f)/h(2f)` (1 without a response model),
/// which the spin-rotator updates as the beam energy, and with it the time of flight,
/// changes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorDetectorState {
    /// `h(f)/h(2f)` at the current time of flight.
    pub lag_compensation: Cf32,
}

/// One input of the error detector: the DC level above background `c_prime`, the measured
/// 1f and 2f outputs `x1 + iy1`, `x2 + iy2`, and `cos 2δ` of the coil-side phase.
pub type ErrorInput = (f32, Cf32, Cf32, f32);

/// The universal normalised error curve `e(x) = −3x(x + 2) / (2(1 − x)(3 + x))` of the
/// phase-referenced detector for a sawtooth of amplitude `a0 (1 + x)` (ideal instrument).
pub fn universal_error(x: f32) -> f32 {
    -3.0 * x * (x + 2.0) / (2.0 * (1.0 - x) * (3.0 + x))
}

/// The inverse of [`universal_error`]: the relative amplitude error `x̂` for a normalised
/// error `e` (clamped to the curve's range, `e < 3/8`, so `x̂ ≥ −0.87`).
pub fn amplitude_error_from_error(e: f32) -> f32 {
    let e = e.clamp(-1.0e3, 0.37);
    let b = 3.0 - 2.0 * e;
    (libm::sqrtf(9.0 - 30.0 * e + 16.0 * e * e) - b) / b
}

impl ErrorDetector {
    /// Largest slope `|de/dx|` this detector can have (sets the stability limit of the gain).
    pub fn max_slope(&self) -> f32 {
        match self.kind {
            ErrorDetectorKind::Paper => 4.0 / 3.0,
            ErrorDetectorKind::PhaseReferenced if self.normalise_slope => 1.0,
            ErrorDetectorKind::PhaseReferenced => 4.0 / 3.0,
        }
    }
}

impl Process<ErrorInput, f32, ErrorDetectorState> for ErrorDetector {
    /// The error of one period (see [`ErrorInput`]), with the state's lag compensation.
    #[inline]
    fn process(
        &self,
        state: &mut ErrorDetectorState,
        (c_prime, x1y1, x2y2, cos_2delta): ErrorInput,
    ) -> f32 {
        let lag_compensation = state.lag_compensation;
        match self.kind {
            ErrorDetectorKind::Paper => {
                if c_prime > 0.0 {
                    -x2y2.re.max(x2y2.im) / c_prime
                } else {
                    0.0
                }
            }
            ErrorDetectorKind::PhaseReferenced => {
                // c_n = X_n − iY_n = conj(x_n + i y_n)
                let c1 = x1y1.conj();
                let c2 = x2y2.conj();
                let n = c1.norm_sqr();
                if !(n > 0.0) {
                    return 0.0;
                }
                let e = -(c2 * c1.conj() * lag_compensation).re / n;
                if self.normalise_slope {
                    -amplitude_error_from_error(e / (1.0 - cos_2delta * (1.0 / 3.0)))
                } else {
                    e
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trig::sin_cos_turns;

    /// The closed form against a direct computation of the harmonics of
    /// `cos((1 + x)ψ − δ)` over a period (4000 samples), for many δ.
    #[test]
    fn universal_curve_matches_direct_harmonics() {
        let n = 4000;
        for xi in -16..=16 {
            let x = xi as f32 * 0.05;
            for di in 0..12 {
                let delta = di as f32 * 0.52;
                let (mut x1, mut y1, mut x2, mut y2) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
                for k in 0..n {
                    let turns = (k as f32 + 0.5) / n as f32 - 0.5; // ψ/2π
                    let psi = turns * core::f32::consts::TAU;
                    let y = libm::cosf((1.0 + x) * psi - delta) as f64;
                    let (s1, c1) = sin_cos_turns(turns);
                    let (s2, c2) = sin_cos_turns(2.0 * turns);
                    x1 += 2.0 * y * c1 as f64;
                    y1 += 2.0 * y * s1 as f64;
                    x2 += 2.0 * y * c2 as f64;
                    y2 += 2.0 * y * s2 as f64;
                }
                let s = 1.0 / n as f32;
                let x1y1 = Cf32::new(x1 as f32 * s, y1 as f32 * s);
                let x2y2 = Cf32::new(x2 as f32 * s, y2 as f32 * s);
                let det = ErrorDetector {
                    kind: ErrorDetectorKind::PhaseReferenced,
                    normalise_slope: false,
                };
                let mut st = ErrorDetectorState {
                    lag_compensation: Cf32::ONE,
                };
                let c2d = (x1y1.re * x1y1.re - x1y1.im * x1y1.im) / x1y1.norm_sqr();
                let raw = det.process(&mut st, (1.0, x1y1, x2y2, c2d)) / (1.0 - c2d / 3.0);
                let want = universal_error(x);
                assert!(
                    (raw - want).abs() < 2e-3 * (1.0 + want.abs()),
                    "x={x} δ={delta}: {raw} vs {want}"
                );
                if x > -0.8 {
                    let back = amplitude_error_from_error(raw);
                    assert!((back - x).abs() < 3e-3, "x={x} δ={delta}: x̂={back}");
                    // With the slope normalised the detector reads −x itself, for every δ.
                    let normalised = ErrorDetector {
                        kind: ErrorDetectorKind::PhaseReferenced,
                        normalise_slope: true,
                    };
                    let out = normalised.process(&mut st, (1.0, x1y1, x2y2, c2d));
                    assert!((out + x).abs() < 3e-3, "x={x} δ={delta}: normalised {out}");
                }
            }
        }
    }

    #[test]
    fn inverse_is_exact_on_the_curve() {
        for i in -85..=95 {
            let x = i as f32 * 0.01;
            let e = universal_error(x);
            assert!((amplitude_error_from_error(e) - x).abs() < 1e-4, "{x}");
        }
        assert!(amplitude_error_from_error(0.5) < -0.85);
        assert!(amplitude_error_from_error(f32::NEG_INFINITY).is_finite());
    }
}
