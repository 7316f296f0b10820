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

use crate::complex::Cf32;

/// Which error detector drives the amplitude loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorDetectorKind {
    /// The paper's: the larger of the 2f cosine and sine lock-in outputs.
    Paper,
    /// `Re(c2 c1*)/|c1|²` with the 1f → 2f lag compensated (default).
    PhaseReferenced,
}

/// Error detector configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorDetector {
    /// Kind.
    pub kind: ErrorDetectorKind,
    /// `h(f)/h(2f)` for the lag compensation (1 without a response model).
    pub lag_compensation: Cf32,
    /// Divide the phase-referenced error by its phase-dependent slope `1 − cos 2δ / 3`.
    pub normalise_slope: bool,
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

    /// Error from the DC level above background `c_prime`, the measured 1f and 2f outputs
    /// `x1 + iy1`, `x2 + iy2`, and `cos 2δ` of the coil-side phase.
    #[inline]
    pub fn error(&self, c_prime: f32, x1y1: Cf32, x2y2: Cf32, cos_2delta: f32) -> f32 {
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
                let e = -(c2 * c1.conj() * self.lag_compensation).re / n;
                if self.normalise_slope {
                    e / (1.0 - cos_2delta * (1.0 / 3.0))
                } else {
                    e
                }
            }
        }
    }
}
