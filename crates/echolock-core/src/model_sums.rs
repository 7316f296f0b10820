//! Closed forms of the sums over a period's samples that the statistics' model
//! ([`crate::sawtooth_model`]) needs: the moments of the lock-in phases and the transient of
//! an offset change through the sampled response.
//!
//! A microcontroller without FPU does f64 in software (about 250 instructions an operation
//! on a Cortex-M0, and 10⁴ for a sine): a sum over a period's samples at a period's end
//! costs tens of milliseconds there. These cost a few hundred operations and three sines.
//! The direct sums they replace remain in [`crate::sawtooth_model`], as the fallback where
//! a closed form does not apply and as the tests' reference.
//!
//! Conventions (crate-wide): lock-in phases `ψ_j = π(2j/N − 1)`, so `e^{iψ_j} = −ρ^j` with
//! `ρ = e^{i2π/N}`; a period's levels at the mid-interval phases `θ_q = ψ_q + π/N`.

use crate::response::SampledFilter;
use core::f64::consts::{PI, TAU};
use core::ops::{Add, Mul, Neg, Sub};

/// A complex number in f64 (the model's internal arithmetic).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct C64 {
    pub re: f64,
    pub im: f64,
}

impl C64 {
    pub const ZERO: C64 = C64 { re: 0.0, im: 0.0 };
    pub const ONE: C64 = C64 { re: 1.0, im: 0.0 };

    pub fn new(re: f64, im: f64) -> Self {
        C64 { re, im }
    }

    /// `e^{iθ}`.
    pub fn from_angle(theta_rad: f64) -> Self {
        let (s, c) = libm::sincos(theta_rad);
        C64 { re: c, im: s }
    }

    pub fn conj(self) -> Self {
        C64::new(self.re, -self.im)
    }

    pub fn scale(self, s: f64) -> Self {
        C64::new(self.re * s, self.im * s)
    }

    /// `self / d` (`d ≠ 0`).
    pub fn div(self, d: C64) -> Self {
        let n = d.re * d.re + d.im * d.im;
        (self * d.conj()).scale(1.0 / n)
    }
}

impl Add for C64 {
    type Output = C64;
    fn add(self, o: C64) -> C64 {
        C64::new(self.re + o.re, self.im + o.im)
    }
}

impl Sub for C64 {
    type Output = C64;
    fn sub(self, o: C64) -> C64 {
        C64::new(self.re - o.re, self.im - o.im)
    }
}

impl Neg for C64 {
    type Output = C64;
    fn neg(self) -> C64 {
        C64::new(-self.re, -self.im)
    }
}

impl Mul for C64 {
    type Output = C64;
    fn mul(self, o: C64) -> C64 {
        C64::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }
}

/// `x^k` by repeated squaring.
pub(crate) fn powi(x: f64, mut k: u32) -> f64 {
    let (mut base, mut out) = (x, 1.0);
    while k > 0 {
        if k & 1 == 1 {
            out *= base;
        }
        base *= base;
        k >>= 1;
    }
    out
}

/// The ramp moments `m_k = (1/N) Σ_j ψ_j e^{ikψ_j}`, k = 0 … 5, exactly:
/// `m_0 = −π/N` and, from `Σ_j j z^j = N/(z − 1)` for `z^N = 1 ≠ z`,
/// `m_k = (−1)^k (2π/N) / (ρ^k − 1)` (`N ≥ 6`).
pub(crate) fn ramp_moments(n: u32) -> [C64; 6] {
    let nn = n as f64;
    let rho = C64::from_angle(TAU / nn);
    let mut out = [C64::new(-PI / nn, 0.0); 6];
    let mut rk = C64::ONE;
    for (k, m) in out.iter_mut().enumerate().skip(1) {
        rk = rk * rho;
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        *m = C64::new(sign * TAU / nn, 0.0).div(rk - C64::ONE);
    }
    out
}

/// Highest power `j` of the phase moments kept for the envelope's series (4 terms of the
/// exponential).
pub(crate) const MAX_MOMENT: usize = 8;

