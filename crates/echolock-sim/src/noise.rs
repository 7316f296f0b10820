//! Noise sources, all drawn from one seeded generator (xoshiro256++) per run so that the same
//! seed gives the same run bit for bit:
//!
//! * **counting noise**: the detector current over a step of length `h` is
//!   `q · Poisson(w h / q)` / h, with the charge per effective count `q = C / rate` chosen so
//!   that the mean signal C carries `rate` effective counts per second;
//! * **white electronic noise** of density `d` (A/√Hz) added to each sample: rms `d √(fs/2)`;
//! * **slow intensity drift**: a multiplicative Ornstein–Uhlenbeck process of relative rms
//!   `σ_d` and correlation time `T_d`, advanced exactly:
//!   `x ← ρ x + σ_d √(1 − ρ²) N(0, 1)`, `ρ = e^{−Δt/T_d}`.

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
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
        let z: f64 = StandardNormal.sample(rng);
        self.x = z;
    }

    /// Advance by one interval; returns the multiplicative factor `1 + rms · x`.
    #[inline]
    pub fn advance(&mut self, rng: &mut Xoshiro256PlusPlus) -> f64 {
        let z: f64 = StandardNormal.sample(rng);
        self.x = self.rho * self.x + self.kick * z;
        1.0 + self.rms * self.x
    }

    /// Current factor `1 + rms · x`.
    pub fn factor(&self) -> f64 {
        1.0 + self.rms * self.x
    }
}

/// The run's random numbers.
#[derive(Clone, Debug)]
pub struct NoiseSource {
    rng: Xoshiro256PlusPlus,
}

impl NoiseSource {
    /// A generator seeded with `seed` (and a stream number, so that independent parts of one
    /// run can draw independent streams from one seed).
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        for _ in 0..stream {
            rng.jump();
        }
        NoiseSource { rng }
    }

    /// The generator.
    pub fn rng(&mut self) -> &mut Xoshiro256PlusPlus {
        &mut self.rng
    }

    /// A Poisson deviate of mean `lambda` (0 for λ ≤ 0); see [`crate::poisson`].
    #[inline]
    pub fn poisson(&mut self, lambda: f64) -> f64 {
        crate::poisson::poisson(&mut self.rng, lambda)
    }

    /// A standard normal deviate.
    #[inline]
    pub fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Poisson deviates have the right mean and variance (fixed seed, 5σ tolerances).
    #[test]
    fn poisson_mean_and_variance() {
        for &lambda in &[0.3, 4.0, 37.0, 360.0, 5.0e4] {
            let mut n = NoiseSource::new(7, 0);
            let count = 200_000;
            let (mut s, mut s2) = (0.0, 0.0);
            for _ in 0..count {
                let k = n.poisson(lambda);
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
        let mut n = NoiseSource::new(3, 1);
        let mut ou = OrnsteinUhlenbeck::new(0.01, 10.0, 1.0);
        ou.start(n.rng());
        let count = 400_000;
        let (mut s2, mut lag) = (0.0, 0.0);
        let mut prev = ou.factor() - 1.0;
        for _ in 0..count {
            let v = ou.advance(n.rng()) - 1.0;
            s2 += v * v;
            lag += v * prev;
            prev = v;
        }
        let rms = (s2 / count as f64).sqrt();
        assert!((rms - 0.01).abs() < 0.0005, "{rms}");
        let rho = lag / s2;
        assert!((rho - (-0.1f64).exp()).abs() < 0.01, "{rho}");
    }

    #[test]
    fn streams_differ_and_repeat() {
        let a: Vec<f64> = (0..4).map(|_| NoiseSource::new(1, 0).normal()).collect();
        let mut s0 = NoiseSource::new(1, 0);
        let mut s1 = NoiseSource::new(1, 1);
        assert_ne!(s0.normal(), s1.normal());
        assert_eq!(a[0], a[1]);
    }
}
