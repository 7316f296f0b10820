//! One period's estimate of the amplitude error `x = a/a0 − 1` from all its statistics
//! (DC, 1f–4f; [`crate::sawtooth_model`]), linear in the period's noise.
//!
//! The statistics are linear in the period's level `C′`, its polarisation `W = C′ w`
//! (lock-in frame) and, to first order, in `C′ x`:
//!
//! ```text
//! z ≈ C′ e_0 + L(W) + x C′_ref j(w_ref)
//! ```
//!
//! (`e_0` the DC unit, `L` the linear part of the model's mean, `j` the derivative with
//! respect to `x`, whose shape is taken at the reference `w_ref` of earlier periods and whose
//! scale at their level `C′_ref`). Weighted least squares with the white-noise weights
//! ([`crate::sawtooth_model::WHITE_WEIGHTS`]) for the four unknowns `(C′, Re W, Im W, x)`
//! gives `x̂` and `var(x̂) = σ² (NᵀWN)⁻¹_xx`, with `σ²` the variance of one component of a
//! harmonic, which the caller estimates from the weighted residuals of earlier periods
//! (`E[rᵀWr] = 5σ²`: nine statistics, four unknowns).
//!
//! Everything that multiplies the period's statistics comes from earlier periods, so `x̂` is
//! linear in this period's noise: its mean is the true `x` (to first order in `x`) at every
//! |P|, however noisy the period. Since `C′` and `W` are the period's own, a change of the
//! sample's |P| or δ (or of the intensity) does not leak into `x̂`; a reference that is off
//! only scales it. As |P| → 0, `j → 0` and the variance grows without bound: the estimate
//! carries no information, and says so.

// Index loops read as the matrix algebra they implement (normal equations, Cholesky).
#![allow(clippy::needless_range_loop)]

use crate::complex::Cf32;
use crate::sawtooth_model::{STATISTICS, WHITE_WEIGHTS};

/// Degrees of freedom of one period's residual (nine statistics, four unknowns).
pub const RESIDUAL_DOF: f32 = 5.0;

/// One period's fit.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PeriodFit {
    /// The period's `C′` (detector units).
    pub c_prime: f32,
    /// The period's `W = C′ w` (lock-in frame, detector units).
    pub w: Cf32,
    /// `x̂`, the relative amplitude error of the period.
    pub amplitude_error: f32,
    /// `var(x̂) / σ²` (σ²: the variance of a harmonic's component).
    pub variance_per_noise: f32,
    /// The variance of a component of `W`, per `σ²` (the mean of the two).
    pub polarisation_variance_per_noise: f32,
    /// The weighted residual `rᵀWr` (detector units²).
    pub residual: f32,
    /// The normal matrix `NᵀWN` of `(C′, Re W, Im W, x)`: the period's information on them
    /// per `1/σ²`.
    pub normal: [[f32; 4]; 4],
    /// Its inverse, the covariance of the four per `σ²`.
    pub covariance_per_noise: [[f32; 4]; 4],
}

impl PeriodFit {
    /// The variance of a component of the polarisation `p = W e^{iφ} / C′`, per `σ²` (the
    /// mean of the two): `W`'s and `C′`'s uncertainties and their covariance propagated,
    /// `J Σ Jᵀ` with `∂(W/C′)/∂C′ = −W/C′²` (the rotation keeps the variance).
    pub fn sample_polarisation_variance_per_noise(&self) -> f32 {
        let s = &self.covariance_per_noise;
        let c = self.c_prime;
        let mut sum = 0.0f32;
        for (k, wk) in [(1usize, self.w.re), (2, self.w.im)] {
            // J = [−W_k/C′², δ_{1k}/C′, δ_{2k}/C′] over (C′, Re W, Im W).
            let j0 = -wk / (c * c);
            let jk = 1.0 / c;
            sum += j0 * j0 * s[0][0] + 2.0 * j0 * jk * s[0][k] + jk * jk * s[k][k];
        }
        0.5 * sum
    }
}

