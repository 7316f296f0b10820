//! Cramér–Rao bounds for a polarisation measurement (PHYSICS.md §7; Kay, *Fundamentals of
//! Statistical Signal Processing: Estimation Theory*, 1993, ch. 3).
//!
//! Signal model: readings at phase-coil currents `I_m`,
//!
//! `μ_m = bkg + C′ [1 + w_m |P| cos(Ω x_m − δ)]`,  `x_m = I_m − I0`,  `w_m = e^{−x_m²/2σ²}`,
//!
//! with unknowns `θ = (|P|, δ, C′)`. For independent readings with variances `v_m` the
//! Fisher information is `F = Σ_m ∇μ_m ∇μ_mᵀ / v_m`, and `var(θ̂_k) ≥ (F⁻¹)_kk` for any
//! unbiased estimator. Two noise models share this form:
//!
//! * **Gaussian**: `v_m = σ_n²` (white noise of known level);
//! * **Poisson**: reading m is `k_m/s_m` with `k_m` Poisson counts of mean `s_m μ_m`; the
//!   Fisher information of Poisson counts `Σ ∇λ∇λᵀ/λ` is exactly the form above with
//!   `v_m = μ_m/s_m` (no large-count approximation);
//!
//! and any sum of independent Gaussian and Poisson parts (`v_m` adds).
//!
//! Closed forms for readings spread evenly over whole periods, no envelope (§7):
//! Gaussian, N readings: `var(C) ≥ σ²/N`, `var(A) ≥ 2σ²/N`, `var(δ) ≥ 2σ²/(N A²)`,
//! `var(|P|) ≥ (σ/C′)² (2 + |P|²)/N`; Poisson with `N_tot` expected counts and rate
//! `∝ 1 + P cos θ` (θ uniform, continuous): `var(P) ≥ P²/[N_tot (1/√(1−P²) − 1)]`,
//! `var(δ) ≥ 1/[N_tot (1 − √(1−P²))]`.
//!
//! An estimator's *efficiency* is bound variance / observed variance.
//!
//! The spin-rotator's sawtooth count model in general (centre offsets, background, Ω0
//! unknown, the lock-in harmonics' share, the lock time) is [`crate::sawtooth_bounds`].

/// The signal model's known constants and the true parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignalModel {
    /// Rotation constant Ω (rad/A).
    pub omega_rad_per_a: f64,
    /// Envelope width σ (A); infinite for none.
    pub envelope_width_a: f64,
    /// Phase reference I0 (A).
    pub reference_a: f64,
    /// Background (detector units).
    pub background: f64,
    /// Unpolarised signal C′ = C − background (detector units).
    pub c_prime: f64,
    /// |P|.
    pub polarisation: f64,
    /// δ (rad).
    pub phase_rad: f64,
}

impl SignalModel {
    /// Mean reading at current `i_a`.
    pub fn mean(&self, i_a: f64) -> f64 {
        let (w, th) = self.envelope_and_angle(i_a);
        self.background + self.c_prime * (1.0 + w * self.polarisation * th.cos())
    }

    fn envelope_and_angle(&self, i_a: f64) -> (f64, f64) {
        let x = i_a - self.reference_a;
        let w = if self.envelope_width_a.is_infinite() {
            1.0
        } else {
            (-x * x / (2.0 * self.envelope_width_a * self.envelope_width_a)).exp()
        };
        (w, self.omega_rad_per_a * x - self.phase_rad)
    }

    /// `∂μ/∂(|P|, δ, C′)` at current `i_a`.
    pub fn gradient(&self, i_a: f64) -> [f64; 3] {
        let (w, th) = self.envelope_and_angle(i_a);
        let (s, c) = th.sin_cos();
        [
            self.c_prime * w * c,
            self.c_prime * w * self.polarisation * s,
            1.0 + w * self.polarisation * c,
        ]
    }
}

/// Noise of one reading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReadingNoise {
    /// White Gaussian noise of the reading (detector units, standard deviation).
    pub gaussian: f64,
    /// Counts per detector unit of the reading (`s_m`): the reading is `k/s` with
    /// `k ~ Poisson(s μ)`; 0 for no counting noise.
    pub counts_per_unit: f64,
}

