//! Monte Carlo of the four-point estimator on counting (Poisson) data with the paper's
//! numbers (C′ = 1 nA, 3.6e5 counts/s at C, |P| = 0.3582, δ = 0.4 rad, Ω = 4.273 rad/A,
//! 1 s dwell, 71 ms settling): the reported uncertainties match the observed scatter (the
//! counting-noise model to 3 Monte Carlo errors, the white-noise model within 10 %), and the efficiency against the Cramér–Rao bounds — the
//! four-point design's own bound and the PHYSICS.md §7 limit (counting time) — is what least
//! squares on counts must give (its sandwich covariance) to 3 Monte Carlo standard errors;
//! the §7 limit is checked against a quadrature of its Fisher information. The efficiency
//! including the settling time is printed.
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
    // Unbiased to 3 standard errors of the Monte Carlo mean (sd/√trials: 0.71 % of the
    // scatter; |P|'s own bias, ~σ_P/(2|P|) ≈ 0.1 % of its scatter here, is far below it).
    let sem = 3.0 / (trials as f64).sqrt();
    assert!((mean_p - p).abs() < sem * var_p.sqrt(), "{mean_p}");
    assert!((mean_d - delta).abs() < sem * var_d.sqrt(), "{mean_d}");
    // The white-noise model gives every reading the pooled variance, which counts do not
    // have (their variance ∝ their mean): a model error, not a Monte Carlo one, hence 10 %.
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
    // To 3 Monte Carlo errors: the observed sd's, 1/√(2(trials − 1)) = 0.50 %, and half
    // κ's relative error √(2/dof) (κ scales a variance; dof = trials): 0.50 %.
    let mc_sd = 3.0 * (0.5 / (trials - 1) as f64 + 0.5 / dof as f64).sqrt();
    assert!(
        (shot_p / var_p.sqrt() - 1.0).abs() < mc_sd,
        "{shot_p} ± {mc_sd}"
    );
    assert!(
        (shot_d / var_d.sqrt() - 1.0).abs() < mc_sd,
        "{shot_d} ± {mc_sd}"
    );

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
    // What the efficiencies must be: unweighted least squares on Poisson readings has the
    // sandwich covariance X⁺ V X⁺ᵀ (V = the true counting variances), first-order propagated
    // to |P| and δ; evaluated at the noiseless readings, it is the variance the Monte Carlo
    // should show, and bound / it the efficiency it should find. The Monte Carlo's own error
    // on a variance is √(2/(trials − 1)) = 1.0 % (Gaussian-distributed estimates); the
    // efficiencies must agree with the expected ones to 3 of those, above and below.
    let exact: Vec<f64> = currents.iter().map(|&i| truth.mean(i)).collect();
    let sandwich = design
        .estimate(&design.fit(&exact).unwrap(), NoiseModel::Shot(1.0 / s), bkg)
        .unwrap();
    let (sw_p, sw_d) = (sandwich.p_mag_err.powi(2), sandwich.phase_err_rad.powi(2));
    let mc = 3.0 * (2.0 / (trials - 1) as f64).sqrt();
    let expected = [
        (
            "design |P|",
            e_design_p,
            design_bound.var_polarisation / sw_p,
        ),
        ("design δ", e_design_d, design_bound.var_phase_rad2 / sw_d),
        ("§7 |P|", e_count_p, lim_p_count * to_p * to_p / sw_p),
        ("§7 δ", e_count_d, lim_d_count / sw_d),
    ];
    for (name, got, want) in expected {
        eprintln!("  {name}: efficiency {got:.4}, expected {want:.4}");
        assert!(
            (got / want - 1.0).abs() < mc,
            "{name}: {got} against {want} ± {mc}"
        );
        // No estimator beats a Cramér–Rao bound; least squares loses a few per cent here.
        assert!(want <= 1.0 + 1e-9 && want > 0.9, "{name}: expected {want}");
    }
    // The §7 limit itself, against its definition: the Fisher information of counts at
    // rate ∝ 1 + P′cos θ (θ uniform over a period, N counts in all) per unit count is
    // ⟨cos²θ/(1 + P′cos θ)⟩ for P′ and P′²⟨sin²θ/(1 + P′cos θ)⟩ for δ, here by midpoint
    // quadrature (error ≪ 1e-9 for a smooth periodic integrand). Including the settling
    // time, the counts are fewer by `dwell/(dwell + settle)` and the efficiency with them.
    let k = 4096;
    let (mut i_p, mut i_d) = (0.0, 0.0);
    for j in 0..k {
        let th = core::f64::consts::TAU * (j as f64 + 0.5) / k as f64;
        let rate = 1.0 + visibility * th.cos();
        i_p += th.cos().powi(2) / rate / k as f64;
        i_d += visibility * visibility * th.sin().powi(2) / rate / k as f64;
    }
    for (n, lim_p, lim_d) in [
        (n_count, lim_p_count, lim_d_count),
        (n_total, lim_p_total, lim_d_total),
    ] {
        assert!((lim_p * n * i_p - 1.0).abs() < 1e-9, "var P′ {lim_p}");
        assert!((lim_d * n * i_d - 1.0).abs() < 1e-9, "var δ {lim_d}");
    }
}