/// The phase moments `M_{j,k} = (1/N) Σ_i ψ_i^j e^{ikψ_i}` for `j = 2 … max_j`
/// (`max_j ≤` [`MAX_MOMENT`]), k = 0 … 5, as reals: the real part for even `j`, the imaginary
/// part for odd `j` (whose real part is `(−π)^j (−1)^k / N`, the lone sample at `ψ = −π`).
/// Rows 0 and 1 are left zero (`M_{0,k} = δ_{k0}`; row 1 is [`ramp_moments`]).
///
/// The phases pair up, `ψ_{N−i} = −ψ_i`, so that the sum runs over half a period with real
/// accumulators, and `e^{ikψ}` comes by rotation (no sine per sample).
pub(crate) fn phase_moments(n: u32, max_j: usize) -> [[f64; 6]; MAX_MOMENT + 1] {
    let max_j = max_j.min(MAX_MOMENT);
    let mut acc = [[0.0f64; 6]; MAX_MOMENT + 1];
    if max_j < 2 {
        return acc;
    }
    let nn = n as f64;
    let rho = C64::from_angle(TAU / nn);
    let mut e = C64::new(-1.0, 0.0);
    for i in 1..n.div_ceil(2) {
        e = e * rho;
        let psi = PI * (2.0 * i as f64 / nn - 1.0);
        let mut powers = [C64::ONE; 6];
        for k in 1..6 {
            powers[k] = powers[k - 1] * e;
        }
        let mut pj = psi;
        for (j, row) in acc.iter_mut().enumerate().take(max_j + 1).skip(2) {
            pj *= psi;
            for (a, p) in row.iter_mut().zip(&powers) {
                *a += pj * if j % 2 == 0 { p.re } else { p.im };
            }
        }
    }
    for (j, row) in acc.iter_mut().enumerate().take(max_j + 1).skip(2) {
        let lone = powi(PI, j as u32) * if j % 2 == 0 { 1.0 } else { -1.0 };
        for (k, a) in row.iter_mut().enumerate() {
            let alt = if k % 2 == 0 { 1.0 } else { -1.0 };
            *a = if j % 2 == 0 {
                (lone * alt + 2.0 * *a) / nn
            } else {
                2.0 * *a / nn
            };
        }
    }
    acc
}

/// The transient's sums: `B_h = Σ_j Y_j e^{ihψ_j}` and `C_h = Σ_j conj(Y_j) e^{ihψ_j}`
/// (h = 0 … 4) over a period's readings, `Y` the response of `filter` (from rest) to the
/// complex levels `U_i = e^{iθ_i}` of the period before and 0 after (`near`), and, for each
/// section, to those levels two periods before (`far`). The real levels `Re(v̄ e^{iθ})` then
/// give `Σ_j y_j e^{ihψ_j} = (v̄ B_h + v C_h)/2` (the filter's coefficients are real).
pub(crate) struct TransientSums {
    pub near: ([C64; 5], [C64; 5]),
    pub far: [([C64; 5], [C64; 5]); 2],
    /// Each section's decay over a period, `p^N`.
    pub period_decay: [f64; 2],
    /// Sections used.
    pub sections: usize,
}

