//! The Arrhenius law of a rate across temperatures: `α = α0 · exp(−Ea/(k_B T))`.
//!
//! Fitted as the straight line `ln α = ln α0 − (Ea/k_B)·(1/T)` by weighted least squares
//! with weights `(α/σ_α)²` (σ of ln α = σ_α/α to first order), and the unscaled covariance
//! (the σ_α are taken as known): for two temperatures this is the exact solution through
//! both points with the errors propagated from the two σ_α,
//!
//! `Ea = k_B ln(α1/α2)/(1/T2 − 1/T1)`,
//!
//! and for more the weighted fit. `Ea` in meV (k_B = 8.617333262e-2 meV/K, CODATA 2018),
//! `α0` in ps⁻¹ with `σ(α0) = α0 σ(ln α0)`.

/// One temperature's rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArrheniusPoint {
    /// Sample temperature (K).
    pub temperature_k: f64,
    /// Rate α (ps⁻¹).
    pub alpha_per_ps: f64,
    /// Its uncertainty (ps⁻¹).
    pub alpha_err_per_ps: f64,
}

/// The result of an Arrhenius fit.
#[derive(Clone, Debug, PartialEq)]
pub struct ArrheniusFit {
    /// The points, in the order given.
    pub points: Vec<ArrheniusPoint>,
    /// Activation energy Ea (meV).
    pub activation_energy_mev: f64,
    /// Its uncertainty (meV).
    pub activation_energy_err_mev: f64,
    /// Prefactor α0 (ps⁻¹).
    pub prefactor_per_ps: f64,
    /// Its uncertainty (ps⁻¹).
    pub prefactor_err_per_ps: f64,
    /// Weighted χ² of the line (0 for two temperatures).
    pub chi2: f64,
}

/// Why an Arrhenius fit failed.
#[derive(Clone, Debug, PartialEq)]
pub enum ArrheniusError {
    /// Fewer than two points.
    TooFewTemperatures(usize),
    /// A point is unusable.
    BadPoint {
        /// 0-based index.
        index: usize,
        /// What is wrong.
        message: String,
    },
    /// All temperatures are equal.
    OneTemperature(f64),
}

impl std::fmt::Display for ArrheniusError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ArrheniusError::TooFewTemperatures(n) => write!(
                f,
                "{n} temperature(s): the Arrhenius law needs rates at two or more temperatures"
            ),
            ArrheniusError::BadPoint { index, message } => {
                write!(f, "point {}: {message}", index + 1)
            }
            ArrheniusError::OneTemperature(t) => write!(
                f,
                "every rate is at {t} K: the Arrhenius law needs two or more temperatures"
            ),
        }
    }
}

impl std::error::Error for ArrheniusError {}

/// Boltzmann constant (meV/K).
pub fn boltzmann_mev_per_k() -> f64 {
    echolock_physics::constants::BOLTZMANN_J_PER_K / echolock_physics::constants::J_PER_MEV
}

/// Fit `α = α0 exp(−Ea/(k_B T))` to `points` (module documentation).
pub fn fit_arrhenius(points: &[ArrheniusPoint]) -> Result<ArrheniusFit, ArrheniusError> {
    if points.len() < 2 {
        return Err(ArrheniusError::TooFewTemperatures(points.len()));
    }
    for (index, p) in points.iter().enumerate() {
        let message = if !(p.temperature_k.is_finite() && p.temperature_k > 0.0) {
            format!("T = {} K: must be finite and > 0", p.temperature_k)
        } else if !(p.alpha_per_ps.is_finite() && p.alpha_per_ps > 0.0) {
            format!(
                "α = {} ps⁻¹: must be finite and > 0 (its logarithm is fitted)",
                p.alpha_per_ps
            )
        } else if !(p.alpha_err_per_ps.is_finite() && p.alpha_err_per_ps > 0.0) {
            format!(
                "uncertainty of α = {} ps⁻¹: must be finite and > 0",
                p.alpha_err_per_ps
            )
        } else {
            continue;
        };
        return Err(ArrheniusError::BadPoint { index, message });
    }
    // Weighted normal equations of y = b0 + b1 x, x = 1/T, y = ln α.
    let (mut s, mut sx, mut sxx, mut sy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let w = (p.alpha_per_ps / p.alpha_err_per_ps).powi(2);
        let x = 1.0 / p.temperature_k;
        let y = p.alpha_per_ps.ln();
        s += w;
        sx += w * x;
        sxx += w * x * x;
        sy += w * y;
        sxy += w * x * y;
    }
    // Centre x for accuracy: x̄ = Σwx/Σw.
    let xbar = sx / s;
    let sxx_c = sxx - sx * xbar;
    if !(sxx_c > 1e-12 * sxx) {
        return Err(ArrheniusError::OneTemperature(points[0].temperature_k));
    }
    let b1 = (sxy - xbar * sy) / sxx_c;
    let b0 = (sy - b1 * sx) / s;
    let var_b1 = 1.0 / sxx_c;
    let var_b0 = 1.0 / s + xbar * xbar / sxx_c;
    let kb = boltzmann_mev_per_k();
    let a0 = b0.exp();
    let chi2 = points
        .iter()
        .map(|p| {
            let r = p.alpha_per_ps.ln() - (b0 + b1 / p.temperature_k);
            r * r * (p.alpha_per_ps / p.alpha_err_per_ps).powi(2)
        })
        .sum();
    Ok(ArrheniusFit {
        points: points.to_vec(),
        activation_energy_mev: -b1 * kb,
        activation_energy_err_mev: var_b1.sqrt() * kb,
        prefactor_per_ps: a0,
        prefactor_err_per_ps: a0 * var_b0.sqrt(),
        chi2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_temperatures_are_exact() {
        let kb = boltzmann_mev_per_k();
        assert!((kb - 8.617_333_262_145e-2).abs() < 1e-14);
        let (ea, a0) = (60.0, 5.0);
        let pts: Vec<ArrheniusPoint> = [125.0, 135.0]
            .iter()
            .map(|&t| ArrheniusPoint {
                temperature_k: t,
                alpha_per_ps: a0 * (-ea / (kb * t)).exp(),
                alpha_err_per_ps: 1e-3,
            })
            .collect();
        let f = fit_arrhenius(&pts).unwrap();
        assert!((f.activation_energy_mev - ea).abs() < 1e-9);
        assert!((f.prefactor_per_ps - a0).abs() < 1e-9 * a0);
        assert!(f.chi2 < 1e-20);
        assert!(matches!(
            fit_arrhenius(&pts[..1]),
            Err(ArrheniusError::TooFewTemperatures(1))
        ));
        let same = [pts[0], pts[0]];
        assert!(matches!(
            fit_arrhenius(&same),
            Err(ArrheniusError::OneTemperature(_))
        ));
    }
}
