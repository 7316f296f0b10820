//! Monte Carlo of the four-point estimator on counting (Poisson) data with the paper's
//! numbers (C′ = 1 nA, 3.6e5 counts/s at C, |P| = 0.3582, δ = 0.4 rad, Ω = 4.273 rad/A,
//! 1 s dwell, 71 ms settling): the reported uncertainties (pooled residual noise) match
//! the observed scatter within 10 %, and the efficiency against the Cramér–Rao bounds is
//! reported — against the four-point design's own bound, and against the PHYSICS.md §7
//! limit for the counting time alone and for the whole time including the settling.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_analysis::cramer_rao::{ReadingNoise, SignalModel, bounds, poisson_even};
use echolock_analysis::four_point::{
    NPointDesign, NPointModel, NoiseModel, evenly_spaced_currents,
};
use rand::SeedableRng;
use rand_distr::{Distribution, Poisson};
use rand_xoshiro::Xoshiro256PlusPlus;

#[test]
fn four_point_efficiency_against_cramer_rao() {
    let omega = 4.273;
    let sigma_env = 22.3;
    let (dwell_s, settle_s) = (1.0, 0.071);
    let (c_prime, bkg, p, delta) = (1e-9, 6e-13, 0.3582, 0.4);
    let rate_at_c = 3.6e5; // counts/s at C = C′ + bkg
    let q = (c_prime + bkg) / rate_at_c; // detector current per count rate (A·s)
    let s = dwell_s / q; // counts per ampere of reading
    let period = core::f64::consts::TAU / omega;
    let currents = evenly_spaced_currents(-0.375 * period, omega, 4);
    let truth = SignalModel {
        omega_rad_per_a: omega,
        envelope_width_a: sigma_env,
        reference_a: 0.0,
        background: bkg,
        c_prime,
        polarisation: p,
        phase_rad: delta,
    };
    let design = NPointDesign::new(
        &NPointModel {
            omega_rad_per_a: omega,
            envelope_width_a: sigma_env,
            reference_a: 0.0,
        },
        &currents,
    )
    .unwrap();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    let trials = 20_000;
    let mut fits = Vec::with_capacity(trials);
    let (mut rss, mut dof, mut shot_scale) = (0.0, 0, 0.0);
    for _ in 0..trials {
        let y: Vec<f64> = currents
            .iter()
            .map(|&i| Poisson::new(s * truth.mean(i)).unwrap().sample(&mut rng) / s)
            .collect();
        let f = design.fit(&y).unwrap();
        rss += f.rss;
        dof += f.dof;
        shot_scale += design.shot_rss_scale(&f);
        fits.push(f);
    }
    let pooled = (rss / dof as f64).sqrt();
    let est: Vec<_> = fits
        .iter()
        .map(|f| design.estimate(f, NoiseModel::White(pooled), bkg).unwrap())
        .collect();
    let stat = |f: &dyn Fn(&echolock_analysis::four_point::PolarisationEstimate) -> f64| {
        let xs: Vec<f64> = est.iter().map(f).collect();
        let mu = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / (xs.len() - 1) as f64;
        (mu, var)
    };
    let (mean_p, var_p) = stat(&|e| e.p_mag);
    let (mean_d, var_d) = stat(&|e| e.phase_rad);
    let rep_p = (est.iter().map(|e| e.p_mag_err.powi(2)).sum::<f64>() / trials as f64).sqrt();
    let rep_d = (est.iter().map(|e| e.phase_err_rad.powi(2)).sum::<f64>() / trials as f64).sqrt();
    // Unbiased (well within the scatter) and honest uncertainties.
    assert!((mean_p - p).abs() < 0.05 * var_p.sqrt(), "{mean_p}");
    assert!((mean_d - delta).abs() < 0.05 * var_d.sqrt(), "{mean_d}");
    assert!(
        (rep_p / var_p.sqrt() - 1.0).abs() < 0.10,
        "|P|: reported {rep_p} observed {}",
        var_p.sqrt()
    );
    assert!(
        (rep_d / var_d.sqrt() - 1.0).abs() < 0.10,
        "δ: reported {rep_d} observed {}",
        var_d.sqrt()
    );
    // The counting-noise model (variance ∝ mean, κ pooled from the residuals) also gets the
    // correlation of A and C right: within 3 %. Its κ is the true current per count rate.
    let kappa = rss / shot_scale;
    assert!((kappa * s - 1.0).abs() < 0.03, "κ s = {}", kappa * s);
    let shot: Vec<_> = fits
        .iter()
        .map(|f| design.estimate(f, NoiseModel::Shot(kappa), bkg).unwrap())
        .collect();
    let shot_p = (shot.iter().map(|e| e.p_mag_err.powi(2)).sum::<f64>() / trials as f64).sqrt();
    let shot_d = (shot.iter().map(|e| e.phase_err_rad.powi(2)).sum::<f64>() / trials as f64).sqrt();
    eprintln!(
        "  reported with the white model: |P| {rep_p:.3e}, δ {rep_d:.3e}; with the shot model: |P| {shot_p:.3e}, δ {shot_d:.3e}"
    );
    assert!((shot_p / var_p.sqrt() - 1.0).abs() < 0.03, "{shot_p}");
    assert!((shot_d / var_d.sqrt() - 1.0).abs() < 0.03, "{shot_d}");

    // Bounds. The design's own (Poisson, these four currents, counting time only):
    let design_bound = bounds(
        &truth,
        &currents,
        &[ReadingNoise {
            gaussian: 0.0,
            counts_per_unit: s,
        }],
    )
    .unwrap();
    // §7 limit (continuous phase, Poisson): N_tot counts, visibility P′ = C′|P|/(C′ + bkg).
    let visibility = c_prime * p / (c_prime + bkg);
    let to_p = (c_prime + bkg) / c_prime;
    let n_count = rate_at_c * 4.0 * dwell_s;
    let n_total = rate_at_c * 4.0 * (dwell_s + settle_s);
    let [lim_p_count, lim_d_count] = poisson_even(n_count, visibility);
    let [lim_p_total, lim_d_total] = poisson_even(n_total, visibility);
    let eff = |bound: f64, obs: f64| bound / obs;
    let e_design_p = eff(design_bound.var_polarisation, var_p);
    let e_design_d = eff(design_bound.var_phase_rad2, var_d);
    let e_count_p = eff(lim_p_count * to_p * to_p, var_p);
    let e_count_d = eff(lim_d_count, var_d);
    let e_total_p = eff(lim_p_total * to_p * to_p, var_p);
    let e_total_d = eff(lim_d_total, var_d);
    eprintln!(
        "four-point, Poisson counts, {trials} sets: sd|P| = {:.3e} (reported {rep_p:.3e}), sd δ = {:.3e} rad (reported {rep_d:.3e})",
        var_p.sqrt(),
        var_d.sqrt()
    );
    eprintln!(
        "  efficiency vs the four-point design bound:       |P| {e_design_p:.3}, δ {e_design_d:.3}"
    );
    eprintln!(
        "  efficiency vs the §7 limit, counting time only:  |P| {e_count_p:.3}, δ {e_count_d:.3}"
    );
    eprintln!(
        "  efficiency vs the §7 limit, incl. settling time: |P| {e_total_p:.3}, δ {e_total_d:.3}"
    );
    // The least-squares estimator is (nearly) efficient for its design: within the MC error
    // (2/√trials ≈ 1.4 % on a variance ratio) plus the small loss of unweighted least squares.
    for e in [e_design_p, e_design_d] {
        assert!((0.95..1.03).contains(&e), "{e}");
    }
    // Dead time costs exactly the fraction of time not counted.
    let frac = dwell_s / (dwell_s + settle_s);
    assert!((e_total_p / e_count_p - frac).abs() < 1e-12);
    assert!((e_total_d / e_count_d - frac).abs() < 1e-12);
    // No estimator beats the limit.
    for e in [e_count_p, e_count_d] {
        assert!(e < 1.03, "{e}");
    }
}
