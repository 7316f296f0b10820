//! Read-out correction for the loop's residual amplitude error.
//!
//! The amplitude loop holds `a = a0 (1 + x)` with a small error `x` that the noise of the
//! error detector leaves (its mean over a read-out window is `σ_e/√periods`). The 1f and DC
//! read-outs depend on `x` to first order: with `y = C + A cos((1 + x)ψ − δ)` and
//! `Z_n = X_n + iY_n = 2⟨y e^{inψ}⟩` (crate conventions, `W = A e^{iδ}`),
//!
//! ```text
//! Z_1 = W + x W̄/2,   ⟨y⟩ = C − x Re W,   Z_n = x (−1)^n [W/(n − 1) − W̄/(n + 1)]  (n ≥ 2)
//! ```
//!
//! (from `⟨e^{ikψ}⟩ = sin kπ/(kπ)`), so `|P|` read from `Z_1` and `⟨y⟩` moves by
//! `x |P| (cos 2δ/2 + |P| cos δ)` and δ by `−x sin 2δ/2`. Averaged over a window the
//! read-out inherits the window's mean `x`, which makes its variance exceed the Cramér–Rao
//! bound by a term `∝ var(x̄)`, and the 2f error detector cannot remove it (the loop drives
//! its own mean error to zero, whatever `x̄` is).
//!
//! This block estimates `x` afresh in each period by least squares from the harmonics
//! `n = 2 … 4` (response-corrected), `x̂ = Σ Re(ḡ_n r_n) / Σ |g_n|²` with
//! `g_n = (−1)^n [W/(n − 1) − W̄/(n + 1)]` and `r_n = Z_n` less the harmonics that the
//! Gaussian envelope alone puts there, `W̄ ε_{n+1} + W ε_{n−1}` with `ε_k = ⟨e(ψ) cos kψ⟩`;
//! then corrects `W ← W − x̂ W̄/2`, `C′ ← C′ + x̂ Re W` (the spin-rotator takes `W` in `g_n`,
//! the template and the correction terms from a running mean over ~16 periods, so that the
//! correction is linear in each period's noise and adds no noise-product bias). The harmonics 3f and 4f add the
//! information the 2f lacks (the three hold 85 % of all harmonics' information on `x`), and
//! because `x̂` is a fresh estimate of the true `x` rather than the loop's own error, the
//! corrected window mean no longer depends on `x̄`. The correction is first order: it is
//! applied only while the loop is locked and `|x̂|` is below 5 %.

use crate::complex::Cf32;
use crate::process::Process;

/// Harmonics used: 2, 3, 4.
pub const HARMONICS: [u32; 3] = [2, 3, 4];

/// Largest `|x̂|` for which the first-order correction is applied.
pub const MAX_CORRECTED: f32 = 0.05;

/// Coefficients: for each harmonic `n`, `g_n = (p_n Re W, q_n Im W)` with
/// `p_n = (−1)^n (1/(n−1) − 1/(n+1))`, `q_n = (−1)^n (1/(n−1) + 1/(n+1))`, and the envelope
/// template `(t_n Re W, u_n Im W)` with `t_n = ε_{n+1} + ε_{n−1}`, `u_n = ε_{n−1} − ε_{n+1}`
/// (`ε_k = ⟨e(ψ) cos kψ⟩`); precomputed so that a period costs a few dozen multiplications.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AmplitudeFit {
    eps: [f32; 6],
    p: [f32; 3],
    q: [f32; 3],
    t: [f32; 3],
    u: [f32; 3],
    /// `Σ p_n²`, `Σ q_n²`.
    pp: f32,
    qq: f32,
}

impl AmplitudeFit {
    /// For a relative wavelength spread `spread_rel` (the envelope at the perfect amplitude
    /// is `e(ψ) = exp(−(π s)² ψ²/(2π²))`; 0: none). A 4096-point sum in f64, once.
    pub fn new(spread_rel: f32) -> Self {
        let ps = core::f64::consts::PI * spread_rel as f64;
        let q = 0.5 * ps * ps;
        let n = 4096;
        let mut eps = [0.0f64; 6];
        for k in 0..n {
            let psi = core::f64::consts::PI * (2.0 * (k as f64 + 0.5) / n as f64 - 1.0);
            let e = libm::exp(-q * psi * psi / (core::f64::consts::PI * core::f64::consts::PI));
            // cos jψ by the Chebyshev recurrence (one cosine per point: this runs on the
            // microcontroller when settings change).
            let c1 = libm::cos(psi);
            let (mut prev, mut cur) = (1.0f64, c1);
            eps[0] += e;
            for v in eps.iter_mut().skip(1) {
                *v += e * cur;
                let next = 2.0 * c1 * cur - prev;
                prev = cur;
                cur = next;
            }
        }
        let mut out = [0.0f32; 6];
        for (o, v) in out.iter_mut().zip(eps) {
            *o = (v / n as f64) as f32;
        }
        let mut f = AmplitudeFit {
            eps: out,
            p: [0.0; 3],
            q: [0.0; 3],
            t: [0.0; 3],
            u: [0.0; 3],
            pp: 0.0,
            qq: 0.0,
        };
        for (j, &h) in HARMONICS.iter().enumerate() {
            let hf = h as f32;
            let sign = if h % 2 == 0 { 1.0 } else { -1.0 };
            let (a, b) = (1.0 / (hf - 1.0), 1.0 / (hf + 1.0));
            f.p[j] = sign * (a - b);
            f.q[j] = sign * (a + b);
            let k = h as usize;
            f.t[j] = out[k + 1] + out[k - 1];
            f.u[j] = out[k - 1] - out[k + 1];
            f.pp += f.p[j] * f.p[j];
            f.qq += f.q[j] * f.q[j];
        }
        f
    }
}

