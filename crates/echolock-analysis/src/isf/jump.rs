//! The Chudley–Elliott jump model (Chudley & Elliott, *Proc. Phys. Soc.* 77, 353 (1961)) of
//! the decay rate against momentum transfer, in its standard form:
//!
//! `Γ(ΔK) = (2/τ) · (1/N) Σ_n sin²(ΔK · l_n / 2)`,
//!
//! τ the mean residence time (ps), `l_n = l cos(θ + n·360°/N)` the N jump vectors of length
//! l (Å) projected on ΔK, θ the azimuth between ΔK and the first jump vector: hexagonal
//! N = 6, square N = 4. The defaults, hexagonal with l = 2.72 Å and θ = 30°, are those of
//! the published water/Ir(111) analysis. That script writes `(2/τ) Σ_n sin²(…)` without the
//! 1/N: its τ is N times this one (6×). The 2-D tracer diffusion constant is
//! `D = l²/(4τ)` (m²/s from l in Å and τ in ps).
//!
//! The fit is weighted least squares of the rates α_i with weights 1/σ_i² (σ_i the 68 %
//! half-widths of the ISF fits). With `s_i = 2 S(ΔK_i)` the model is linear in k = 1/τ, so
//! the minimum is closed-form, `k = Σ w s α / Σ w s²`, and τ = 1/k is exactly the minimum of
//! the fit in τ. τ's uncertainty is that fit's, as for every fit here (MATLAB's `confint`,
//! weights relative): `SE(τ) = τ² √(χ²/(n − 1) / Σ w s²)` (the Jacobian at the optimum,
//! ∂α/∂τ = −s/τ²), half-width = `t_{(1+level)/2}(n − 1) · SE(τ)`, and D's half-width
//! `D · half-width(τ)/τ`.

use super::student_t::t_quantile;

/// The lattice of adsorption sites.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lattice {
    /// Six jump vectors, 60° apart.
    Hexagonal,
    /// Four jump vectors, 90° apart.
    Square,
}

impl Lattice {
    /// Jump vectors N.
    pub fn jumps(self) -> usize {
        match self {
            Lattice::Hexagonal => 6,
            Lattice::Square => 4,
        }
    }

    /// `hexagonal` or `square`.
    pub fn name(self) -> &'static str {
        match self {
            Lattice::Hexagonal => "hexagonal",
            Lattice::Square => "square",
        }
    }

    /// The lattice from its name.
    pub fn from_name(s: &str) -> Option<Self> {
        [Lattice::Hexagonal, Lattice::Square]
            .into_iter()
            .find(|l| l.name() == s)
    }
}

/// The jump geometry: lattice, jump length and the azimuth of ΔK to the first jump.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JumpGeometry {
    /// Lattice.
    pub lattice: Lattice,
    /// Jump length l (Å).
    pub jump_length_angstrom: f64,
    /// Azimuth θ between ΔK and the first jump vector (degrees).
    pub azimuth_deg: f64,
}

impl Default for JumpGeometry {
    /// The published analysis: hexagonal, l = 2.72 Å, θ = 30°.
    fn default() -> Self {
        JumpGeometry {
            lattice: Lattice::Hexagonal,
            jump_length_angstrom: 2.72,
            azimuth_deg: 30.0,
        }
    }
}

impl JumpGeometry {
    /// `S(ΔK) = (1/N) Σ_n sin²(ΔK l cos(θ + n·360°/N) / 2)` for ΔK in Å⁻¹.
    pub fn structure(&self, dk_per_angstrom: f64) -> f64 {
        let n = self.lattice.jumps();
        let mut s = 0.0;
        for k in 0..n {
            let phi = (self.azimuth_deg + 360.0 * k as f64 / n as f64).to_radians();
            let x = 0.5 * dk_per_angstrom * self.jump_length_angstrom * phi.cos();
            s += x.sin().powi(2);
        }
        s / n as f64
    }

    /// `Γ(ΔK) = (2/τ) S(ΔK)` (ps⁻¹).
    pub fn rate_per_ps(&self, dk_per_angstrom: f64, tau_ps: f64) -> f64 {
        2.0 / tau_ps * self.structure(dk_per_angstrom)
    }

    fn check(&self) -> Result<(), JumpError> {
        if !(self.jump_length_angstrom.is_finite() && self.jump_length_angstrom > 0.0) {
            return Err(JumpError::BadGeometry(format!(
                "jump length {} Å: must be finite and > 0",
                self.jump_length_angstrom
            )));
        }
        if !self.azimuth_deg.is_finite() {
            return Err(JumpError::BadGeometry(format!(
                "azimuth {}°: must be finite",
                self.azimuth_deg
            )));
        }
        Ok(())
    }
}

/// One rate: α(ΔK) with its uncertainty (the half-width used for the weight).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RatePoint {
    /// ΔK (Å⁻¹), either sign.
    pub dk_per_angstrom: f64,
    /// α (ps⁻¹).
    pub alpha_per_ps: f64,
    /// Its uncertainty (ps⁻¹), > 0.
    pub alpha_err_per_ps: f64,
}

/// The result of a Chudley–Elliott fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChudleyElliottFit {
    /// The geometry.
    pub geometry: JumpGeometry,
    /// Rates fitted.
    pub points: usize,
    /// Mean residence time τ (ps).
    pub tau_ps: f64,
    /// Half-width of τ's interval at `level` (ps).
    pub tau_err_ps: f64,
    /// Standard error of τ (ps).
    pub tau_standard_error_ps: f64,
    /// D = l²/(4τ) (m²/s).
    pub diffusion_m2_per_s: f64,
    /// Half-width of D's interval (m²/s).
    pub diffusion_err_m2_per_s: f64,
    /// Weighted χ².
    pub chi2: f64,
    /// Confidence level.
    pub level: f64,
    /// τ as the published script defines it (without 1/N): N τ (ps).
    pub published_tau_ps: f64,
}

