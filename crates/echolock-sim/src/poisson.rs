//! Exact Poisson deviates for a mean that changes every sample.
//!
//! `rand_distr::Poisson` rebuilds a dozen constants (powers, square roots, polynomial
//! coefficients) for every new λ, which costs more than the sampling itself when λ changes
//! each sample, as the detector's count rate does. This is the same algorithm — Ahrens &
//! Dieter (1982), "Computer generation of Poisson deviates from modified normal
//! distributions", ACM TOMS 8, 163, method PD, as implemented in `rand_distr` 0.6
//! (MIT/Apache-2.0) — with the constants of the rare slow paths computed only when a sample
//! reaches them. The fast path (steps N, I, S) needs one normal deviate `t`, one square root
//! and one uniform deviate `u` (used by step S only, for about half of the samples, but
//! drawn for all). It is split in two so that a block of samples can run it as one
//! vectorisable loop: [`fast`] takes λ, √λ, `t` and `u` and returns the deviate, or NaN
//! when a slow step is needed (0.8 % of samples at λ = 360); [`finish`] then completes those
//! with further random numbers from a generator of its own. Small means (λ < 12) use Knuth's
//! product method, as `rand_distr` does. The result has exactly the Poisson distribution
//! (tested below against the probability mass function).

use crate::draws::uniform;
use rand::{Rng, RngExt};
use rand_distr::{Distribution, Exp1};
use rand_xoshiro::Xoshiro256PlusPlus;

/// A Poisson deviate of mean `lambda` (0 for `lambda ≤ 0` or NaN), all its random numbers
/// from `rng`: the normal of step N, the uniform of step S, then the slow steps if needed.
pub fn poisson(rng: &mut Xoshiro256PlusPlus, lambda: f64) -> f64 {
    let t = crate::normal::standard_normal(rng);
    let u = uniform(rng.next_u64());
    from_draws(rng, lambda, lambda.sqrt(), t, u)
}

/// The deviate for mean `lambda` (√λ = `sqrt_lambda`) from step N's normal `t` and step
/// S's uniform `u`: [`fast`], or [`finish`] with the slow steps' numbers from `slow_rng`.
#[inline(always)]
pub fn from_draws(
    slow_rng: &mut Xoshiro256PlusPlus,
    lambda: f64,
    sqrt_lambda: f64,
    t: f64,
    u: f64,
) -> f64 {
    let k = fast(lambda, sqrt_lambda, t, u);
    if k.is_nan() {
        finish(slow_rng, lambda, sqrt_lambda, t, u)
    } else {
        k
    }
}

/// Steps N, I and S of method PD for mean `lambda` (√λ = `sqrt_lambda`) with the standard
/// normal `t` and the uniform `u`: the deviate when one of them accepts, NaN when the slow
/// steps must decide ([`finish`]) or the mean is outside the fast range 12 ≤ λ < 1e15.
/// Written without branches, so that a loop of it vectorises.
#[inline(always)]
pub fn fast(lambda: f64, sqrt_lambda: f64, t: f64, u: f64) -> f64 {
    let g = lambda + sqrt_lambda * t;
    let k = floor_small(g);
    // Step I accepts if k ≥ floor(λ − 1.1484), i.e. (k integer) k + 1 > λ − 1.1484; step
    // S (the squeeze) if 6λ²u ≥ (λ − k)³.
    let dl = lambda - k;
    let step_i = k + 1.0 > lambda - 1.1484;
    let step_s = 6.0 * lambda * lambda * u >= dl * dl * dl;
    // `&`, not `Range::contains` (`&&`): no branch, so that a loop of this vectorises.
    #[allow(clippy::manual_range_contains)]
    let in_range = (lambda >= 12.0) & (lambda < 1.0e15) & (g >= 0.0);
    if in_range & (step_i | step_s) {
        k
    } else {
        f64::NAN
    }
}

/// The deviate for a sample that [`fast`] did not accept (same arguments), the slow steps'
/// random numbers from `rng`.
#[cold]
#[inline(never)]
pub fn finish(rng: &mut Xoshiro256PlusPlus, lambda: f64, sqrt_lambda: f64, t: f64, u: f64) -> f64 {
    if !(lambda > 0.0) {
        return 0.0;
    }
    if lambda < 12.0 {
        return knuth(rng, lambda);
    }
    if !(lambda < 1.0e15) {
        // The relative counting noise is below 1e-7 here; keep the mean.
        return lambda.round();
    }
    let g = lambda + sqrt_lambda * t;
    let candidate = (g >= 0.0).then(|| (floor_small(g), u));
    slow_steps(rng, lambda, sqrt_lambda, candidate)
}

/// `floor(g)` for |g| < 2^51 without a conversion to an integer (vectorisable): adding and
/// subtracting 1.5·2^52 rounds to the nearest integer, one less if that rounded up.
#[inline(always)]
fn floor_small(g: f64) -> f64 {
    use crate::fastmath::MAGIC;
    let r = (g + MAGIC) - MAGIC;
    r - if r > g { 1.0 } else { 0.0 }
}

/// Steps P/Q (for the candidate `k` with the uniform `u` of step S, when step N gave one)
/// and the exponential loop E/H.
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
    fn floor_without_integer_conversion() {
        let mut xs = vec![
            0.0,
            0.25,
            0.5,
            1.0,
            1.5,
            2.5,
            3.5,
            12.0,
            359.999_999_999,
            1e15,
        ];
        for k in [1.0f64, 2.0, 7.0, 360.0, 4096.0, 1e12, 1e15, 2.2e15] {
            xs.extend([k, k.next_up(), k.next_down(), k + 0.5, k - 0.5]);
        }
        let mut x = -2000.0f64;
        while x < 2000.0 {
            xs.push(x);
            x += 0.013_7;
        }
        for g in xs.iter().flat_map(|&g| [g, -g]) {
            assert_eq!(floor_small(g), g.floor(), "{g}");
        }
    }

    #[test]
    fn uniform_covers_the_unit_interval() {
        assert_eq!(uniform(0), 0.0);
        assert_eq!(uniform(u64::MAX), 1.0 - f64::EPSILON);
        assert_eq!(uniform(1u64 << 63), 0.5);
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