impl Process<(Cf32, [Cf32; 3]), Option<f32>, ()> for AmplitudeFit {
    /// `x̂` from the (envelope-corrected) 1f value `w = A e^{iδ}` and the response-corrected
    /// `Z_2, Z_3, Z_4`; `None` when `w` is zero. Stateless.
    #[inline]
    fn process(&self, (): &mut (), (w, z): (Cf32, [Cf32; 3])) -> Option<f32> {
        // g_n = (−1)^n [W/(n−1) − W̄/(n+1)] = (p_n Re W, q_n Im W); the template
        // W̄ ε_{n+1} + W ε_{n−1} = (t_n Re W, u_n Im W).
        let (wr, wi) = (w.re, w.im);
        let mut num = 0.0f32;
        for (j, zj) in z.iter().enumerate() {
            let rr = zj.re - self.t[j] * wr;
            let ri = zj.im - self.u[j] * wi;
            num += self.p[j] * wr * rr + self.q[j] * wi * ri;
        }
        let den = self.pp * wr * wr + self.qq * wi * wi;
        if den > 0.0 { Some(num / den) } else { None }
    }
}

impl AmplitudeFit {
    /// The 1f value and `C′` with the first-order effect of `x` removed.
    #[inline]
    pub fn correct(w: Cf32, c_prime: f32, x: f32) -> (Cf32, f32) {
        Self::correct_with(w, c_prime, w, x)
    }

    /// [`Self::correct`] with the first-order terms computed from `w_ref` (a smoothed 1f
    /// value: the correction is then linear in the period's own noise).
    #[inline]
    pub fn correct_with(w: Cf32, c_prime: f32, w_ref: Cf32, x: f32) -> (Cf32, f32) {
        (w - w_ref.conj().scale(0.5 * x), c_prime + x * w_ref.re)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Lock-in outputs `Z_0 = ⟨y⟩` and `Z_n = 2⟨y e^{inψ}⟩` (n = 1 … 4) of one period of
    /// `y = C + A e(ψ) cos((1 + x)ψ − δ)` sampled at `n` points (in f64).
    fn harmonics(c: f64, a: f64, delta: f64, x: f64, spread: f64, n: usize) -> [Cf32; 5] {
        let q = 0.5 * (core::f64::consts::PI * spread).powi(2);
        let mut z = [(0.0f64, 0.0f64); 5];
        for k in 0..n {
            let psi = core::f64::consts::PI * (2.0 * (k as f64 + 0.5) / n as f64 - 1.0);
            let env = (-q * psi * psi / core::f64::consts::PI.powi(2)).exp();
            let y = c + a * env * ((1.0 + x) * psi - delta).cos();
            z[0].0 += y / n as f64;
            for (h, zh) in z.iter_mut().enumerate().skip(1) {
                zh.0 += 2.0 * y * (h as f64 * psi).cos() / n as f64;
                zh.1 += 2.0 * y * (h as f64 * psi).sin() / n as f64;
            }
        }
        z.map(|(re, im)| Cf32::new(re as f32, im as f32))
    }

    #[test]
    fn recovers_the_amplitude_error_and_corrects_the_readout() {
        let spread = 0.0105;
        let fit = AmplitudeFit::new(spread as f32);
        let (kc, ks, k0) = crate::polarimeter::Polarimeter::envelope_factors(spread as f32);
        let (c, p) = (2.0, 0.36);
        for k in 0..16 {
            let delta = k as f64 * core::f64::consts::TAU / 16.0;
            for x in [-0.01, -0.002, 0.0, 0.003, 0.01] {
                let z = harmonics(c, c * p, delta, x, spread, 4000);
                // The polarimeter's envelope correction of the 1f value and of C.
                let w = Cf32::new(z[1].re / kc, z[1].im / ks);
                let c_prime = z[0].re - k0 * w.re;
                let xh = fit.process(&mut (), (w, [z[2], z[3], z[4]])).unwrap();
                assert!(
                    (xh as f64 - x).abs() < 0.02 * x.abs() + 2e-5,
                    "δ {delta}: {xh} vs {x}"
                );
                let (w2, c2) = AmplitudeFit::correct(w, c_prime, xh);
                let p_raw = w.norm() / c_prime;
                let p_cor = w2.norm() / c2;
                // The raw read-out is off by ~x |P| (cos 2δ/2 + |P| cos δ); the corrected one
                // only to second order (≈ 1.3 x² here).
                assert!(
                    (p_cor as f64 - p).abs() < 3e-5 + 4.0 * x * x,
                    "δ {delta} x {x}: {p_cor} (raw {p_raw})"
                );
                let d_err = crate::complex::Cf32::from_polar(1.0, w2.arg() - delta as f32).arg();
                assert!(
                    (d_err as f64).abs() < 3e-5 + 4.0 * x * x,
                    "δ {delta} x {x}: {d_err}"
                );
                if x.abs() >= 0.01 {
                    let expect = x * p * ((2.0 * delta).cos() / 2.0 + p * delta.cos());
                    assert!(
                        ((p_raw as f64 - p) - expect).abs() < 0.1 * expect.abs() + 1e-4,
                        "raw slope δ {delta}: {} vs {expect}",
                        p_raw as f64 - p
                    );
                }
            }
        }
    }

    #[test]
    fn no_envelope_means_no_template() {
        let f = AmplitudeFit::new(0.0);
        assert!((f.eps[0] - 1.0).abs() < 1e-6);
        assert!(f.eps[1..].iter().all(|e| e.abs() < 1e-6));
        assert_eq!(
            f.process(&mut (), (Cf32::new(0.0, 0.0), [Cf32::new(1.0, 0.0); 3])),
            None
        );
    }
}
