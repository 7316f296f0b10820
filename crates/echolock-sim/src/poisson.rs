//! Exact Poisson deviates for a mean that changes every sample.
//!
//! `rand_distr::Poisson` rebuilds a dozen constants (powers, square roots, polynomial
//! coefficients) for every new λ, which costs more than the sampling itself when λ changes
//! each sample, as the detector's count rate does. This is the same algorithm — Ahrens &
//! Dieter (1982), "Computer generation of Poisson deviates from modified normal
//! distributions", ACM TOMS 8, 163, method PD, as implemented in `rand_distr` 0.6
//! (MIT/Apache-2.0) — with the constants of the rare slow paths computed only when a sample
//! reaches them. The fast path (steps N, I, S) needs one normal deviate, one square root and
//! one uniform deviate (used by step S only, for about half of the samples, but drawn for all
//! so that steps I and S are one well-predicted branch). Small means (λ < 12) use Knuth's
//! product method, as `rand_distr` does. The result has exactly the Poisson distribution
//! (tested below against the probability mass function).

use rand::RngExt;
use rand_distr::{Distribution, Exp1};
use rand_xoshiro::Xoshiro256PlusPlus;

/// A Poisson deviate of mean `lambda` (0 for `lambda ≤ 0` or NaN).
#[inline]
pub fn poisson(rng: &mut Xoshiro256PlusPlus, lambda: f64) -> f64 {
    poisson_with(
        rng,
        lambda,
        lambda.sqrt(),
        &mut crate::noise::standard_normal,
    )
}

/// [`poisson`] with `√λ` given (`sqrt_lambda`, so that a block of samples can take the
/// square roots in one vectorised loop) and the standard normal deviates of step N drawn by
/// `normal`.
#[inline(always)]
pub fn poisson_with(
    rng: &mut Xoshiro256PlusPlus,
    lambda: f64,
    sqrt_lambda: f64,
    normal: &mut impl FnMut(&mut Xoshiro256PlusPlus) -> f64,
) -> f64 {
    // One test for the fast path's range (NaN fails it); the rest out of line.
    if !(12.0..1.0e15).contains(&lambda) {
        return out_of_line(rng, |r| outside_fast_range(r, lambda));
    }
    let s = sqrt_lambda;
    // Step N: a normal deviate.
    let t: f64 = normal(rng);
    let g = lambda + s * t;
    if g >= 0.0 {
        // g ≥ 0 and < 2^53: the integer conversion truncates, i.e. floors.
        let k = (g as i64) as f64;
        // Step I accepts if k ≥ floor(λ − 1.1484), i.e. (k integer) k + 1 > λ − 1.1484; step
        // S (the squeeze) if 6λ²u ≥ (λ − k)³. The uniform u of step S is drawn for every
        // sample, used or not (the distribution stays exact), so that the two tests combine
        // into one well-predicted branch: step I alone fails for about half the samples, in
        // random order, and a branch on it is mispredicted half the time.
        let u: f64 = rng.random();
        let dl = lambda - k;
        // Step I: margin_i > 0; step S: margin_s ≥ 0. Their larger one (finite here: a
        // plain comparison, one instruction, where `f64::max` would also handle NaN) against
        // zero is one branch; the exact tie of step S is tested only when that fails.
        let margin_i = k + 1.0 - (lambda - 1.1484);
        let margin_s = 6.0 * lambda * lambda * u - dl * dl * dl;
        let larger = if margin_i > margin_s {
            margin_i
        } else {
            margin_s
        };
        if larger > 0.0 || margin_s == 0.0 {
            return k;
        }
        return out_of_line(rng, |r| slow_steps(r, lambda, s, Some((k, u))));
    }
    out_of_line(rng, |r| slow_steps(r, lambda, s, None))
}

/// Means outside the fast path's range: none (λ ≤ 0 or NaN), small (Knuth's product
/// method) or huge (the mean kept).
#[cold]
#[inline(never)]
fn outside_fast_range(rng: &mut Xoshiro256PlusPlus, lambda: f64) -> f64 {
    if !(lambda > 0.0) {
        0.0
    } else if lambda < 12.0 {
        knuth(rng, lambda)
    } else {
        // The relative counting noise is below 1e-7 here; keep the mean.
        lambda.round()
    }
}

/// Runs a rare path on a copy of the generator and writes the copy back, so that the
/// generator of the (inlined) fast path never has its address taken and can stay in
/// registers across a caller's sample loop.
#[inline(always)]
pub(crate) fn out_of_line(
    rng: &mut Xoshiro256PlusPlus,
    f: impl FnOnce(&mut Xoshiro256PlusPlus) -> f64,
) -> f64 {
    let mut copy = rng.clone();
    let v = f(&mut copy);
    *rng = copy;
    v
}

/// Steps P/Q (for the candidate `k` with the uniform `u` of step S, when step N gave one)
/// and the exponential loop E/H.
#[cold]
#[inline(never)]
fn slow_steps(
    rng: &mut Xoshiro256PlusPlus,
    lambda: f64,
    s: f64,
    candidate: Option<(f64, f64)>,
) -> f64 {
    let slow = Slow::new(lambda, s);
    if let Some((k, u)) = candidate {
        // Step P/Q: the exact comparison.
        let (px, py, fx, fy) = slow.f(k);
        if fy * (1.0 - u) <= py * (px - fx).exp() {
            return k;
        }
    }
    slow.exponential_loop(rng)
}

#[inline(never)]
fn knuth(rng: &mut Xoshiro256PlusPlus, lambda: f64) -> f64 {
    let limit = (-lambda).exp();
    let mut result = 0.0;
    let mut p: f64 = rng.random();
    while p > limit {
        p *= rng.random::<f64>();
        result += 1.0;
    }
    result
}