impl ReadingNoise {
    /// Variance of a reading of mean `mean`.
    pub fn variance(&self, mean: f64) -> f64 {
        let poisson = if self.counts_per_unit > 0.0 {
            mean / self.counts_per_unit
        } else {
            0.0
        };
        self.gaussian * self.gaussian + poisson
    }
}

/// Cramér–Rao bounds on `(|P|, δ, C′)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Fisher information of `(|P|, δ, C′)`.
    pub fisher: [[f64; 3]; 3],
    /// Lower bound on var(|P|).
    pub var_polarisation: f64,
    /// Lower bound on var(δ) (rad²).
    pub var_phase_rad2: f64,
    /// Lower bound on var(C′).
    pub var_c_prime: f64,
}

impl Bounds {
    /// √ of the |P| bound.
    pub fn polarisation_std(&self) -> f64 {
        self.var_polarisation.sqrt()
    }

    /// √ of the δ bound (rad).
    pub fn phase_std_rad(&self) -> f64 {
        self.var_phase_rad2.sqrt()
    }
}

/// Fisher information `Σ g gᵀ / v` of readings with gradients `g` and variances `v`.
pub fn fisher(gradients: &[[f64; 3]], variances: &[f64]) -> [[f64; 3]; 3] {
    let mut f = [[0.0; 3]; 3];
    for (g, &v) in gradients.iter().zip(variances) {
        for j in 0..3 {
            for k in 0..3 {
                f[j][k] += g[j] * g[k] / v;
            }
        }
    }
    f
}

/// Inverse of a symmetric positive semi-definite 3×3 matrix; `None` if it is singular.
/// The matrix is first scaled to unit diagonal (the parameters' units differ wildly), and
/// the scaled determinant must exceed 1e-12.
pub fn invert3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let d: Vec<f64> = (0..3).map(|j| m[j][j]).collect();
    if d.iter().any(|x| !(*x > 0.0) || !x.is_finite()) {
        return None;
    }
    let s: Vec<f64> = d.iter().map(|x| 1.0 / x.sqrt()).collect();
    let mut n = [[0.0; 3]; 3];
    for j in 0..3 {
        for k in 0..3 {
            n[j][k] = m[j][k] * s[j] * s[k];
        }
    }
    let c =
        |r0: usize, r1: usize, c0: usize, c1: usize| n[r0][c0] * n[r1][c1] - n[r0][c1] * n[r1][c0];
    let cof = [
        [c(1, 2, 1, 2), -c(1, 2, 0, 2), c(1, 2, 0, 1)],
        [-c(0, 2, 1, 2), c(0, 2, 0, 2), -c(0, 2, 0, 1)],
        [c(0, 1, 1, 2), -c(0, 1, 0, 2), c(0, 1, 0, 1)],
    ];
    let det = n[0][0] * cof[0][0] + n[0][1] * cof[0][1] + n[0][2] * cof[0][2];
    if !(det > 1e-12) {
        return None;
    }
    let mut inv = [[0.0; 3]; 3];
    for (j, row) in inv.iter_mut().enumerate() {
        for (k, v) in row.iter_mut().enumerate() {
            *v = cof[k][j] / det * s[j] * s[k];
        }
    }
    Some(inv)
}

/// Bounds for readings at `currents_a`, each with noise `noise[m]` (one entry, or one per
/// reading). `None` if the currents do not determine the parameters.
pub fn bounds(model: &SignalModel, currents_a: &[f64], noise: &[ReadingNoise]) -> Option<Bounds> {
    if currents_a.is_empty() || noise.is_empty() {
        return None;
    }
    let g: Vec<[f64; 3]> = currents_a.iter().map(|&i| model.gradient(i)).collect();
    let v: Vec<f64> = currents_a
        .iter()
        .enumerate()
        .map(|(m, &i)| noise[m.min(noise.len() - 1)].variance(model.mean(i)))
        .collect();
    if v.iter().any(|x| !(*x > 0.0)) {
        return None;
    }
    let f = fisher(&g, &v);
    let inv = invert3(&f)?;
    Some(Bounds {
        fisher: f,
        var_polarisation: inv[0][0],
        var_phase_rad2: inv[1][1],
        var_c_prime: inv[2][2],
    })
}