/// Why a jump-model fit failed.
#[derive(Clone, Debug, PartialEq)]
pub enum JumpError {
    /// Fewer than two rates.
    TooFewRates(usize),
    /// A rate or its uncertainty is unusable.
    BadRate {
        /// 0-based index.
        index: usize,
        /// What is wrong.
        message: String,
    },
    /// Bad lattice geometry.
    BadGeometry(String),
    /// The rates give no positive 1/τ.
    NoPositiveRate(f64),
}

impl std::fmt::Display for JumpError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            JumpError::TooFewRates(n) => write!(
                f,
                "{n} usable rate(s): the Chudley–Elliott fit of τ needs at least 2 files (ΔK values)"
            ),
            JumpError::BadRate { index, message } => write!(f, "rate {}: {message}", index + 1),
            JumpError::BadGeometry(m) => write!(f, "{m}"),
            JumpError::NoPositiveRate(k) => write!(
                f,
                "the rates give 1/τ = {k} ps⁻¹: the jump model needs rates that grow with ΔK (1/τ > 0)"
            ),
        }
    }
}

impl std::error::Error for JumpError {}

/// Physical constant: 1 Å²/ps in m²/s.
const M2_PER_S_PER_A2_PER_PS: f64 = 1e-20 / 1e-12;

/// Fit τ of the Chudley–Elliott model to `rates` (see the module documentation).
pub fn fit_chudley_elliott(
    rates: &[RatePoint],
    geometry: JumpGeometry,
    level: f64,
) -> Result<ChudleyElliottFit, JumpError> {
    geometry.check()?;
    if rates.len() < 2 {
        return Err(JumpError::TooFewRates(rates.len()));
    }
    for (index, r) in rates.iter().enumerate() {
        let message = if !r.dk_per_angstrom.is_finite() {
            format!("ΔK = {}: must be finite", r.dk_per_angstrom)
        } else if !r.alpha_per_ps.is_finite() {
            format!("α = {}: must be finite", r.alpha_per_ps)
        } else if !(r.alpha_err_per_ps.is_finite() && r.alpha_err_per_ps > 0.0) {
            format!(
                "uncertainty of α = {}: must be finite and > 0",
                r.alpha_err_per_ps
            )
        } else {
            continue;
        };
        return Err(JumpError::BadRate { index, message });
    }
    let (mut sws2, mut swsa) = (0.0, 0.0);
    for r in rates {
        let w = 1.0 / (r.alpha_err_per_ps * r.alpha_err_per_ps);
        let s = 2.0 * geometry.structure(r.dk_per_angstrom);
        sws2 += w * s * s;
        swsa += w * s * r.alpha_per_ps;
    }
    let k = swsa / sws2;
    if !(k > 0.0 && k.is_finite()) {
        return Err(JumpError::NoPositiveRate(k));
    }
    let chi2: f64 = rates
        .iter()
        .map(|r| {
            let s = 2.0 * geometry.structure(r.dk_per_angstrom);
            ((r.alpha_per_ps - k * s) / r.alpha_err_per_ps).powi(2)
        })
        .sum();
    let dof = rates.len() - 1;
    let tau = 1.0 / k;
    let se = tau * tau * (chi2 / dof as f64 / sws2).sqrt();
    let half = t_quantile(0.5 + 0.5 * level, dof as f64) * se;
    let l = geometry.jump_length_angstrom;
    let d = l * l / (4.0 * tau) * M2_PER_S_PER_A2_PER_PS;
    Ok(ChudleyElliottFit {
        geometry,
        points: rates.len(),
        tau_ps: tau,
        tau_err_ps: half,
        tau_standard_error_ps: se,
        diffusion_m2_per_s: d,
        diffusion_err_m2_per_s: d * half / tau,
        chi2,
        level,
        published_tau_ps: geometry.lattice.jumps() as f64 * tau,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_rates_give_tau_back() {
        let g = JumpGeometry::default();
        let rates: Vec<RatePoint> = [0.3, 0.7, 1.1, 1.9, 2.5]
            .iter()
            .map(|&dk| RatePoint {
                dk_per_angstrom: -dk,
                alpha_per_ps: g.rate_per_ps(dk, 150.0),
                alpha_err_per_ps: 1e-3,
            })
            .collect();
        let f = fit_chudley_elliott(&rates, g, 0.68).unwrap();
        assert!((f.tau_ps - 150.0).abs() < 1e-9 && f.tau_err_ps < 1e-9);
        assert!((f.published_tau_ps - 900.0).abs() < 1e-8);
        // D = (2.72e-10)²/(4 · 150e-12).
        assert!((f.diffusion_m2_per_s - 2.72e-10f64.powi(2) / 600e-12).abs() < 1e-20);
        // Square lattice at θ = 0: S(ΔK) = ½[sin²(ΔK l/2)] (two jumps along ΔK, two across).
        let sq = JumpGeometry {
            lattice: Lattice::Square,
            jump_length_angstrom: 3.0,
            azimuth_deg: 0.0,
        };
        assert!((sq.structure(1.0) - 0.5 * 1.5f64.sin().powi(2)).abs() < 1e-15);
        assert!(matches!(
            fit_chudley_elliott(&rates[..1], g, 0.68),
            Err(JumpError::TooFewRates(1))
        ));
    }
}