/// The columns of the model that do not depend on the references: `e_0`, `L(1)`, `L(i)`,
/// from the model's mean per unit `C′` at `w = 0`, `1` and `i`.
pub fn level_columns(
    mean0: &[f32; STATISTICS],
    mean1: &[f32; STATISTICS],
    mean_i: &[f32; STATISTICS],
) -> [[f32; STATISTICS]; 3] {
    [
        *mean0,
        core::array::from_fn(|k| mean1[k] - mean0[k]),
        core::array::from_fn(|k| mean_i[k] - mean0[k]),
    ]
}

/// Fit the statistics `z` (DC above background first) with the level columns (see
/// [`level_columns`]) and the `x` column `x_col` (per unit `C′`) at the reference level
/// `c_ref` (> 0). `None` if the columns are not independent (|P| = 0 exactly, or
/// non-finite input).
#[inline]
pub fn fit_period(
    z: &[f32; STATISTICS],
    level: &[[f32; STATISTICS]; 3],
    x_col: &[f32; STATISTICS],
    c_ref: f32,
) -> Option<PeriodFit> {
    if !(c_ref > 0.0) {
        return None;
    }
    let col = |q: usize, k: usize| if q < 3 { level[q][k] } else { c_ref * x_col[k] };
    // Normal equations N β = b, N = AᵀWA (4×4), b = AᵀWz.
    let mut n = [[0.0f32; 4]; 4];
    let mut b = [0.0f32; 4];
    for k in 0..STATISTICS {
        let w = WHITE_WEIGHTS[k];
        for q in 0..4 {
            let a = w * col(q, k);
            b[q] += a * z[k];
            for r in q..4 {
                n[q][r] += a * col(r, k);
            }
        }
    }
    for q in 0..4 {
        for r in 0..q {
            n[q][r] = n[r][q];
        }
    }
    let inv = invert(&n)?;
    // β = N⁻¹ b, then once refined by the same solve of the residual's normal equations,
    // `β += N⁻¹ AᵀW(z − Aβ)`: the normal equations square the columns' condition (the
    // x column and W's are close to parallel when W is near real or imaginary), and in
    // f32 the first solve alone leaves errors up to 2e-6 rad in a noiseless period's δ
    // (after the refinement: f32's last bit, as a solve in f64 gives).
    // The residual's weighted sum of squares and `AᵀW r`.
    let residual = |beta: &[f32; 4]| {
        let mut ar = [0.0f32; 4];
        let mut rss = 0.0f32;
        for k in 0..STATISTICS {
            let fitted: f32 = (0..4).map(|q| beta[q] * col(q, k)).sum();
            let r = z[k] - fitted;
            rss += WHITE_WEIGHTS[k] * r * r;
            for (q, ar) in ar.iter_mut().enumerate() {
                *ar += WHITE_WEIGHTS[k] * col(q, k) * r;
            }
        }
        (rss, ar)
    };
    let mut beta: [f32; 4] = core::array::from_fn(|q| (0..4).map(|r| inv[q][r] * b[r]).sum());
    let (_, ar) = residual(&beta);
    for (q, beta) in beta.iter_mut().enumerate() {
        *beta += (0..4).map(|r| inv[q][r] * ar[r]).sum::<f32>();
    }
    let (rss, _) = residual(&beta);
    let fit = PeriodFit {
        c_prime: beta[0],
        w: Cf32::new(beta[1], beta[2]),
        amplitude_error: beta[3],
        variance_per_noise: inv[3][3],
        polarisation_variance_per_noise: 0.5 * (inv[1][1] + inv[2][2]),
        residual: rss,
        normal: n,
        covariance_per_noise: inv,
    };
    (fit.amplitude_error.is_finite()
        && fit.variance_per_noise > 0.0
        && fit.variance_per_noise.is_finite())
    .then_some(fit)
}

