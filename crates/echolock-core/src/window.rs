//! The read-out of a window of periods: |P| and δ from all the window's statistics at once,
//! with the amplitude error common to the window estimated from the same data (generalised
//! least squares, in f64 on the host; the firmware does not need it).
//!
//! # The model
//!
//! Period `k` of the window gives its statistics `z_k` ([`crate::sawtooth_model`]) with the
//! controller's prior amplitude error `x̃_k` (the tracker's estimate before the period), its
//! centre phase `φ_k` and the reference `(p_ref,k, C′_ref,k)` it used. Its true amplitude
//! error is `x_k = x̃_k + ξ`, with `ξ` the tracker's error, common to the window to first
//! order, and its intensity `C′_k` is free (drifts of the beam intensity cancel in |P|, a
//! ratio). To first order in the small quantities `p − p_ref,k` and `ξ`:
//!
//! ```text
//! z_k − C′_ref [m_k + x̃_k j_k + M_k (p0 − p_ref,k)] = (C′_k − C′_ref) m_k + C′_ref [M_k, j_k] β + noise
//! ```
//!
//! with `β = (Re(p − p0), Im(p − p0), ξ)` the window's unknowns, `p0` the first period's
//! reference, `m_k`, `j_k` the statistics per unit `C′` and their `x` derivative at
//! `w = p_ref,k e^{−iφ_k}` and `M_k` their derivative with respect to `p`. Each period's
//! `C′_k` is profiled out (the projection `P_k = W_k − W_k m (mᵀW_k m)⁻¹ mᵀ W_k`), and the
//! normal equations `Σ Aᵀ P_k A β = Σ Aᵀ P_k y` accumulate: the window costs nine numbers,
//! whatever its length. The weights `W_k` are the inverse of the Poisson covariance of the
//! statistics ([`poisson_covariance`]) times the controller's noise estimate, so the
//! estimate is the efficient one for counting noise, and its covariance is `(Σ Aᵀ P A)⁻¹`
//! scaled by the window's own `χ²/dof` (reported; it is about 1 when the noise model is
//! right).
//!
//! The magnitude is taken once, of the window's `p̂`: its Rice bias is that of the window's
//! noise, not of a period's.

// Index loops read as the matrix algebra they implement (normal equations, Cholesky).
#![allow(clippy::needless_range_loop)]

use crate::complex::Cf32;
use crate::sawtooth_model::{Harmonics, OffsetHistory, STATISTICS, SawtoothModel};

/// What the controller reports with each period for the window read-out.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PeriodStatistics {
    /// The period's statistics (response-corrected, DC above background).
    pub harmonics: Harmonics,
    /// The controller's centre phase `φ = π c / a` of the period (rad).
    pub centre_phase_rad: f32,
    /// The centre offsets before it (for the transient they leave).
    pub offset: OffsetHistory,
    /// The prior amplitude error `x̃ = ln a − θ̂⁻` of the period.
    pub prior_amplitude_error: f32,
    /// The reference polarisation `p_ref` (sample-referred).
    pub reference_polarisation: Cf32,
    /// The reference level `C′_ref` (detector units).
    pub reference_level: f32,
    /// The background (detector units) relative to `C′_ref`.
    pub background_rel: f32,
    /// The noise estimate σ² of one component of a harmonic (detector units²), from earlier
    /// periods, times the lock-ins' correlation between periods (1 for the boxcar; for
    /// low-pass lock-ins their outputs' memory makes the periods' errors correlated: the
    /// window, which takes the periods as independent, then gets the variance their mean
    /// has).
    pub noise_variance: f32,
    /// Whether the controller was tracking, with its estimate to better than 1 % and no
    /// change of the centre offset at the period's start.
    pub usable: bool,
}

/// The read-out of a window.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WindowEstimate {
    /// |P|.
    pub polarisation: f64,
    /// δ (rad), sample-referred.
    pub phase_rad: f64,
    /// Standard deviations of |P| and δ (rad), scaled by `χ²/dof` when it exceeds 1.
    pub polarisation_std: f64,
    /// See `polarisation_std`.
    pub phase_std_rad: f64,
    /// The window's common amplitude error `ξ̂` (the tracker's mean error) and its std.
    pub amplitude_error: f64,
    /// See `amplitude_error`.
    pub amplitude_error_std: f64,
    /// `χ²` per degree of freedom of the window's fit.
    pub chi2_per_dof: f64,
    /// Periods used.
    pub periods: u64,
}

/// The accumulated normal equations of a window.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Window {
    anchor: Option<(f64, f64)>,
    g: [[f64; 3]; 3],
    h: [f64; 3],
    s: f64,
    periods: u64,
}

impl Window {
    /// An empty window.
    pub fn new() -> Self {
        Self::default()
    }

