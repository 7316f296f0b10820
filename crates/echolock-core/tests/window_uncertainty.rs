//! The window read-out's reported uncertainties and χ²/dof against a Monte Carlo (issue 21:
//! two cargo-mutants survivors in `Window::estimate` — the degrees of freedom and the
//! quadratic form of the |P| and δ variances — that no other test saw).
//!
//! The data: the noise-free periods of `window::tests` (40 periods, a common amplitude error,
//! a drifting intensity, a reference that is off), plus Gaussian noise with exactly the
//! covariance the window assumes, σ² × `poisson_covariance(ρ)` with ρ = p_ref e^{−iφ}. The
//! read-out is then the generalised least-squares estimate of a linear model, so its
//! reported σ (from the normal equations) is the true one, and χ²/dof averages 1.
//!
//! Tolerances: over T = 2000 windows the sample standard deviation has a relative Monte
//! Carlo error 1/√(2(T − 1)) = 1.6 %, so reported and observed must agree to 3 of those
//! (4.7 %), once the window's own scaling by √max(1, χ²/dof) (on average +1.6 % for
//! dof = 317) is divided out of each reported σ. The mean χ²/dof has the error
//! √(2/dof)/√T = 0.18 %: checked to 3 of those plus the linearisation's own residual (the
//! noise-free windows read |P| to 2e-5, here 1/40 of σ: ≲ 0.1 % of χ²).
#![allow(clippy::unwrap_used)]

use echolock_core::sawtooth_model::OffsetHistory;
use echolock_core::sawtooth_model::STATISTICS;
use echolock_core::window::poisson_covariance;
use echolock_core::{Cf32, Harmonics, PeriodStatistics, SawtoothModel, Window};

/// Lower Cholesky factor of a symmetric positive definite matrix.
fn cholesky(a: &[[f64; STATISTICS]; STATISTICS]) -> [[f64; STATISTICS]; STATISTICS] {
    let mut l = [[0.0; STATISTICS]; STATISTICS];
    for i in 0..STATISTICS {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                l[i][i] = (a[i][i] - s).sqrt();
            } else {
                l[i][j] = (a[i][j] - s) / l[j][j];
            }
        }
    }
    l
}

/// xorshift64* and Box–Muller: independent standard normal deviates.
struct Normal(u64);

impl Normal {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn sample(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (core::f64::consts::TAU * v).cos()
    }
}

#[test]
fn reported_uncertainties_and_chi2_match_a_monte_carlo() {
    let phi = -0.6f32;
    let model = SawtoothModel::new(200.0, 0.0105, phi);
    let p_true = Cf32::from_polar(0.3582, 0.4);
    let p_ref = p_true * Cf32::from_polar(1.0 + 0.002, 0.003);
    let xi = 0.002f32;
    let s2 = 1e-4f64;
    let w_ref = p_ref * Cf32::from_polar(1.0, -phi);
    let l = cholesky(&poisson_covariance((w_ref.re as f64, w_ref.im as f64)));
    let periods = 40;
    let clean: Vec<([f32; STATISTICS], f32)> = (0..periods)
        .map(|k| {
            let c_k = 2.0 * (1.0 + 0.01 * (k as f32 * 0.3).sin());
            let xt = 0.001 * (k as f32 * 0.7).cos();
            let w = p_true * Cf32::from_polar(1.0, -phi);
            let mean = model.mean(w, phi, &OffsetHistory::NONE);
            let col = model.x_column(w, phi);
            let z: [f32; STATISTICS] =
                core::array::from_fn(|j| c_k * (mean[j] + (xt + xi) * col[j]));
            (z, xt)
        })
        .collect();
    let trials = 2000;
    let mut rng = Normal(0x9e37_79b9_7f4a_7c15);
    let (mut p, mut d, mut rep_p, mut rep_d, mut chi2) = (vec![], vec![], 0.0, 0.0, 0.0);
    for _ in 0..trials {
        let mut win = Window::new();
        for (z, xt) in &clean {
            let n: Vec<f64> = (0..STATISTICS).map(|_| rng.sample()).collect();
            let noisy: [f32; STATISTICS] = core::array::from_fn(|i| {
                let e: f64 = (0..=i).map(|k| l[i][k] * n[k]).sum();
                z[i] + (s2.sqrt() * e) as f32
            });
            win.add(
                &PeriodStatistics {
                    harmonics: Harmonics::from_array(&noisy),
                    centre_phase_rad: phi,
                    offset: OffsetHistory::NONE,
                    prior_amplitude_error: *xt,
                    reference_polarisation: p_ref,
                    reference_level: 2.0,
                    background_rel: 0.0,
                    noise_variance: s2 as f32,
                    usable: true,
                },
                &model,
            );
        }
        let e = win.estimate().unwrap();
        p.push(e.polarisation);
        d.push(e.phase_rad);
        let scale = e.chi2_per_dof.max(1.0).sqrt();
        rep_p += e.polarisation_std / scale / trials as f64;
        rep_d += e.phase_std_rad / scale / trials as f64;
        chi2 += e.chi2_per_dof / trials as f64;
    }
    let sd = |x: &[f64]| {
        let mu = x.iter().sum::<f64>() / x.len() as f64;
        (x.iter().map(|v| (v - mu).powi(2)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
    };
    let (sd_p, sd_d) = (sd(&p), sd(&d));
    eprintln!(
        "window, {trials} × {periods} periods: sd |P| {sd_p:.3e} (reported {rep_p:.3e}), sd δ {sd_d:.3e} (reported {rep_d:.3e}), mean χ²/dof {chi2:.4}"
    );
    let mc = 3.0 / (2.0 * (trials - 1) as f64).sqrt();
    assert!(
        (rep_p / sd_p - 1.0).abs() < mc,
        "|P|: {rep_p} vs {sd_p} ± {mc}"
    );
    assert!(
        (rep_d / sd_d - 1.0).abs() < mc,
        "δ: {rep_d} vs {sd_d} ± {mc}"
    );
    let dof = (periods * (STATISTICS - 1) - 3) as f64;
    let mc_chi2 = 3.0 * (2.0 / dof).sqrt() / (trials as f64).sqrt() + 1e-3;
    assert!((chi2 - 1.0).abs() < mc_chi2, "χ²/dof {chi2} ± {mc_chi2}");
}
