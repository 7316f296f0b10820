//! Wavelength distributions of the beam and their characteristic functions.
//!
//! The beam's polarisation after a precession `φ0` (the angle at the mean wavelength λ0) is
//! the characteristic function of `x = λ/λ0` (paper eq. S2):
//! `χ(φ0) = ∫ ρ(x) e^{iφ0 x} dx / ∫ ρ(x) dx`.
//! For a Gaussian of relative width `s` this is `e^{iφ0 − (sφ0)²/2}`
//! ([`crate::polarisation_gaussian`]). A tabulated ρ (for example a measured, skewed
//! distribution) is integrated numerically: ρ is taken as piecewise linear between the
//! tabulated points and each segment is integrated exactly.

use crate::precession::polarisation_gaussian;
use num_complex::Complex64;

/// A distribution of relative wavelength `x = λ/λ0`.
#[derive(Clone, Debug, PartialEq)]
pub enum WavelengthDistribution {
    /// Gaussian with mean 1 and standard deviation `spread_rel` (σλ/λ0).
    Gaussian {
        /// Relative standard deviation σλ/λ0.
        spread_rel: f64,
    },
    /// Piecewise-linear density through `(x[i], density[i])`, `x` strictly increasing.
    Tabulated(Tabulated),
}

/// A tabulated, piecewise-linear density of `x = λ/λ0` (normalised on construction).
#[derive(Clone, Debug, PartialEq)]
pub struct Tabulated {
    x: Vec<f64>,
    density: Vec<f64>,
}

/// Why a tabulated distribution was refused.
#[derive(Clone, Debug, PartialEq)]
pub enum TableError {
    /// Fewer than two points.
    TooShort(usize),
    /// `x` and `density` lengths differ.
    LengthMismatch(usize, usize),
    /// `x` is not strictly increasing at this index.
    NotIncreasing(usize),
    /// A density value is negative or not finite at this index.
    BadDensity(usize),
    /// The density integrates to zero.
    ZeroNorm,
}

impl core::fmt::Display for TableError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            TableError::TooShort(n) => write!(f, "needs at least 2 points, got {n}"),
            TableError::LengthMismatch(a, b) => {
                write!(f, "{a} wavelengths but {b} density values")
            }
            TableError::NotIncreasing(i) => {
                write!(f, "wavelengths must increase strictly (index {i})")
            }
            TableError::BadDensity(i) => write!(f, "density must be finite and ≥ 0 (index {i})"),
            TableError::ZeroNorm => write!(f, "density integrates to zero"),
        }
    }
}

impl std::error::Error for TableError {}

impl Tabulated {
    /// A tabulated density; `x` is λ/λ0 (strictly increasing), `density` ≥ 0.
    pub fn new(x: Vec<f64>, density: Vec<f64>) -> Result<Self, TableError> {
        if x.len() != density.len() {
            return Err(TableError::LengthMismatch(x.len(), density.len()));
        }
        if x.len() < 2 {
            return Err(TableError::TooShort(x.len()));
        }
        for i in 1..x.len() {
            if !(x[i] > x[i - 1]) || !x[i].is_finite() || !x[i - 1].is_finite() {
                return Err(TableError::NotIncreasing(i));
            }
        }
        for (i, d) in density.iter().enumerate() {
            if !(d.is_finite() && *d >= 0.0) {
                return Err(TableError::BadDensity(i));
            }
        }
        let mut t = Tabulated { x, density };
        let norm = t.raw_characteristic(0.0).re;
        if !(norm > 0.0) {
            return Err(TableError::ZeroNorm);
        }
        for d in &mut t.density {
            *d /= norm;
        }
        Ok(t)
    }

    /// Tabulate a Gaussian of relative width `spread_rel` over ±`half_width_sigmas` σ with
    /// `points` points (used to test the numerical integration against the closed form).
    pub fn gaussian(spread_rel: f64, half_width_sigmas: f64, points: usize) -> Self {
        let n = points.max(2);
        let x: Vec<f64> = (0..n)
            .map(|i| 1.0 + spread_rel * half_width_sigmas * (2.0 * i as f64 / (n - 1) as f64 - 1.0))
            .collect();
        let density = x
            .iter()
            .map(|&xi| (-0.5 * ((xi - 1.0) / spread_rel).powi(2)).exp())
            .collect();
        // Gaussian points are valid by construction.
        match Tabulated::new(x, density) {
            Ok(t) => t,
            Err(_) => unreachable!("a sampled Gaussian is a valid table"),
        }
    }

    /// Relative wavelengths of the table.
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// Normalised densities of the table.
    pub fn density(&self) -> &[f64] {
        &self.density
    }

    /// Mean of x.
    pub fn mean(&self) -> f64 {
        self.moment(1)
    }

    /// Standard deviation of x.
    pub fn std_dev(&self) -> f64 {
        let m = self.mean();
        (self.moment(2) - m * m).max(0.0).sqrt()
    }

    /// ∫ x^k ρ dx by exact integration of the piecewise-linear density (k ≤ 2).
    fn moment(&self, k: i32) -> f64 {
        let mut sum = 0.0;
        for i in 1..self.x.len() {
            let (a, b) = (self.x[i - 1], self.x[i]);
            let (ra, rb) = (self.density[i - 1], self.density[i]);
            // Simpson is exact for polynomials of degree ≤ 3 (here ≤ 3).
            let m = 0.5 * (a + b);
            let rm = 0.5 * (ra + rb);
            let f = |x: f64, r: f64| r * x.powi(k);
            sum += (b - a) / 6.0 * (f(a, ra) + 4.0 * f(m, rm) + f(b, rb));
        }
        sum
    }