    /// Periods in the window.
    pub fn periods(&self) -> u64 {
        self.periods
    }

    /// Add a period (ignored unless `stats.usable` and finite), with the model the
    /// controller used (its moments; the centre phase is the period's own).
    pub fn add(&mut self, stats: &PeriodStatistics, model: &SawtoothModel) {
        if !stats.usable
            || !stats.harmonics.is_finite()
            || !stats.reference_polarisation.is_finite()
            || !(stats.reference_level > 0.0)
            || !(stats.noise_variance > 0.0)
            || !stats.prior_amplitude_error.is_finite()
            || !stats.centre_phase_rad.is_finite()
        {
            return;
        }
        let phi = stats.centre_phase_rad;
        let pr = stats.reference_polarisation;
        let anchor = *self.anchor.get_or_insert((pr.re as f64, pr.im as f64));
        let rot = Cf32::from_polar(1.0, -phi);
        let w = pr * rot;
        let dphi = &stats.offset;
        let m = wide(&model.mean(w, phi, dphi));
        let zero = wide(&model.mean(Cf32::new(0.0, 0.0), phi, dphi));
        let mre = wide(&model.mean(rot, phi, dphi));
        let mim = wide(&model.mean(Cf32::new(0.0, 1.0) * rot, phi, dphi));
        let j = wide(&model.x_column(w, phi));
        let c = stats.reference_level as f64;
        let xt = stats.prior_amplitude_error as f64;
        let dp = (anchor.0 - pr.re as f64, anchor.1 - pr.im as f64);
        let z = wide(&stats.harmonics.to_array());
        let mut a = [[0.0f64; 3]; STATISTICS];
        let mut y = [0.0f64; STATISTICS];
        let mut u = [0.0f64; STATISTICS];
        for k in 0..STATISTICS {
            let (cr, ci) = (mre[k] - zero[k], mim[k] - zero[k]);
            a[k] = [c * cr, c * ci, c * j[k]];
            y[k] = z[k] - c * (m[k] + xt * j[k] + cr * dp.0 + ci * dp.1);
            u[k] = m[k] + xt * j[k];
        }
        let rho = (w.re as f64, w.im as f64);
        let b = (stats.background_rel as f64).max(0.0);
        let cov = poisson_covariance((rho.0 / (1.0 + b), rho.1 / (1.0 + b)));
        let Some(mut wm) = invert_spd(&cov) else {
            return;
        };
        let s2 = stats.noise_variance as f64;
        for row in wm.iter_mut() {
            for v in row.iter_mut() {
                *v /= s2;
            }
        }
        // P = W − (W u)(uᵀ W u)⁻¹ (uᵀ W).
        let wu = mat_vec(&wm, &u);
        let uwu = dot(&u, &wu);
        if !(uwu > 0.0) {
            return;
        }
        let pmul = |v: &[f64; STATISTICS]| {
            let wv = mat_vec(&wm, v);
            let f = dot(&u, &wv) / uwu;
            let mut out = [0.0; STATISTICS];
            for k in 0..STATISTICS {
                out[k] = wv[k] - f * wu[k];
            }
            out
        };
        let cols: [[f64; STATISTICS]; 3] =
            core::array::from_fn(|q| core::array::from_fn(|k| a[k][q]));
        let pcols = cols.map(|col| pmul(&col));
        let py = pmul(&y);
        for q in 0..3 {
            for r in 0..3 {
                self.g[q][r] += dot(&cols[q], &pcols[r]);
            }
            self.h[q] += dot(&cols[q], &py);
        }
        self.s += dot(&y, &py);
        self.periods += 1;
    }

    /// The window's read-out; `None` with fewer than two periods or a singular fit.
    pub fn estimate(&self) -> Option<WindowEstimate> {
        let anchor = self.anchor?;
        if self.periods < 2 {
            return None;
        }
        let inv = invert3(&self.g)?;
        let beta: [f64; 3] = core::array::from_fn(|q| dot3(&inv[q], &self.h));
        let chi2 = (self.s - dot3(&self.h, &beta)).max(0.0);
        let dof = (self.periods as f64) * (STATISTICS as f64 - 1.0) - 3.0;
        let chi2_per_dof = chi2 / dof;
        let scale = chi2_per_dof.max(1.0);
        let (pr, pi) = (anchor.0 + beta[0], anchor.1 + beta[1]);
        let mag = libm::sqrt(pr * pr + pi * pi);
        let phase = libm::atan2(pi, pr);
        let (c, s) = (libm::cos(phase), libm::sin(phase));
        let gp = [c, s];
        let gd = if mag > 0.0 {
            [-s / mag, c / mag]
        } else {
            [f64::INFINITY, f64::INFINITY]
        };
        let quad = |g: &[f64; 2]| {
            g[0] * g[0] * inv[0][0] + 2.0 * g[0] * g[1] * inv[0][1] + g[1] * g[1] * inv[1][1]
        };
        Some(WindowEstimate {
            polarisation: mag,
            phase_rad: phase,
            polarisation_std: libm::sqrt(quad(&gp) * scale),
            phase_std_rad: libm::sqrt(quad(&gd) * scale),
            amplitude_error: beta[2],
            amplitude_error_std: libm::sqrt(inv[2][2] * scale),
            chi2_per_dof,
            periods: self.periods,
        })
    }
}