/// PHYSICS.md §7, Gaussian: N readings of white noise σ spread evenly over whole periods.
/// Returns `(var C, var A, var δ, var |P|)` for amplitude `A = C′|P|`.
pub fn gaussian_even(n: f64, sigma: f64, c_prime: f64, polarisation: f64) -> [f64; 4] {
    let s2 = sigma * sigma;
    let a = c_prime * polarisation;
    [
        s2 / n,
        2.0 * s2 / n,
        2.0 * s2 / (n * a * a),
        s2 / (c_prime * c_prime) * (2.0 + polarisation * polarisation) / n,
    ]
}

/// PHYSICS.md §7, Poisson: `N_tot` expected counts at rate ∝ 1 + P cos θ, θ uniform.
/// Returns `(var P, var δ)`.
pub fn poisson_even(n_total: f64, polarisation: f64) -> [f64; 2] {
    let p = polarisation;
    let r = (1.0 - p * p).sqrt();
    // 1/√(1−P²) − 1 = P²/(√(1−P²)(1 + √(1−P²))), written without cancellation.
    let k = p * p / (r * (1.0 + r));
    let var_p = if p > 0.0 {
        p * p / (n_total * k)
    } else {
        2.0 / n_total
    };
    // 1 − √(1−P²) = P²/(1 + √(1−P²)).
    let var_d = (1.0 + r) / (n_total * p * p);
    [var_p, var_d]
}