/// Inverse of a symmetric positive-definite N×N matrix (Cholesky, scaled to unit diagonal
/// first: the columns' units differ); `None` if it is not positive definite.
pub(crate) fn invert<const N: usize>(a: &[[f32; N]; N]) -> Option<[[f32; N]; N]> {
    let mut d = [0.0f32; N];
    for i in 0..N {
        if !(a[i][i] > 0.0) || !a[i][i].is_finite() {
            return None;
        }
        d[i] = 1.0 / libm::sqrtf(a[i][i]);
    }
    let s: [[f32; N]; N] =
        core::array::from_fn(|i| core::array::from_fn(|j| a[i][j] * d[i] * d[j]));
    let mut l = [[0.0f32; N]; N];
    for i in 0..N {
        for j in 0..=i {
            let mut v = s[i][j];
            for k in 0..j {
                v -= l[i][k] * l[j][k];
            }
            if i == j {
                if !(v > 1e-6) {
                    return None;
                }
                l[i][i] = libm::sqrtf(v);
            } else {
                l[i][j] = v / l[j][j];
            }
        }
    }
    let mut li = [[0.0f32; N]; N];
    for c in 0..N {
        for i in c..N {
            let mut v = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                v -= l[i][k] * li[k][c];
            }
            li[i][c] = v / l[i][i];
        }
    }
    let mut inv = [[0.0f32; N]; N];
    for i in 0..N {
        for j in 0..N {
            let mut v = 0.0;
            for k in i.max(j)..N {
                v += li[k][i] * li[k][j];
            }
            inv[i][j] = v * d[i] * d[j];
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sawtooth_model::OffsetHistory;
    use crate::sawtooth_model::SawtoothModel;

    fn columns(model: &SawtoothModel) -> [[f32; STATISTICS]; 3] {
        level_columns(
            &model.mean(Cf32::new(0.0, 0.0), 0.6, &OffsetHistory::NONE),
            &model.mean(Cf32::new(1.0, 0.0), 0.6, &OffsetHistory::NONE),
            &model.mean(Cf32::new(0.0, 1.0), 0.6, &OffsetHistory::NONE),
        )
    }

    fn gauss(state: &mut u64) -> f32 {
        let mut u = || {
            *state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((*state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (u(), u());
        (libm::sqrt(-2.0 * libm::log(a)) * libm::cos(core::f64::consts::TAU * b)) as f32
    }

    /// Exact on model data (also with a reference that is off, which only scales x̂), and
    /// unbiased with the spread it claims on noisy data (white Gaussian noise, fixed seed).
    #[test]
    fn recovers_x_with_the_claimed_variance() {
        let phi = 0.6f32;
        let model = SawtoothModel::new(200.0, 0.0105, phi);
        let level = columns(&model);
        let c = 2.0f32;
        for k in 0..6 {
            let w = Cf32::from_polar(0.3, k as f32 * 1.1 - 3.0);
            let mean = model.mean(w, phi, &OffsetHistory::NONE);
            let col = model.x_column(w, phi);
            let x = 0.004f32;
            let z: [f32; STATISTICS] = core::array::from_fn(|j| c * (mean[j] + x * col[j]));
            let f = fit_period(&z, &level, &col, c).unwrap();
            assert!((f.amplitude_error - x).abs() < 2e-6, "{f:?}");
            assert!((f.c_prime - c).abs() < 1e-5);
            assert!((f.w - w.scale(c)).norm() < 1e-5);
            assert!(f.residual < 1e-9);
            // A changed sample (|P| and δ) with the old reference: x̂ stays, scaled.
            let w2 = Cf32::from_polar(0.1, k as f32 * 1.1 - 1.0);
            let z2: [f32; STATISTICS] = core::array::from_fn(|j| {
                c * (model.mean(w2, phi, &OffsetHistory::NONE)[j] + x * model.x_column(w2, phi)[j])
            });
            let f2 = fit_period(&z2, &level, &col, c).unwrap();
            assert!(f2.amplitude_error.abs() < 2.0 * x, "{f2:?}");
            let z0: [f32; STATISTICS] =
                core::array::from_fn(|j| c * model.mean(w2, phi, &OffsetHistory::NONE)[j]);
            let f0 = fit_period(&z0, &level, &col, c).unwrap();
            assert!(f0.amplitude_error.abs() < 1e-6, "{f0:?}");
            // Noise: σ per component, σ/√2 on the DC.
            let sigma = 0.01f32;
            let mut state = 0x1234_5678_9abc_def0u64 + k as u64;
            let runs = 4000;
            let (mut sum, mut sum2, mut rss) = (0.0f64, 0.0f64, 0.0f64);
            // W's components: sums and sums of squares about the true C′w.
            let (mut sum_w, mut sum_w2) = ([0.0f64; 2], 0.0f64);
            for _ in 0..runs {
                let zn: [f32; STATISTICS] = core::array::from_fn(|j| {
                    z[j] + sigma * gauss(&mut state) / libm::sqrtf(WHITE_WEIGHTS[j])
                });
                let f = fit_period(&zn, &level, &col, c).unwrap();
                sum += f.amplitude_error as f64;
                sum2 += (f.amplitude_error as f64) * (f.amplitude_error as f64);
                rss += f.residual as f64;
                let dw = f.w - w.scale(c);
                sum_w[0] += dw.re as f64;
                sum_w[1] += dw.im as f64;
                sum_w2 += (dw.re as f64).powi(2) + (dw.im as f64).powi(2);
            }
            let m = sum / runs as f64;
            let var = sum2 / runs as f64 - m * m;
            let claimed = (sigma * sigma * f.variance_per_noise) as f64;
            assert!(
                (m - x as f64).abs() < 4.0 * libm::sqrt(claimed / runs as f64),
                "bias {}",
                m - x as f64
            );
            assert!((var / claimed - 1.0).abs() < 0.1, "{var} vs {claimed}");
            // The polarisation's claimed variance (mean of the two components'): the
            // Monte Carlo's relative error on it is √(1/runs) = 1.6 % (two components of
            // `runs` draws each), so 10 % is over 6 of its errors.
            let claimed_w = (sigma * sigma * f.polarisation_variance_per_noise) as f64;
            let var_w = 0.5 * sum_w2 / runs as f64;
            assert!(
                (var_w / claimed_w - 1.0).abs() < 0.1,
                "{var_w} vs {claimed_w}"
            );
            for s in sum_w {
                assert!((s / runs as f64).abs() < 4.0 * libm::sqrt(claimed_w / runs as f64));
            }
            let s2 = rss / runs as f64 / RESIDUAL_DOF as f64;
            assert!((s2 / (sigma * sigma) as f64 - 1.0).abs() < 0.05, "{s2}");
        }
    }

    #[test]
    fn no_polarisation_no_estimate() {
        let model = SawtoothModel::new(200.0, 0.0, 0.0);
        let w = Cf32::new(0.0, 0.0);
        let z = [1.0f32; STATISTICS];
        assert!(fit_period(&z, &columns(&model), &model.x_column(w, 0.0), 1.0).is_none());
    }

    /// A statistic that is not finite gives no fit (the columns, from earlier periods, are
    /// fine: only the estimate would be NaN).
    #[test]
    fn non_finite_statistics_no_estimate() {
        let model = SawtoothModel::new(200.0, 0.0105, 0.6);
        let w = Cf32::from_polar(0.3, 0.5);
        let col = model.x_column(w, 0.6);
        let mean = model.mean(w, 0.6, &OffsetHistory::NONE);
        assert!(fit_period(&mean, &columns(&model), &col, 1.0).is_some());
        for bad in [f32::NAN, f32::INFINITY] {
            let mut z = mean;
            z[3] = bad;
            assert!(fit_period(&z, &columns(&model), &col, 1.0).is_none());
        }
    }
}