/// The covariance of a period's nine statistics under counting noise, in units of the
/// variance of one component of a harmonic at |P| = 0, for `ρ = W / C_total` (lock-in
/// frame, `C_total` the mean level including the background). From
/// `cov(Z_a, Z̄_b) ∝ ⟨μ e^{i(a−b)ψ}⟩`, `cov(Z_a, Z_b) ∝ ⟨μ e^{i(a+b)ψ}⟩` with
/// `μ ∝ 1 + Re(ρ̄ e^{iψ})` (the envelope and `x` neglected in the noise): with
/// `q(k) = δ_k0 + (ρ/2) δ_k1 + (ρ̄/2) δ_{k,−1}`,
/// `cov(X_a, X_b) = Re[q(a+b) + q(a−b)]`, `cov(Y_a, Y_b) = Re[q(a−b) − q(a+b)]`,
/// `cov(X_a, Y_b) = Im q(a+b) + Im q(b−a)`, and the DC level is `X_0/2`.
pub fn poisson_covariance(rho: (f64, f64)) -> [[f64; STATISTICS]; STATISTICS] {
    let q = |k: i32| -> (f64, f64) {
        match k {
            0 => (1.0, 0.0),
            1 => (0.5 * rho.0, 0.5 * rho.1),
            -1 => (0.5 * rho.0, -0.5 * rho.1),
            _ => (0.0, 0.0),
        }
    };
    // Index → (harmonic, is_sine).
    let idx = |i: usize| -> (i32, bool) {
        if i == 0 {
            (0, false)
        } else {
            (i.div_ceil(2) as i32, i % 2 == 0)
        }
    };
    let mut c = [[0.0f64; STATISTICS]; STATISTICS];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            let ((a, sa), (b, sb)) = (idx(i), idx(j));
            let val = match (sa, sb) {
                (false, false) => q(a + b).0 + q(a - b).0,
                (true, true) => q(a - b).0 - q(a + b).0,
                (false, true) => q(a + b).1 + q(b - a).1,
                (true, false) => q(a + b).1 + q(a - b).1,
            };
            let scale = if i == 0 { 0.5 } else { 1.0 } * if j == 0 { 0.5 } else { 1.0 };
            *v = val * scale;
        }
    }
    c
}

fn wide(v: &[f32; STATISTICS]) -> [f64; STATISTICS] {
    v.map(|x| x as f64)
}

