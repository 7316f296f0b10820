//! Fourier coefficients of a record that spans whole sawtooth periods, with the controller's
//! reference phases: the sample returned after command `j` (taken at the end of interval `j`,
//! read by the controller at step `j + 1`) is paired with `ψ = π(2(k_j + 1)/N − 1)`.
//! `c_n = (2/(K N)) Σ y e^{−inψ}` (crate conventions; `c_0/2` is the mean).

use echolock_physics::Complex64;

/// Accumulates `c_0 … c_{M−1}` over whole periods of `n` samples.
#[derive(Clone, Debug)]
pub struct HarmonicAccumulator {
    n: usize,
    k: usize,
    sums: Vec<Complex64>,
    samples: usize,
}

impl HarmonicAccumulator {
    /// Harmonics `0 … harmonics−1` for periods of `samples_per_period` samples.
    pub fn new(samples_per_period: usize, harmonics: usize) -> Self {
        HarmonicAccumulator {
            n: samples_per_period,
            k: 0,
            sums: vec![Complex64::new(0.0, 0.0); harmonics],
            samples: 0,
        }
    }

    /// Add the sample returned after the command of phase index `self.k`.
    pub fn push(&mut self, y: f64) {
        self.k = (self.k + 1) % self.n;
        let psi = core::f64::consts::PI * (2.0 * self.k as f64 / self.n as f64 - 1.0);
        for (h, s) in self.sums.iter_mut().enumerate() {
            *s += Complex64::from_polar(y, -(h as f64) * psi);
        }
        self.samples += 1;
    }

    /// Coefficients so far (exact only after whole periods).
    pub fn coefficients(&self) -> Vec<Complex64> {
        let scale = 2.0 / self.samples.max(1) as f64;
        self.sums.iter().map(|s| s * scale).collect()
    }

    /// Samples accumulated.
    pub fn samples(&self) -> usize {
        self.samples
    }
}