    /// ∫ ρ(x) e^{iφx} dx, integrated exactly segment by segment.
    fn raw_characteristic(&self, phase_rad: f64) -> Complex64 {
        let mut sum = Complex64::new(0.0, 0.0);
        for i in 1..self.x.len() {
            let (a, b) = (self.x[i - 1], self.x[i]);
            let (ra, rb) = (self.density[i - 1], self.density[i]);
            let m = 0.5 * (a + b);
            let w = 0.5 * (b - a);
            let mean = 0.5 * (ra + rb);
            let slope = (rb - ra) / (2.0 * w);
            let z = phase_rad * w;
            let (sinc, k) = sinc_and_k(z);
            // ∫_{-w}^{w} (mean + slope t) e^{iφt} dt = 2w·mean·sinc(z) + i·slope·2w²·k(z)
            let seg = Complex64::new(2.0 * w * mean * sinc, slope * 2.0 * w * w * k);
            sum += Complex64::from_polar(1.0, phase_rad * m) * seg;
        }
        sum
    }
}

/// `sinc(z) = sin z / z` and `k(z) = (sin z − z cos z) / z²`, with series near 0.
fn sinc_and_k(z: f64) -> (f64, f64) {
    if z.abs() < 1e-3 {
        let z2 = z * z;
        (
            1.0 - z2 / 6.0 + z2 * z2 / 120.0,
            z / 3.0 - z * z2 / 30.0 + z * z2 * z2 / 840.0,
        )
    } else {
        let (s, c) = z.sin_cos();
        (s / z, (s - z * c) / (z * z))
    }
}

impl WavelengthDistribution {
    /// Characteristic function `χ(φ0) = E[e^{iφ0 x}]`: the beam's complex polarisation after
    /// a precession `phase_rad` at the mean wavelength.
    pub fn characteristic(&self, phase_rad: f64) -> Complex64 {
        match self {
            WavelengthDistribution::Gaussian { spread_rel } => {
                polarisation_gaussian(phase_rad, *spread_rel)
            }
            WavelengthDistribution::Tabulated(t) => t.raw_characteristic(phase_rad),
        }
    }

    /// Relative standard deviation σλ/λ0 of the distribution.
    pub fn spread_rel(&self) -> f64 {
        match self {
            WavelengthDistribution::Gaussian { spread_rel } => *spread_rel,
            WavelengthDistribution::Tabulated(t) => t.std_dev() / t.mean(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The numerical integration of a finely tabulated Gaussian reproduces the closed form.
    #[test]
    fn tabulated_gaussian_matches_closed_form() {
        let s = 0.0105;
        let tab = WavelengthDistribution::Tabulated(Tabulated::gaussian(s, 9.0, 20001));
        let closed = WavelengthDistribution::Gaussian { spread_rel: s };
        for &phi in &[0.0, 1.0, -3.1, 10.0, 100.0, 250.0, -400.0] {
            let a = tab.characteristic(phi);
            let b = closed.characteristic(phi);
            assert!((a - b).norm() < 2e-7, "phi={phi}: {a} vs {b}");
        }
        assert!((tab.spread_rel() - s).abs() < 1e-6);
    }

    /// A slow, obvious reference: midpoint-rule integration with many more points.
    #[test]
    fn skewed_table_matches_brute_force() {
        let x: Vec<f64> = (0..41).map(|i| 0.95 + 0.1 * i as f64 / 40.0).collect();
        let d: Vec<f64> = x
            .iter()
            .map(|&xi| ((xi - 0.95) * 40.0).powi(2) * (-(xi - 0.95) * 60.0).exp())
            .collect();
        let t = Tabulated::new(x.clone(), d.clone()).unwrap();
        let dist = WavelengthDistribution::Tabulated(t.clone());
        for &phi in &[0.5, 30.0, 120.0] {
            let n = 200_000;
            let mut num = Complex64::new(0.0, 0.0);
            let mut den = 0.0;
            for k in 0..n {
                let xx = 0.95 + 0.1 * (k as f64 + 0.5) / n as f64;
                // linear interpolation of the table
                let j = (((xx - 0.95) / 0.1 * 40.0) as usize).min(39);
                let f = (xx - x[j]) / (x[j + 1] - x[j]);
                let r = d[j] * (1.0 - f) + d[j + 1] * f;
                num += Complex64::from_polar(r, phi * xx);
                den += r;
            }
            let reference = num / den;
            let got = dist.characteristic(phi);
            assert!(
                (got - reference).norm() < 1e-8,
                "phi={phi}: {got} vs {reference}"
            );
        }
        assert!(t.mean() > 0.95 && t.mean() < 1.05);
    }

    #[test]
    fn bad_tables_are_refused() {
        assert_eq!(
            Tabulated::new(vec![1.0], vec![1.0]),
            Err(TableError::TooShort(1))
        );
        assert_eq!(
            Tabulated::new(vec![1.0, 1.0], vec![1.0, 1.0]),
            Err(TableError::NotIncreasing(1))
        );
        assert_eq!(
            Tabulated::new(vec![1.0, 2.0], vec![1.0, f64::NAN]),
            Err(TableError::BadDensity(1))
        );
        assert_eq!(
            Tabulated::new(vec![1.0, 2.0], vec![0.0, 0.0]),
            Err(TableError::ZeroNorm)
        );
        assert_eq!(
            Tabulated::new(vec![1.0, 2.0], vec![0.0]),
            Err(TableError::LengthMismatch(2, 1))
        );
    }
}
