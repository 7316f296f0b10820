//! Noise sources, all drawn from generators seeded by the run's seed so that the same seed
//! gives the same run bit for bit:
//!
//! * **counting noise**: the detector current over a step of length `h` is
//!   `q · Poisson(w h / q)` / h, with the charge per effective count `q = C / rate` chosen so
//!   that the mean signal C carries `rate` effective counts per second;
//! * **white electronic noise** of density `d` (A/√Hz) added to each sample: rms `d √(fs/2)`;
//! * **slow intensity drift**: a multiplicative Ornstein–Uhlenbeck process of relative rms
//!   `σ_d` and correlation time `T_d`, advanced exactly:
//!   `x ← ρ x + σ_d √(1 − ρ²) N(0, 1)`, `ρ = e^{−Δt/T_d}`.
//!
//! The random numbers come in five streams ([`NoiseSource`]), xoshiro256++ generators 2¹²⁸
//! outputs apart in the sequence of the one seeded with the run's seed (its jump). The
//! **main** stream gives each sample a fixed number of 64-bit words, in sample order: with
//! counting noise, the word of the Poisson sampler's normal deviate `t` and the word of its
//! uniform `u`; with white noise, the word of its normal `z`. Everything whose need depends
//! on the values — the ziggurat's wedges and tail (1.2 % of normals), the Poisson sampler's
//! slow steps (0.8 % at λ = 360) — draws from a stream of its own (one each for `t`, `z` and
//! the Poisson slow steps), in sample order, and the drift from a fifth. So the words a
//! block of samples needs are known before any is used: the block interface draws them in
//! one loop and runs the samplers' fast paths as loops over the block, and still gives,
//! bit for bit, what stepping sample by sample gives.

use crate::normal::{ZIGGURAT, Ziggurat, standard_normal, ziggurat_with_continuation};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Exact Ornstein–Uhlenbeck update of a unit-rms process.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrnsteinUhlenbeck {
    rho: f64,
    kick: f64,
    rms: f64,
    /// Current value (unit rms before scaling).
    pub x: f64,
}

impl OrnsteinUhlenbeck {
    /// Relative rms `rms`, correlation time `time_s`, update interval `dt_s`.
    pub fn new(rms: f64, time_s: f64, dt_s: f64) -> Self {
        let rho = (-dt_s / time_s).exp();
        OrnsteinUhlenbeck {
            rho,
            kick: (1.0 - rho * rho).max(0.0).sqrt(),
            rms,
            x: 0.0,
        }
    }

    /// Start from a draw of the stationary distribution.
    pub fn start(&mut self, rng: &mut Xoshiro256PlusPlus) {
        let z: f64 = standard_normal(rng);
        self.x = z;
    }

    /// Advance by one interval; returns the multiplicative factor `1 + rms · x`.
    #[inline]
    pub fn advance(&mut self, rng: &mut Xoshiro256PlusPlus) -> f64 {
        self.step(standard_normal(rng))
    }

    /// Advance by one interval with the standard normal deviate `z`; returns the factor.
    #[inline(always)]
    pub fn step(&mut self, z: f64) -> f64 {
        self.x = self.rho * self.x + self.kick * z;
        1.0 + self.rms * self.x
    }

    /// Current factor `1 + rms · x`.
    pub fn factor(&self) -> f64 {
        1.0 + self.rms * self.x
    }
}

/// The run's random numbers: the five streams of the module documentation.
#[derive(Clone)]
pub struct NoiseSource {
    /// Per-sample words (`t`, `u`, `z`), a fixed number per sample.
    pub(crate) main: Xoshiro256PlusPlus,
    /// Continuations of the ziggurat for the counting noise's normals.
    pub(crate) rare_t: Xoshiro256PlusPlus,
    /// Continuations of the ziggurat for the white noise's normals.
    pub(crate) rare_z: Xoshiro256PlusPlus,
    /// The Poisson sampler's slow steps and small means.
    pub(crate) rare_p: Xoshiro256PlusPlus,
    /// The intensity drift.
    pub(crate) drift: Xoshiro256PlusPlus,
    pub(crate) zig: &'static Ziggurat,
}

impl std::fmt::Debug for NoiseSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NoiseSource")
            .field("main", &self.main)
            .finish_non_exhaustive()
    }
}

impl NoiseSource {
    /// The streams of a run with `seed`: the generator seeded with `seed` and the four after
    /// it, each a jump (2¹²⁸ outputs) on.
    pub fn new(seed: u64) -> Self {
        let mut g = Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut next = || {
            let s = g.clone();
            g.jump();
            s
        };
        NoiseSource {
            main: next(),
            rare_t: next(),
            rare_z: next(),
            rare_p: next(),
            drift: next(),
            zig: &ZIGGURAT,
        }
    }

    /// The drift's generator.
    pub fn drift_rng(&mut self) -> &mut Xoshiro256PlusPlus {
        &mut self.drift
    }

    /// The counting noise's count for mean `lambda` (0 for λ ≤ 0): two words of the main
    /// stream (the normal `t`, by the ziggurat, and the uniform `u`), then
    /// [`crate::poisson::fast`], or [`crate::poisson::finish`] with the slow steps' stream.
    #[inline]
    pub fn counts(&mut self, lambda: f64) -> f64 {
        let t = ziggurat_with_continuation(self.main.next_u64(), &mut self.rare_t, self.zig);
        let u = crate::draws::uniform(self.main.next_u64());
        crate::poisson::from_draws(&mut self.rare_p, lambda, lambda.sqrt(), t, u)
    }