fn dot(a: &[f64; STATISTICS], b: &[f64; STATISTICS]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn dot3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn mat_vec(m: &[[f64; STATISTICS]; STATISTICS], v: &[f64; STATISTICS]) -> [f64; STATISTICS] {
    core::array::from_fn(|i| dot(&m[i], v))
}

/// Inverse of a symmetric positive-definite matrix by Cholesky; `None` if it is not.
fn invert_spd(a: &[[f64; STATISTICS]; STATISTICS]) -> Option<[[f64; STATISTICS]; STATISTICS]> {
    const N: usize = STATISTICS;
    let mut l = [[0.0f64; N]; N];
    for i in 0..N {
        for j in 0..=i {
            let mut s = a[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            if i == j {
                if !(s > 0.0) {
                    return None;
                }
                l[i][i] = libm::sqrt(s);
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    // Columns of L⁻¹, then A⁻¹ = L⁻ᵀ L⁻¹.
    let mut li = [[0.0f64; N]; N];
    for c in 0..N {
        for i in c..N {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                s -= l[i][k] * li[k][c];
            }
            li[i][c] = s / l[i][i];
        }
    }
    let mut inv = [[0.0f64; N]; N];
    for i in 0..N {
        for j in 0..N {
            let mut s = 0.0;
            for k in i.max(j)..N {
                s += li[k][i] * li[k][j];
            }
            inv[i][j] = s;
        }
    }
    Some(inv)
}

/// Inverse of a symmetric 3×3 matrix (cofactors); `None` if singular.
fn invert3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c =
        |r0: usize, r1: usize, c0: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    let cof = [
        [c(1, 2, 1, 2), -c(1, 2, 0, 2), c(1, 2, 0, 1)],
        [-c(0, 2, 1, 2), c(0, 2, 0, 2), -c(0, 2, 0, 1)],
        [c(0, 1, 1, 2), -c(0, 1, 0, 2), c(0, 1, 0, 1)],
    ];
    let det = m[0][0] * cof[0][0] + m[0][1] * cof[0][1] + m[0][2] * cof[0][2];
    let scale = m[0][0].abs() * m[1][1].abs() * m[2][2].abs();
    if !(det.abs() > 1e-14 * scale) || !det.is_finite() {
        return None;
    }
    let mut inv = [[0.0; 3]; 3];
    for (i, row) in inv.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = cof[j][i] / det;
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The covariance formula against the sample-level definition: statistics are sums of
    /// independent samples whose variance is proportional to their mean.
    #[test]
    fn poisson_covariance_matches_the_sample_sums() {
        const N: usize = 400;
        let n = N;
        let rho = (0.25f64, -0.31f64);
        let mut basis = [[0.0f64; STATISTICS]; N];
        let mut var = [0.0f64; N];
        for i in 0..n {
            let psi = core::f64::consts::PI * (2.0 * i as f64 / n as f64 - 1.0);
            basis[i][0] = 1.0 / n as f64;
            for h in 1..=4 {
                basis[i][2 * h - 1] = 2.0 * libm::cos(h as f64 * psi) / n as f64;
                basis[i][2 * h] = 2.0 * libm::sin(h as f64 * psi) / n as f64;
            }
            // μ ∝ 1 + Re(ρ̄ e^{iψ}) = 1 + ρ_re cos ψ + ρ_im sin ψ.
            var[i] = 1.0 + rho.0 * libm::cos(psi) + rho.1 * libm::sin(psi);
        }
        // Unit: the variance of a harmonic's component at ρ = 0 is 2/N per unit variance.
        let unit = 2.0 / n as f64;
        let formula = poisson_covariance(rho);
        for a in 0..STATISTICS {
            for b in 0..STATISTICS {
                let direct: f64 = (0..n).map(|i| basis[i][a] * basis[i][b] * var[i]).sum();
                assert!(
                    (direct / unit - formula[a][b]).abs() < 1e-9,
                    "[{a}][{b}]: {} vs {}",
                    direct / unit,
                    formula[a][b]
                );
            }
        }
        let inv = invert_spd(&formula).unwrap();
        for i in 0..STATISTICS {
            for j in 0..STATISTICS {
                let e: f64 = (0..STATISTICS).map(|k| formula[i][k] * inv[k][j]).sum();
                assert!((e - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    /// Noise-free periods with a common amplitude error and a drifting intensity: the window
    /// finds |P|, δ and ξ exactly (to the linearisation), from a reference that is off.
    #[test]
    fn recovers_the_polarisation_and_the_common_error() {
        let phi = -0.6f32;
        let model = SawtoothModel::new(200.0, 0.0105, phi);
        let p_true = Cf32::from_polar(0.3582, 0.4);
        let xi = 0.002f32;
        let mut win = Window::new();
        for k in 0..40 {
            let c_k = 2.0 * (1.0 + 0.01 * (k as f32 * 0.3).sin());
            let xt = 0.001 * (k as f32 * 0.7).cos();
            let x = xt + xi;
            let w = p_true * Cf32::from_polar(1.0, -phi);
            let mean = model.mean(w, phi, &OffsetHistory::NONE);
            let col = model.x_column(w, phi);
            let z: [f32; STATISTICS] = core::array::from_fn(|j| c_k * (mean[j] + x * col[j]));
            let stats = PeriodStatistics {
                harmonics: Harmonics::from_array(&z),
                centre_phase_rad: phi,
                offset: OffsetHistory::NONE,
                prior_amplitude_error: xt,
                reference_polarisation: p_true * Cf32::from_polar(1.0 + 0.002, 0.003),
                reference_level: 2.0,
                background_rel: 0.0,
                noise_variance: 1e-6,
                usable: true,
            };
            win.add(&stats, &model);
        }
        let e = win.estimate().unwrap();
        assert!((e.polarisation - 0.3582).abs() < 2e-5, "{e:?}");
        assert!((e.phase_rad - 0.4).abs() < 5e-5, "{e:?}");
        assert!((e.amplitude_error - xi as f64).abs() < 5e-5, "{e:?}");
        assert_eq!(e.periods, 40);
        let unusable = PeriodStatistics {
            usable: false,
            ..Default::default()
        };
        win.add(&unusable, &model);
        assert_eq!(win.periods(), 40);
        // Nor a period without a reference level (C′_ref = 0 scales its columns to zero).
        let dark = PeriodStatistics {
            usable: true,
            noise_variance: 1e-6,
            reference_level: 0.0,
            ..Default::default()
        };
        win.add(&dark, &model);
        assert_eq!(win.periods(), 40);
        assert_eq!(win.estimate().unwrap(), e);
    }
}
