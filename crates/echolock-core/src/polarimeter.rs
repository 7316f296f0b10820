//! Polarisation calculator (paper Fig. S5, `fig:polarisationcalculator`, eq. 4):
//! `|P| = |A1 + iA2| / (C − background)`, `δ = atan2(A2, A1)` from the 1f lock-in and the DC
//! level, optionally corrected for
//!
//! * the apparatus response at f: the measured `A1 + iA2 = X1 + iY1` equals the coil-side
//!   value times `conj(h(f))` (a delay rotates `c1 = X1 − iY1` by `h(f)`), so the correction
//!   divides by `conj(h(f))`;
//! * the Gaussian envelope `e^{−I²/2σ²}` over the ramp: it scales the cosine and sine parts of
//!   the 1f signal by `k_c = 2⟨e cos²ψ⟩` and `k_s = 2⟨e sin²ψ⟩` and adds `k_0 A1` to the DC
//!   level, with `⟨·⟩` the mean over one period. At the perfect amplitude the envelope
//!   exponent over the ramp is `(π s)² ψ²/(2π²)` with `s = σλ/λ0`, independent of the beam
//!   energy, so the factors are constants.

use crate::complex::Cf32;
use crate::process::Process;

/// Polarimeter configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Polarimeter {
    /// Background in detector units, subtracted from C.
    pub background: f32,
    /// Envelope factor of the cosine part, `k_c`.
    pub k_cos: f32,
    /// Envelope factor of the sine part, `k_s`.
    pub k_sin: f32,
    /// DC leakage of the cosine part, `k_0`.
    pub k_dc: f32,
}

/// Polarimeter state: the response correction `1 / conj(h(f))` (1 without one), which the
/// spin-rotator updates as the time of flight changes with the beam energy.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PolarimeterState {
    /// `1 / conj(h(f))` at the current time of flight.
    pub response_correction: Cf32,
}

/// One read-out of the polarimeter.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Polarisation {
    /// |P|.
    pub magnitude: f32,
    /// δ (rad).
    pub phase_rad: f32,
    /// `A1 + iA2` after all corrections (detector units).
    pub a: Cf32,
    /// `C − background` after the envelope correction (detector units).
    pub c_prime: f32,
}

impl Polarimeter {
    /// Envelope factors `(k_c, k_s, k_0)` for relative wavelength spread `spread_rel`,
    /// computed once by a 4096-point sum in f64.
    pub fn envelope_factors(spread_rel: f32) -> (f32, f32, f32) {
        let ps = core::f64::consts::PI * spread_rel as f64;
        let q = 0.5 * ps * ps;
        let n = 4096;
        let (mut kc, mut ks, mut k0) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..n {
            let psi = core::f64::consts::PI * (2.0 * (k as f64 + 0.5) / n as f64 - 1.0);
            let e = libm::exp(-q * psi * psi / (core::f64::consts::PI * core::f64::consts::PI));
            let (s, c) = (libm::sin(psi), libm::cos(psi));
            kc += 2.0 * e * c * c;
            ks += 2.0 * e * s * s;
            k0 += e * c;
        }
        let nn = n as f64;
        ((kc / nn) as f32, (ks / nn) as f32, (k0 / nn) as f32)
    }
}

impl Process<(f32, Cf32), Polarisation, PolarimeterState> for Polarimeter {
    /// |P| and δ from the DC level `c` and the 1f output `x1 + i y1`.
    #[inline]
    fn process(&self, state: &mut PolarimeterState, (c, x1y1): (f32, Cf32)) -> Polarisation {
        let a = x1y1 * state.response_correction;
        let a = Cf32::new(a.re / self.k_cos, a.im / self.k_sin);
        let c_prime = c - self.background - self.k_dc * a.re;
        let magnitude = if c_prime > 0.0 {
            a.norm() / c_prime
        } else {
            0.0
        };
        Polarisation {
            magnitude,
            phase_rad: a.arg(),
            a,
            c_prime,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelope_factors_match_first_order_formula() {
        let s = 0.0105f32;
        let (kc, ks, k0) = Polarimeter::envelope_factors(s);
        let q = 0.5 * (core::f32::consts::PI * s).powi(2);
        let pi2 = core::f32::consts::PI.powi(2);
        assert!((kc - (1.0 - q * (1.0 / 3.0 + 0.5 / pi2))).abs() < 1e-6);
        assert!((ks - (1.0 - q * (1.0 / 3.0 - 0.5 / pi2))).abs() < 1e-6);
        assert!((k0 - 2.0 * q / pi2).abs() < 1e-6);
        let (kc0, ks0, k00) = Polarimeter::envelope_factors(0.0);
        assert!((kc0 - 1.0).abs() < 1e-6 && (ks0 - 1.0).abs() < 1e-6 && k00.abs() < 1e-9);
    }

    #[test]
    fn plain_polarisation() {
        let p = Polarimeter {
            background: 0.1,
            k_cos: 1.0,
            k_sin: 1.0,
            k_dc: 0.0,
        };
        let mut st = PolarimeterState {
            response_correction: Cf32::ONE,
        };
        let r = p.process(&mut st, (2.1, Cf32::from_polar(0.6, 0.4)));
        assert!((r.magnitude - 0.3).abs() < 1e-6 && (r.phase_rad - 0.4).abs() < 1e-6);
        assert_eq!(
            p.process(&mut st, (0.05, Cf32::new(1.0, 0.0))).magnitude,
            0.0
        );
    }
}