    /// The white noise's standard normal: one word of the main stream (ziggurat).
    #[inline]
    pub fn white(&mut self) -> f64 {
        ziggurat_with_continuation(self.main.next_u64(), &mut self.rare_z, self.zig)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Poisson deviates have the right mean and variance (fixed seed, 5σ tolerances).
    #[test]
    fn poisson_mean_and_variance() {
        for &lambda in &[0.3, 4.0, 37.0, 360.0, 5.0e4] {
            let mut n = NoiseSource::new(7);
            let count = 200_000;
            let (mut s, mut s2) = (0.0, 0.0);
            for _ in 0..count {
                let k = n.counts(lambda);
                assert_eq!(k, k.round());
                s += k;
                s2 += k * k;
            }
            let mean = s / count as f64;
            let var = s2 / count as f64 - mean * mean;
            let se_mean = (lambda / count as f64).sqrt();
            // var of the sample variance ≈ (2λ² + λ)/n for a Poisson
            let se_var = ((2.0 * lambda * lambda + lambda) / count as f64).sqrt();
            assert!(
                (mean - lambda).abs() < 5.0 * se_mean,
                "λ={lambda}: mean {mean}"
            );
            assert!((var - lambda).abs() < 5.0 * se_var, "λ={lambda}: var {var}");
        }
    }

    #[test]
    fn ou_is_stationary_with_the_right_rms_and_correlation() {
        let mut n = NoiseSource::new(3);
        let mut ou = OrnsteinUhlenbeck::new(0.01, 10.0, 1.0);
        ou.start(n.drift_rng());
        let count = 400_000;
        let (mut s2, mut lag) = (0.0, 0.0);
        let mut prev = ou.factor() - 1.0;
        for _ in 0..count {
            let v = ou.advance(n.drift_rng()) - 1.0;
            s2 += v * v;
            lag += v * prev;
            prev = v;
        }
        let rms = (s2 / count as f64).sqrt();
        assert!((rms - 0.01).abs() < 0.0005, "{rms}");
        let rho = lag / s2;
        assert!((rho - (-0.1f64).exp()).abs() < 0.01, "{rho}");
    }

    /// The ziggurat's deviates follow the normal CDF: a χ² test on 100 equiprobable bins and
    /// the first four moments, 2·10⁶ draws, fixed seed.
    #[test]
    fn ziggurat_is_normal() {
        let mut n = NoiseSource::new(11);
        let count = 2_000_000;
        let bins = 100usize;
        let mut hist = vec![0u64; bins];
        let (mut m1, mut m2, mut m3, mut m4) = (0.0, 0.0, 0.0, 0.0);
        let cdf = |x: f64| 0.5 * (1.0 + erf(x / core::f64::consts::SQRT_2));
        let mut tail = 0u64;
        for _ in 0..count {
            let x = n.white();
            let b = ((cdf(x) * bins as f64) as usize).min(bins - 1);
            hist[b] += 1;
            m1 += x;
            m2 += x * x;
            m3 += x * x * x;
            m4 += x * x * x * x;
            if x.abs() > crate::normal::ZIG_R {
                tail += 1;
            }
        }
        let e = count as f64 / bins as f64;
        let chi2: f64 = hist.iter().map(|&o| (o as f64 - e).powi(2) / e).sum();
        assert!(
            chi2 < 99.0 + 3.1 * (2.0f64 * 99.0).sqrt() + 6.0,
            "χ² = {chi2}"
        );
        let c = count as f64;
        assert!((m1 / c).abs() < 5.0 / c.sqrt());
        assert!((m2 / c - 1.0).abs() < 5.0 * (2.0 / c).sqrt());
        assert!((m3 / c).abs() < 5.0 * (15.0 / c).sqrt());
        assert!((m4 / c - 3.0).abs() < 5.0 * (96.0 / c).sqrt());
        // P(|x| > r) = 2.58e-4: the tail is exercised.
        let p_tail = tail as f64 / c;
        assert!((p_tail / 2.58e-4 - 1.0).abs() < 0.15, "{p_tail}");
    }

    /// erf by its Taylor series (|x| < 3) or the continued fraction complement.
    fn erf(x: f64) -> f64 {
        if x.abs() > 3.0 {
            let t = x.abs();
            // erfc via continued fraction (Lentz), enough for the tails
            let mut f = t;
            for k in (1..60).rev() {
                f = t + (k as f64 / 2.0) / f;
            }
            let erfc = (-t * t).exp() / (f * core::f64::consts::PI.sqrt());
            return x.signum() * (1.0 - erfc);
        }
        let mut sum = 0.0;
        let mut term = x;
        let mut k = 0.0;
        while term.abs() > 1e-17 {
            sum += term / (2.0 * k + 1.0);
            k += 1.0;
            term *= -x * x / k;
        }
        2.0 / core::f64::consts::PI.sqrt() * sum
    }

    #[test]
    fn streams_differ_and_repeat() {
        let first = |n: &mut NoiseSource| {
            [
                n.main.next_u64(),
                n.rare_t.next_u64(),
                n.rare_z.next_u64(),
                n.rare_p.next_u64(),
                n.drift.next_u64(),
            ]
        };
        let a = first(&mut NoiseSource::new(1));
        assert_eq!(a, first(&mut NoiseSource::new(1)));
        assert_ne!(a, first(&mut NoiseSource::new(2)));
        for i in 0..5 {
            for j in 0..i {
                assert_ne!(a[i], a[j]);
            }
        }
        // Stream 0 is the generator seeded with the seed; the next one is a jump on.
        let mut g = Xoshiro256PlusPlus::seed_from_u64(1);
        assert_eq!(a[0], g.clone().next_u64());
        g.jump();
        assert_eq!(a[1], g.next_u64());
    }
}