/// Constants of the slow steps (P, Q, E, H) of method PD.
struct Slow {
    lambda: f64,
    s: f64,
    c: f64,
    c0: f64,
    c1: f64,
    c2: f64,
    c3: f64,
    omega: f64,
}

impl Slow {
    fn new(lambda: f64, s: f64) -> Self {
        let b1 = 1.0 / (24.0 * lambda);
        let b2 = 0.3 * b1 * b1;
        let c3 = b1 * b2 / 7.0;
        let c2 = b2 - 15.0 * c3;
        let c1 = b1 - 6.0 * b2 + 45.0 * c3;
        let c0 = 1.0 - b1 + 3.0 * b2 - 15.0 * c3;
        Slow {
            lambda,
            s,
            c: 0.1069 / lambda,
            c0,
            c1,
            c2,
            c3,
            omega: 1.0 / (core::f64::consts::TAU.sqrt() * s),
        }
    }

    /// Step F of the algorithm: `(px, py, fx, fy)` for candidate `k`.
    fn f(&self, k: f64) -> (f64, f64, f64, f64) {
        const FACT: [f64; 10] = [
            1.0, 1.0, 2.0, 6.0, 24.0, 120.0, 720.0, 5040.0, 40320.0, 362880.0,
        ];
        const A: [f64; 10] = [
            -0.5000000002,
            0.3333333343,
            -0.2499998565,
            0.1999997049,
            -0.1666848753,
            0.1428833286,
            -0.1241963125,
            0.1101687109,
            -0.1142650302,
            0.1055093006,
        ];
        let (px, py) = if k < 10.0 {
            (-self.lambda, self.lambda.powf(k) / FACT[k as usize])
        } else {
            let delta = 1.0 / (12.0 * k);
            let delta = delta - 4.8 * delta * delta * delta;
            let v = (self.lambda - k) / k;
            let px = if v.abs() <= 0.25 {
                k * v * v * A.iter().rev().fold(0.0, |acc, &a| acc * v + a) - delta
            } else {
                k * (1.0 + v).ln() - (self.lambda - k) - delta
            };
            (px, 1.0 / (core::f64::consts::TAU.sqrt() * k.sqrt()))
        };
        let x = (k - self.lambda + 0.5) / self.s;
        let x2 = x * x;
        let fx = -0.5 * x2;
        let fy = self.omega * (((self.c3 * x2 + self.c2) * x2 + self.c1) * x2 + self.c0);
        (px, py, fx, fy)
    }

    /// Steps E and H: the double-exponential rejection loop.
    fn exponential_loop(&self, rng: &mut Xoshiro256PlusPlus) -> f64 {
        loop {
            let e: f64 = Exp1.sample(rng);
            let u: f64 = rng.random::<f64>() * 2.0 - 1.0;
            let t = 1.8 + if u < 0.0 { -e } else { e };
            if t > -0.6744 {
                let k = (self.lambda + self.s * t).floor();
                let (px, py, fx, fy) = self.f(k);
                if self.c * u.abs() <= py * (px + e).exp() - fy * (fx + e).exp() {
                    return k;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn ln_factorial(k: u64) -> f64 {
        (1..=k).map(|i| (i as f64).ln()).sum()
    }

    /// Chi-square goodness of fit against the Poisson pmf (bins with ≥ 20 expected counts,
    /// tails merged). Fixed seeds; the statistic must stay below the 0.1 % quantile of χ².
    #[test]
    fn matches_the_poisson_pmf() {
        for (seed, &lambda) in [3.7f64, 12.0, 15.5, 41.0, 360.0, 2500.0].iter().enumerate() {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed as u64 + 100);
            let n = 400_000usize;
            let kmax = (lambda + 12.0 * lambda.sqrt() + 20.0) as usize;
            let mut counts = vec![0u64; kmax + 1];
            for _ in 0..n {
                let k = poisson(&mut rng, lambda);
                assert_eq!(k, k.round());
                counts[(k as usize).min(kmax)] += 1;
            }
            let pmf: Vec<f64> = (0..=kmax)
                .map(|k| (k as f64 * lambda.ln() - lambda - ln_factorial(k as u64)).exp())
                .collect();
            // Merge into bins of ≥ 20 expected.
            let (mut chi2, mut dof) = (0.0, 0i64);
            let (mut e_acc, mut o_acc) = (0.0, 0.0);
            for k in 0..=kmax {
                e_acc += pmf[k] * n as f64;
                o_acc += counts[k] as f64;
                if e_acc >= 20.0 {
                    chi2 += (o_acc - e_acc).powi(2) / e_acc;
                    dof += 1;
                    e_acc = 0.0;
                    o_acc = 0.0;
                }
            }
            dof -= 1;
            // 0.1 % quantile of χ²(dof) ≈ dof + 3.1 √(2 dof) + 6 (Wilson–Hilferty, generous).
            let limit = dof as f64 + 3.1 * (2.0 * dof as f64).sqrt() + 6.0;
            assert!(
                chi2 < limit,
                "λ={lambda}: χ²={chi2:.1} for {dof} dof (limit {limit:.1})"
            );
        }
    }

    #[test]
    fn degenerate_means() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        assert_eq!(poisson(&mut rng, 0.0), 0.0);
        assert_eq!(poisson(&mut rng, -3.0), 0.0);
        assert_eq!(poisson(&mut rng, f64::NAN), 0.0);
        assert_eq!(poisson(&mut rng, 1e16), 1e16);
    }
}