/// [`TransientSums`] in closed form. The levels are geometric in `ρ` within a period
/// (`U_i = g ρ^i`, `g = e^{iθ_0}`), so each section `S_m = p S_{m−1} + a0 U_{m−1−d} +
/// a1 U_{m−2−d}` crosses a stretch of `L` steps of forcing `K ρ^m` in closed form,
/// `S ← p^L S + K ρ^{m_a} (ρ^L − p^L)/(ρ − p)`, and its free decay after the last level is a
/// geometric sum against the harmonics. `None` when the delay `d` is not below `N − 2`
/// samples (the stretches would overlap).
pub(crate) fn transient_sums(filter: &SampledFilter, n: u32) -> Option<TransientSums> {
    let d = filter.delay();
    let nn = n as usize;
    if d + 3 > nn {
        return None;
    }
    let nf = n as f64;
    let rho = C64::from_angle(TAU / nf);
    let rho_inv = rho.conj();
    // ρ^{d+1}: the stretch starts at m = d + 2 (ρ^{d+2}), the forcing's constant has
    // ρ^{−1−d}, the stretch is N − d − 2 long (ρ^{−d−2}).
    let rho_d1 = C64::from_angle(TAU * ((d + 1) % nn) as f64 / nf);
    let rho_d2 = rho_d1 * rho;
    let g = C64::from_angle(PI / nf - PI);
    let mut out = TransientSums {
        near: ([C64::ZERO; 5], [C64::ZERO; 5]),
        far: [([C64::ZERO; 5], [C64::ZERO; 5]); 2],
        period_decay: [0.0; 2],
        sections: filter.sections().len(),
    };
    for (sec, &(a0, a1, p, w)) in filter.sections().iter().enumerate() {
        let (b, c) = (&mut out.near.0, &mut out.near.1);
        // Both levels in a period: F_m = K ρ^m.
        let k_both = g * rho_d1.conj() * (C64::new(a0, 0.0) + rho_inv.scale(a1));
        // The a1 term of a period's last level alone: a1 g ρ^{N−1}.
        let last = (g * rho_inv).scale(a1);
        // Readings m = N + j of the period after the levels (m = 0 … N − 1).
        // m ≤ d: at rest. m = d + 1: the first level's a0 term; then both terms up to
        // m = N − 1 (N − d − 2 steps).
        let mut s = g.scale(a0);
        let pl = powi(p, (nn - d - 2) as u32);
        s = s.scale(pl)
            + k_both * rho_d2 * (rho_d2.conj() - C64::new(pl, 0.0)).div(rho - C64::new(p, 0.0));
        // For j ≤ d the levels still arrive (F = K ρ^{N+j} = K ρ^j), at j = d + 1 the last
        // level's a1 term.
        let mut rj = C64::ONE;
        for j in 0..=d + 1 {
            s = s.scale(p) + if j <= d { k_both * rj } else { last };
            let y = s.scale(w);
            let e1 = -rj;
            let mut e = C64::ONE;
            for h in 0..5 {
                b[h] = b[h] + y * e;
                c[h] = c[h] + y.conj() * e;
                e = e * e1;
            }
            rj = rj * rho;
        }
        // j ∈ [d + 2, N): free decay S_{d+1+u} = p^u S, against e^{ihψ_j} = (−1)^h ρ^{hj}:
        // Σ_{u=1}^{L} (p ρ^h)^u = q (1 − q^L)/(1 − q), L = N − d − 2. Two periods after the
        // levels every reading is free decay: S_j = p^{N − d − 1 + j} S, j = 0 … N − 1, and
        // Σ_{j<N} (p ρ^h)^j = (1 − p^N)/(1 − p ρ^h) (ρ^{hN} = 1).
        let len = (nn - d - 2) as u32;
        let pl = powi(p, len);
        let p_n = powi(p, n);
        let s_far = s.scale(powi(p, (nn - d - 1) as u32));
        let rho_len = rho_d2.conj();
        let (mut rh, mut rh_len, mut rh_j1) = (C64::ONE, C64::ONE, C64::ONE);
        let (fb, fc) = (&mut out.far[sec].0, &mut out.far[sec].1);
        for h in 0..5 {
            let q = rh.scale(p);
            let ql = rh_len.scale(pl);
            let geo = (q * (C64::ONE - ql)).div(C64::ONE - q);
            let sign = if h % 2 == 0 { 1.0 } else { -1.0 };
            let gh = (rh_j1 * geo).scale(sign * w);
            b[h] = b[h] + s * gh;
            c[h] = c[h] + s.conj() * gh;
            let g_far = C64::new(sign * w * (1.0 - p_n), 0.0).div(C64::ONE - q);
            fb[h] = s_far * g_far;
            fc[h] = s_far.conj() * g_far;
            rh = rh * rho;
            rh_len = rh_len * rho_len;
            rh_j1 = rh_j1 * rho_d1;
        }
        out.period_decay[sec] = p_n;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `(1/N) Σ_i ψ_i^j e^{ikψ_i}` summed sample by sample with sines.
    fn direct_moment(n: u32, j: u32, k: u32) -> C64 {
        let mut sum = C64::ZERO;
        for i in 0..n {
            let psi = PI * (2.0 * i as f64 / n as f64 - 1.0);
            sum = sum + C64::from_angle(k as f64 * psi).scale(psi.powi(j as i32));
        }
        sum.scale(1.0 / n as f64)
    }

    #[test]
    fn ramp_moments_are_the_sums() {
        for n in [10u32, 11, 37, 200, 401, 4000] {
            let m = ramp_moments(n);
            for (k, got) in m.iter().enumerate() {
                let want = direct_moment(n, 1, k as u32);
                let err = (*got - want).re.abs().max((*got - want).im.abs());
                assert!(err < 1e-12, "N {n} k {k}: {got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn phase_moments_are_the_sums() {
        for n in [10u32, 11, 37, 200, 401] {
            let m = phase_moments(n, MAX_MOMENT);
            for (j, row) in m.iter().enumerate().skip(2) {
                for (k, &got) in row.iter().enumerate() {
                    let want = direct_moment(n, j as u32, k as u32);
                    let lone = -powi(PI, j as u32) * if k % 2 == 0 { 1.0 } else { -1.0 } / n as f64;
                    let (re, im) = if j % 2 == 0 { (got, 0.0) } else { (lone, got) };
                    let scale = powi(PI, j as u32);
                    let err = (re - want.re).abs().max((im - want.im).abs());
                    assert!(
                        err < 1e-12 * scale,
                        "N {n} j {j} k {k}: ({re}, {im}) vs {want:?}"
                    );
                }
            }
            // Only the rows asked for.
            assert_eq!(phase_moments(n, 4)[5], [0.0; 6]);
        }
    }
}