/// Poisson counts from a sawtooth drive (the spin-rotator's measurement): `N_tot` expected
/// counts at rate `∝ 1 + P cos(θ(1 + x) − δ)`, `θ` uniform over `(−π, π)` (one ramp, no
/// centre offset, no background), at `x = 0`. With `rotation_known` the rotation per period
/// is exactly 2π (Ω0 known, the bound of PHYSICS.md §7, [`poisson_even`]); without, the
/// relative amplitude error `x` is a fourth unknown estimated from the same counts, as a
/// calibration-free method must. Returns `(var P, var δ)` (rad²).
///
/// A thin wrapper of [`crate::sawtooth_bounds`], which has the general case (centre
/// offsets and mixtures of them, background, the lock-in harmonics' information, `var(x)`
/// and the lock time) and its conventions. NaN for `polarisation` outside `[0, 1)` or
/// non-finite input; at `P = 0`, `var P` is its limit and `var δ` is `+∞`.
pub fn poisson_sawtooth(
    n_total: f64,
    polarisation: f64,
    phase_rad: f64,
    rotation_known: bool,
) -> [f64; 2] {
    let m = crate::sawtooth_bounds::SawtoothMeasurement {
        rotation_known,
        ..crate::sawtooth_bounds::SawtoothMeasurement::new(polarisation, phase_rad)
    };
    match m.bounds() {
        Ok(b) => [b.polarisation_var / n_total, b.phase_var_rad2 / n_total],
        Err(_) => [f64::NAN, f64::NAN],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Inverse of the leading `dim × dim` block of `a` (Gauss–Jordan, partial pivoting).
    fn invert(a: &[[f64; 4]; 4], dim: usize) -> Option<[[f64; 4]; 4]> {
        let mut m = *a;
        let mut inv = [[0.0f64; 4]; 4];
        for (i, row) in inv.iter_mut().enumerate().take(dim) {
            row[i] = 1.0;
        }
        for col in 0..dim {
            let piv = (col..dim).max_by(|&r, &s| m[r][col].abs().total_cmp(&m[s][col].abs()))?;
            if !(m[piv][col].abs() > 0.0) {
                return None;
            }
            m.swap(col, piv);
            inv.swap(col, piv);
            let p = m[col][col];
            for j in 0..dim {
                m[col][j] /= p;
                inv[col][j] /= p;
            }
            for r in 0..dim {
                if r != col {
                    let fct = m[r][col];
                    for j in 0..dim {
                        m[r][j] -= fct * m[col][j];
                        inv[r][j] -= fct * inv[col][j];
                    }
                }
            }
        }
        Some(inv)
    }

    fn model(p: f64) -> SignalModel {
        SignalModel {
            omega_rad_per_a: 4.273,
            envelope_width_a: 22.3,
            reference_a: 0.0,
            background: 6e-13,
            c_prime: 1e-9,
            polarisation: p,
            phase_rad: 0.4,
        }
    }

    fn params(m: &SignalModel) -> [f64; 3] {
        [m.polarisation, m.phase_rad, m.c_prime]
    }

    fn with(m: &SignalModel, t: [f64; 3]) -> SignalModel {
        SignalModel {
            polarisation: t[0],
            phase_rad: t[1],
            c_prime: t[2],
            ..*m
        }
    }

    /// Brute force: F = −∂²/∂θ² of the *expected* log-likelihood, by central finite
    /// differences of the likelihood itself (no analytic gradient).
    fn brute_force_fisher(
        m: &SignalModel,
        currents: &[f64],
        expected_loglik: &dyn Fn(&SignalModel, &SignalModel) -> f64,
    ) -> [[f64; 3]; 3] {
        let t0 = params(m);
        let h = [1e-4 * t0[0].max(0.05), 1e-4, 1e-4 * t0[2]];
        let _ = currents;
        let l = |t: [f64; 3]| expected_loglik(m, &with(m, t));
        let mut f = [[0.0; 3]; 3];
        for j in 0..3 {
            for k in 0..3 {
                let mut tpp = t0;
                let mut tpm = t0;
                let mut tmp = t0;
                let mut tmm = t0;
                tpp[j] += h[j];
                tpp[k] += h[k];
                tpm[j] += h[j];
                tpm[k] -= h[k];
                tmp[j] -= h[j];
                tmp[k] += h[k];
                tmm[j] -= h[j];
                tmm[k] -= h[k];
                f[j][k] = -(l(tpp) - l(tpm) - l(tmp) + l(tmm)) / (4.0 * h[j] * h[k]);
            }
        }
        f
    }

    fn close(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3], rel: f64) {
        let scale = |j: usize, k: usize| (a[j][j] * a[k][k]).sqrt();
        for j in 0..3 {
            for k in 0..3 {
                assert!(
                    (a[j][k] - b[j][k]).abs() <= rel * scale(j, k),
                    "[{j}][{k}]: {} vs {}",
                    a[j][k],
                    b[j][k]
                );
            }
        }
    }

    #[test]
    fn gaussian_fisher_matches_brute_force() {
        let m = model(0.3582);
        let currents: Vec<f64> = (0..4).map(|k| -0.55 + k as f64 * 0.3677).collect();
        let sigma = 3e-12;
        let noise = [ReadingNoise {
            gaussian: sigma,
            counts_per_unit: 0.0,
        }];
        let b = bounds(&m, &currents, &noise).unwrap();
        let cur = currents.clone();
        // E_θ0[log L(θ)] = −Σ [(μ(θ) − μ(θ0))² + σ²]/(2σ²) + const.
        let ell = move |m0: &SignalModel, m1: &SignalModel| {
            -cur.iter()
                .map(|&i| {
                    ((m1.mean(i) - m0.mean(i)).powi(2) + sigma * sigma) / (2.0 * sigma * sigma)
                })
                .sum::<f64>()
        };
        close(&b.fisher, &brute_force_fisher(&m, &currents, &ell), 1e-5);
    }

    #[test]
    fn poisson_fisher_matches_brute_force() {
        let m = model(0.5);
        let currents: Vec<f64> = (0..5).map(|k| -0.6 + k as f64 * 0.29).collect();
        let s = 2e12; // counts per ampere-reading: ~2000 counts per reading
        let noise = [ReadingNoise {
            gaussian: 0.0,
            counts_per_unit: s,
        }];
        let b = bounds(&m, &currents, &noise).unwrap();
        // E_θ0[log L(θ)] = Σ λ0 ln λ(θ) − λ(θ) + const, λ = s μ.
        let cur = currents.clone();
        let ell = move |m0: &SignalModel, m1: &SignalModel| {
            cur.iter()
                .map(|&i| {
                    let (l0, l1) = (s * m0.mean(i), s * m1.mean(i));
                    l0 * l1.ln() - l1
                })
                .sum::<f64>()
        };
        close(&b.fisher, &brute_force_fisher(&m, &currents, &ell), 1e-4);
    }

    /// A second, independent brute force for Poisson: the expectation of the outer product
    /// of the score over the count distribution, summed explicitly (small counts).
    #[test]
    fn poisson_fisher_matches_explicit_score_expectation() {
        let m = model(0.6);
        let currents = [-0.5, -0.1, 0.3, 0.7];
        let s = 8.0 / m.mean(0.0); // ~8 counts per reading
        let noise = [ReadingNoise {
            gaussian: 0.0,
            counts_per_unit: s,
        }];
        let b = bounds(&m, &currents, &noise).unwrap();
        let t0 = params(&m);
        let h = [1e-6, 1e-6, 1e-6 * t0[2]];
        let mut f = [[0.0; 3]; 3];
        for &i in &currents {
            let lam = |t: [f64; 3]| s * with(&m, t).mean(i);
            let l0 = lam(t0);
            // ∂ log p(k|θ)/∂θ_j = (k/λ − 1) ∂λ/∂θ_j, with ∂λ by central differences.
            let dl: Vec<f64> = (0..3)
                .map(|j| {
                    let (mut a, mut bb) = (t0, t0);
                    a[j] += h[j];
                    bb[j] -= h[j];
                    (lam(a) - lam(bb)) / (2.0 * h[j])
                })
                .collect();
            let mut pk = (-l0).exp();
            for k in 0..200u32 {
                if k > 0 {
                    pk *= l0 / k as f64;
                }
                let w = k as f64 / l0 - 1.0;
                for j in 0..3 {
                    for q in 0..3 {
                        f[j][q] += pk * w * w * dl[j] * dl[q];
                    }
                }
            }
        }
        close(&b.fisher, &f, 1e-6);
    }

    #[test]
    fn closed_forms_of_physics_section_7() {
        // Gaussian, no envelope, N evenly spread readings: exact for N = 4 and N = 64.
        for n in [4usize, 64] {
            let m = SignalModel {
                envelope_width_a: f64::INFINITY,
                ..model(0.3582)
            };
            let period = core::f64::consts::TAU / m.omega_rad_per_a;
            let currents: Vec<f64> = (0..n).map(|k| 0.1 + k as f64 * period / n as f64).collect();
            let sigma = 2e-12;
            let b = bounds(
                &m,
                &currents,
                &[ReadingNoise {
                    gaussian: sigma,
                    counts_per_unit: 0.0,
                }],
            )
            .unwrap();
            let [var_c, _var_a, var_d, var_p] =
                gaussian_even(n as f64, sigma, m.c_prime, m.polarisation);
            assert!((b.var_polarisation / var_p - 1.0).abs() < 1e-10, "{n}");
            assert!((b.var_phase_rad2 / var_d - 1.0).abs() < 1e-10);
            // C′ here is estimated jointly with |P|: var(C′) = σ²(1 + |P|²/2)·… ≥ σ²/N.
            assert!(b.var_c_prime >= var_c * (1.0 - 1e-12));
        }
        // Poisson, continuous phase: many evenly spread readings approach the closed form.
        for p in [0.05, 0.3582, 0.8] {
            let m = SignalModel {
                envelope_width_a: f64::INFINITY,
                background: 0.0,
                ..model(p)
            };
            let n = 720usize;
            let period = core::f64::consts::TAU / m.omega_rad_per_a;
            let currents: Vec<f64> = (0..n).map(|k| k as f64 * period / n as f64).collect();
            let n_tot = 1e6;
            let s = n_tot / (n as f64 * m.c_prime);
            let b = bounds(
                &m,
                &currents,
                &[ReadingNoise {
                    gaussian: 0.0,
                    counts_per_unit: s,
                }],
            )
            .unwrap();
            let [var_p, var_d] = poisson_even(n_tot, p);
            assert!(
                (b.var_polarisation / var_p - 1.0).abs() < 1e-9,
                "{p}: {} vs {var_p}",
                b.var_polarisation
            );
            assert!((b.var_phase_rad2 / var_d - 1.0).abs() < 1e-9);
        }
        // Small-P limits: var(P) → 2/N_tot.
        assert!((poisson_even(1e6, 1e-6)[0] * 1e6 / 2.0 - 1.0).abs() < 1e-9);
        assert_eq!(poisson_even(1e6, 0.0)[0], 2e-6);
    }

    #[test]
    fn singular_designs_have_no_bound() {
        let m = model(0.3);
        let n = [ReadingNoise {
            gaussian: 1e-12,
            counts_per_unit: 0.0,
        }];
        assert!(bounds(&m, &[0.2, 0.2, 0.2, 0.2], &n).is_none());
        assert!(bounds(&m, &[], &n).is_none());
    }

    /// The sawtooth bound against brute force: the Fisher information as −∂² of the expected
    /// Poisson log-likelihood `Σ λ0 ln λ − λ` over 2000 samples of a ramp, by central finite
    /// differences (no analytic gradient); with the rotation known it is also the closed form
    /// of §7.
    #[test]
    fn sawtooth_bound_matches_brute_force() {
        let (p0, d0, n_tot) = (0.3582, 0.4, 1.0e8);
        let samples = 2000;
        let rate = |t: &[f64; 4], k: usize| {
            let th = core::f64::consts::PI * (2.0 * (k as f64 + 0.5) / samples as f64 - 1.0);
            t[0] * (1.0 + t[1] * (th * (1.0 + t[3]) - t[2]).cos()) * n_tot / samples as f64
        };
        let t0 = [1.0, p0, d0, 0.0];
        let ell = |t: &[f64; 4]| {
            (0..samples)
                .map(|k| {
                    let (l0, l) = (rate(&t0, k), rate(t, k));
                    l0 * l.ln() - l
                })
                .sum::<f64>()
        };
        for known in [true, false] {
            let dim = if known { 3 } else { 4 };
            let h = 1e-4;
            let mut f = [[0.0f64; 4]; 4];
            for j in 0..dim {
                for k in 0..dim {
                    let at = |sj: f64, sk: f64| {
                        let mut t = t0;
                        t[j] += sj * h;
                        t[k] += sk * h;
                        ell(&t)
                    };
                    f[j][k] = -(at(1.0, 1.0) - at(1.0, -1.0) - at(-1.0, 1.0) + at(-1.0, -1.0))
                        / (4.0 * h * h);
                }
            }
            let inv = invert(&f, dim).unwrap();
            let [vp, vd] = poisson_sawtooth(n_tot, p0, d0, known);
            assert!(
                (vp / inv[1][1] - 1.0).abs() < 2e-3,
                "{known}: {vp} vs {}",
                inv[1][1]
            );
            assert!(
                (vd / inv[2][2] - 1.0).abs() < 2e-3,
                "{known}: {vd} vs {}",
                inv[2][2]
            );
            if known {
                let [cp, cd] = poisson_even(n_tot, p0);
                assert!((vp / cp - 1.0).abs() < 1e-5 && (vd / cd - 1.0).abs() < 1e-5);
            } else {
                // Ω0 unknown costs |P| precision: 2.22/N against 1.81/N.
                let [cp, _] = poisson_even(n_tot, p0);
                assert!(vp / cp > 1.15 && vp / cp < 1.35, "{}", vp / cp);
            }
        }
    }

    /// The wrapper against the implementation it replaced (midpoint rule, 4096 points, its
    /// own Gauss–Jordan inverse), kept here: they agree to that quadrature's own error
    /// (≈ 1e-6; the module's 16384 points are ≈ 16 times closer to the integral).
    #[test]
    fn poisson_sawtooth_reproduces_the_former_quadrature() {
        let former = |n_total: f64, p: f64, d: f64, known: bool| {
            let m = 4096;
            let dim = if known { 3 } else { 4 };
            let mut f = [[0.0f64; 4]; 4];
            for k in 0..m {
                let th = core::f64::consts::PI * (2.0 * (k as f64 + 0.5) / m as f64 - 1.0);
                let (sn, cs) = (th - d).sin_cos();
                let lam = 1.0 + p * cs;
                let g = [lam, cs, p * sn, -p * th * sn];
                for i in 0..dim {
                    for j in 0..dim {
                        f[i][j] += g[i] * g[j] / lam * n_total / m as f64;
                    }
                }
            }
            let inv = invert(&f, dim).unwrap();
            [inv[1][1], inv[2][2]]
        };
        for p in [0.05, 0.3582, 0.6] {
            for d in [0.0, 0.4, 2.0] {
                for known in [true, false] {
                    let [a, b] = poisson_sawtooth(1e6, p, d, known);
                    let [fa, fb] = former(1e6, p, d, known);
                    assert!((a / fa - 1.0).abs() < 2e-6, "{p} {d} {known}: {a} vs {fa}");
                    assert!((b / fb - 1.0).abs() < 2e-6, "{p} {d} {known}: {b} vs {fb}");
                }
            }
        }
        // Outside the model's domain: NaN, not a panic.
        assert!(poisson_sawtooth(1e6, 1.2, 0.4, false)[0].is_nan());
    }
}
