//! The Fisher information of the spin-rotator's count model, and the Cramér–Rao bounds it
//! sets on |P|, δ and the amplitude error (PHYSICS.md §4 and §7; docs/physics-notes.md §1).
//!
//! # Conventions
//!
//! * The sawtooth ramps the phase-coil current from `−a + offset` to `+a + offset` over one
//!   period; the lock-in phase `ψ = π (I − offset)/a` runs uniformly over `(−π, π)`, with
//!   `ψ = 0` at the ramp centre. Angles in radians.
//! * Over one period the counts are a Poisson process whose expected rate per unit ψ is
//!   proportional to
//!
//!   `λ(ψ) = b + C′ [1 + |P| cos((1 + x)(ψ + φ) − δ)]`
//!
//!   with `C′` the unpolarised signal rate, `b` the background rate (counted, so it carries
//!   Poisson noise, but no signal), `|P|` and `δ` the sample's polarisation and phase
//!   (referred to zero phase-coil current), `x = a/a0 − 1` the relative amplitude error
//!   (one period rotates the spin by `2π(1 + x)`), and `φ = π · offset/a` the nominal spin
//!   phase of the ramp centre. The offset is a current, so its spin phase scales with the
//!   rotation too: `(1 + x)(ψ + φ)`. `δc = δ − φ` is the spin phase at the ramp centre.
//! * The bounds are evaluated at the truth, where `x = 0` (the locked state).
//! * Parameters `θ = (C′, |P|, δ, x)`, in that order everywhere (Fisher matrix rows). `C′`
//!   enters relative to itself (the information on `ln C′`, i.e. at `C′ = 1`), and the
//!   background as `b/C′` ([`SawtoothMeasurement::background_rel`]). With the rotation known
//!   (Ω0 known) `x ≡ 0` is not estimated and the bounds use the leading 3×3 block.
//! * **Per expected signal count.** Every Fisher matrix and variance here is for one
//!   expected *signal* count, `N = C′ · time` (background counts not included in `N`):
//!   a measurement of `N` expected signal counts has Fisher information `N · fisher` and
//!   variances `value / N`.
//! * A measurement may mix periods of several centre phases `φ_j`, a fraction `weight_j` of
//!   the time (so of the signal counts) at each, all with the same θ. Periods are
//!   independent: their information adds, `F = Σ_j weight_j F(φ_j)`, and lock-in statistics
//!   are formed per period (a controller knows which offset each period had).
//!
//! # Information
//!
//! * [`Information::Counts`]: all the information in the Poisson counts,
//!   `F = ∫ ∇λ ∇λᵀ / λ dψ/2π` (the Fisher information of a Poisson process).
//! * [`Information::Harmonics`]`(n)`: the information in the lock-in statistics of each
//!   period only, its mean and the cos/sin Fourier coefficients of harmonics `1 … n`,
//!   `s = ∫ λ B dψ/2π` with `B = (1, 2 cos ψ, 2 sin ψ, …, 2 cos nψ, 2 sin nψ)`, in the
//!   Gaussian approximation: `D = ∂E[s]/∂θ = ∫ B ∇λᵀ dψ/2π`, the Poisson covariance
//!   `Σ = ∫ B Bᵀ λ dψ/2π`, `F = Dᵀ Σ⁻¹ D`. It is what a controller with lock-ins at
//!   `1f … nf` (and a mean) can at best extract; it grows with `n` towards `Counts` and never
//!   exceeds it (`F` is the λ-weighted projection of `∇λ/λ` on the span of `B`).
//!
//! # Numerics
//!
//! The integrals are midpoint sums over [`QUADRATURE_POINTS`] phases. The integrands of the
//! amplitude error contain `ψ` itself (not periodic), so the error falls as `1/M²`: below
//! 2e-7 relative in every variance for `|P| ≤ 0.9`, below 1e-6 for `|P| ≤ 0.99` (test
//! `quadrature_is_converged`); it grows as `|P| → 1`, where the rate's zero sharpens. δ and
//! `x` are inverted in the scaled form `(|P| δ, |P| x)`, whose information stays finite at
//! `|P| = 0`, so the bounds are continuous there: at `|P| = 0` exactly δ and `x` are not
//! identifiable, their variances are `+∞` (and [`information_lock_time_s`] is `+∞`), while
//! `var(|P|)` is the limit `|P| → 0` (2 per signal count with the rotation known, no
//! background: PHYSICS.md §7).
//!
//! Independent reference: `tools/sawtooth_bounds_reference.py` (numpy, complex-step
//! gradients, Gauss–Legendre quadrature) wrote
//! `tests/data/sawtooth_bounds_reference.json`, which the tests compare with.
//!
//! # Example
//!
//! ```
//! use echolock_analysis::sawtooth_bounds::{SawtoothMeasurement, information_lock_time_s};
//!
//! // All the counts, Ω0 unknown, no offset: the paper's sample.
//! let m = SawtoothMeasurement::new(0.358, 0.4);
//! let b = m.bounds()?;
//! assert!((b.polarisation_var - 2.221).abs() < 1e-3); // N·var(|P|)
//! assert!((b.amplitude_error_var.unwrap() - 12.17).abs() < 1e-2); // N·var(x)
//! // σ(x) ≤ 0.0033 at 3.6e5 signal counts per second takes 3.1 s of counts.
//! let t_s = information_lock_time_s(&m, 3.6e5, 0.0033)?;
//! assert!((t_s - 3.105).abs() < 1e-3);
//! # Ok::<(), echolock_analysis::sawtooth_bounds::BoundsError>(())
//! ```

use core::f64::consts::PI;
use nalgebra::DMatrix;

/// Midpoint quadrature points per period (see the module's *Numerics*).
pub const QUADRATURE_POINTS: usize = 16384;

/// Largest lock-in harmonic [`Information::Harmonics`] accepts.
pub const MAX_HARMONIC: u32 = 64;

/// Which information about θ a bound uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Information {
    /// All the information in the Poisson counts.
    Counts,
    /// The lock-in statistics of each period only: its mean and the cos/sin coefficients of
    /// harmonics `1 … n_max` (`1 ≤ n_max ≤ 64`; `n_max ≥ 2` when the rotation is unknown,
    /// since 3 statistics cannot determine 4 parameters), Gaussian approximation.
    Harmonics(u32),
}

/// One kind of period in a measurement: its ramp-centre spin phase and its share.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CentrePhase {
    /// Nominal spin phase φ of the ramp centre (rad), `π · offset/a`; 0 without an offset.
    pub phase_rad: f64,
    /// Fraction of the measurement's time (so of its signal counts) spent at this phase,
    /// `≥ 0`; the weights of a measurement sum to 1.
    pub weight: f64,
}

/// A sawtooth measurement of `(C′, |P|, δ[, x])` from counts (module conventions).
#[derive(Clone, Debug, PartialEq)]
pub struct SawtoothMeasurement {
    /// The sample's |P|, in `[0, 1)`.
    pub polarisation: f64,
    /// The sample's phase δ (rad), referred to zero phase-coil current.
    pub phase_rad: f64,
    /// The periods' ramp-centre phases and their weights (summing to 1 within 1e-9).
    pub centre_phases: Vec<CentrePhase>,
    /// Background rate relative to the unpolarised signal rate, `b/C′ ≥ 0`.
    pub background_rel: f64,
    /// Ω0 known: the rotation per period is exactly 2π and `x` is not estimated. `false` for
    /// the spin-rotator, which finds a0 from the counts it measures |P| with.
    pub rotation_known: bool,
    /// Which information the bound uses.
    pub information: Information,
}

/// Cramér–Rao bounds of a [`SawtoothMeasurement`], **per expected signal count**: for `N`
/// expected signal counts divide each variance by `N`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SawtoothBounds {
    /// Fisher information of `θ = (C′, |P|, δ, x)` per expected signal count, `C′` relative
    /// (module conventions); all four rows even when the rotation is known (the bounds then
    /// use the leading 3×3 block).
    pub fisher: [[f64; 4]; 4],
    /// `N · var(C′)/C′²`.
    pub signal_rel_var: f64,
    /// `N · var(|P|)`.
    pub polarisation_var: f64,
    /// `N · var(δ)` (rad²); `+∞` at `|P| = 0`.
    pub phase_var_rad2: f64,
    /// `N · var(x)`, `None` when the rotation is known; `Some(+∞)` at `|P| = 0`.
    pub amplitude_error_var: Option<f64>,
}

/// An input outside the model's domain, or an information matrix that cannot be inverted.
#[derive(Clone, Debug, PartialEq)]
pub enum BoundsError {
    /// `field` = `value`: must be `allowed`.
    Invalid {
        /// The input, as named in [`SawtoothMeasurement`] or the function's arguments.
        field: String,
        /// Its value.
        value: String,
        /// What is allowed.
        allowed: &'static str,
    },
    /// The Fisher information is numerically singular (not expected for valid input).
    Singular,
}

impl core::fmt::Display for BoundsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            BoundsError::Invalid {
                field,
                value,
                allowed,
            } => write!(f, "`{field}` = {value}: {allowed}"),
            BoundsError::Singular => write!(
                f,
                "the Fisher information of the sawtooth measurement is singular: the counts do \
                 not determine the parameters"
            ),
        }
    }
}

impl std::error::Error for BoundsError {}

fn invalid(field: impl Into<String>, value: impl ToString, allowed: &'static str) -> BoundsError {
    BoundsError::Invalid {
        field: field.into(),
        value: value.to_string(),
        allowed,
    }
}

impl SawtoothMeasurement {
    /// All the counts of periods centred at zero current (`φ = 0`), no background, rotation
    /// unknown (the spin-rotator's case); change fields for anything else.
    pub fn new(polarisation: f64, phase_rad: f64) -> Self {
        SawtoothMeasurement {
            polarisation,
            phase_rad,
            centre_phases: vec![CentrePhase {
                phase_rad: 0.0,
                weight: 1.0,
            }],
            background_rel: 0.0,
            rotation_known: false,
            information: Information::Counts,
        }
    }

    /// The Cramér–Rao bounds per expected signal count (module conventions). Errors name the
    /// field that is out of its domain; never panics.
    pub fn bounds(&self) -> Result<SawtoothBounds, BoundsError> {
        self.bounds_with(QUADRATURE_POINTS)
    }

    fn validate(&self) -> Result<(), BoundsError> {
        let p = self.polarisation;
        if !(0.0..1.0).contains(&p) {
            return Err(invalid(
                "polarisation",
                p,
                "must be in [0, 1) (|P| = 1 makes the count rate vanish)",
            ));
        }
        if !self.phase_rad.is_finite() {
            return Err(invalid("phase_rad", self.phase_rad, "must be finite (rad)"));
        }
        if !(self.background_rel >= 0.0 && self.background_rel.is_finite()) {
            return Err(invalid(
                "background_rel",
                self.background_rel,
                "must be finite and ≥ 0 (background rate / C′)",
            ));
        }
        if self.centre_phases.is_empty() {
            return Err(invalid(
                "centre_phases",
                "[] (empty)",
                "must hold at least one centre phase (φ = 0 without an offset)",
            ));
        }
        let mut sum = 0.0;
        for (j, c) in self.centre_phases.iter().enumerate() {
            if !c.phase_rad.is_finite() {
                return Err(invalid(
                    format!("centre_phases[{j}].phase_rad"),
                    c.phase_rad,
                    "must be finite (rad)",
                ));
            }
            if !(c.weight >= 0.0 && c.weight.is_finite()) {
                return Err(invalid(
                    format!("centre_phases[{j}].weight"),
                    c.weight,
                    "must be finite and ≥ 0 (a fraction of the time)",
                ));
            }
            sum += c.weight;
        }
        if !((sum - 1.0).abs() <= 1e-9) {
            return Err(invalid(
                "centre_phases[..].weight (sum)",
                sum,
                "the weights must sum to 1 within 1e-9 (fractions of the time)",
            ));
        }
        if let Information::Harmonics(n) = self.information {
            if n == 0 || n > MAX_HARMONIC {
                return Err(invalid(
                    "information",
                    format!("Harmonics({n})"),
                    "must be Counts or Harmonics(n) with 1 ≤ n ≤ 64",
                ));
            }
            if n == 1 && !self.rotation_known {
                return Err(invalid(
                    "information",
                    "Harmonics(1) with rotation_known = false",
                    "the mean and 1f (3 statistics) cannot determine (C′, |P|, δ, x): use \
                     Harmonics(n ≥ 2) or rotation_known = true",
                ));
            }
        }
        Ok(())
    }

    fn bounds_with(&self, points: usize) -> Result<SawtoothBounds, BoundsError> {
        self.validate()?;
        let p = self.polarisation;
        let scaled = self.scaled_fisher(points)?;
        let dim = if self.rotation_known { 3 } else { 4 };
        let inv = invert_spd(&scaled, dim).ok_or(BoundsError::Singular)?;
        // Back from (C′, |P|, |P|δ, |P|x) to (C′, |P|, δ, x): ∂λ/∂δ = |P| ∂λ/∂(|P|δ).
        let s = [1.0, 1.0, p, p];
        let mut fisher = [[0.0; 4]; 4];
        for (j, row) in fisher.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = scaled[j][k] * s[j] * s[k];
            }
        }
        Ok(SawtoothBounds {
            fisher,
            signal_rel_var: inv[0][0],
            polarisation_var: inv[1][1],
            phase_var_rad2: inv[2][2] / (p * p),
            amplitude_error_var: (!self.rotation_known).then(|| inv[3][3] / (p * p)),
        })
    }

    /// The information per expected signal count of `(C′, |P|, |P|δ, |P|x)`, all periods.
    fn scaled_fisher(&self, points: usize) -> Result<[[f64; 4]; 4], BoundsError> {
        let mut f = [[0.0; 4]; 4];
        for c in &self.centre_phases {
            if c.weight == 0.0 {
                continue;
            }
            let fj = match self.information {
                Information::Counts => self.counts_fisher(c.phase_rad, points),
                Information::Harmonics(n) => self.harmonics_fisher(c.phase_rad, n, points)?,
            };
            for j in 0..4 {
                for k in 0..4 {
                    f[j][k] += c.weight * fj[j][k];
                }
            }
        }
        Ok(f)
    }

    /// Rate and scaled gradient `∂λ/∂(C′, |P|, |P|δ, |P|x)` at lock-in phase `psi`, for
    /// periods centred at `centre_rad`, at the truth (`C′ = 1`, `x = 0`).
    fn rate_and_gradient(&self, psi: f64, centre_rad: f64) -> (f64, [f64; 4]) {
        let p = self.polarisation;
        let spin = psi + centre_rad;
        let (s, c) = (spin - self.phase_rad).sin_cos();
        let signal = 1.0 + p * c;
        (self.background_rel + signal, [signal, c, s, -spin * s])
    }

    /// `∫ g gᵀ/λ dψ/2π` for one centre phase.
    fn counts_fisher(&self, centre_rad: f64, points: usize) -> [[f64; 4]; 4] {
        let mut f = [[0.0; 4]; 4];
        for m in 0..points {
            let (lam, g) = self.rate_and_gradient(midpoint(m, points), centre_rad);
            for j in 0..4 {
                for k in 0..=j {
                    f[j][k] += g[j] * g[k] / lam;
                }
            }
        }
        symmetrised(f, points)
    }

    /// `Dᵀ Σ⁻¹ D` for one centre phase and harmonics `0 … n`.
    fn harmonics_fisher(
        &self,
        centre_rad: f64,
        n: u32,
        points: usize,
    ) -> Result<[[f64; 4]; 4], BoundsError> {
        let (d, sigma) = self.harmonic_statistics(centre_rad, n, points);
        let chol = sigma.cholesky().ok_or(BoundsError::Singular)?;
        let f = d.transpose() * chol.solve(&d);
        let mut out = [[0.0; 4]; 4];
        for (j, row) in out.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = 0.5 * (f[(j, k)] + f[(k, j)]);
            }
        }
        Ok(out)
    }

    /// For one centre phase and harmonics `0 … n`: `D = ⟨B gᵀ⟩` (`(2n + 1) × 4`, scaled
    /// gradient) and `Σ = ⟨B Bᵀ λ⟩`. Σ from the Fourier coefficients of λ
    /// (`2 cos jψ · 2 cos kψ = 2 cos (j−k)ψ + 2 cos (j+k)ψ`, …): the same midpoint sums as
    /// `Σ_m λ B Bᵀ`, in `O(nM)` instead of `O(n²M)`.
    fn harmonic_statistics(
        &self,
        centre_rad: f64,
        n: u32,
        points: usize,
    ) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = n as usize;
        let dim = 2 * n + 1;
        // ⟨λ cos kψ⟩, ⟨λ sin kψ⟩ for k = 0 … 2n; D row a = ⟨B_a g⟩.
        let (mut lc, mut ls) = (vec![0.0; 2 * n + 1], vec![0.0; 2 * n + 1]);
        // D row-major, row a at 4a.
        let mut dr = vec![0.0; 4 * dim];
        for m in 0..points {
            let psi = midpoint(m, points);
            let (lam, g) = self.rate_and_gradient(psi, centre_rad);
            lc[0] += lam;
            for q in 0..4 {
                dr[q] += g[q];
            }
            // cos kψ, sin kψ by rotation (error ≈ k ε, negligible for k ≤ 128).
            let (s1, c1) = psi.sin_cos();
            let (mut c, mut s) = (1.0, 0.0);
            for k in 1..=2 * n {
                (c, s) = (c * c1 - s * s1, s * c1 + c * s1);
                lc[k] += lam * c;
                ls[k] += lam * s;
                if k <= n {
                    let at = 4 * (2 * k - 1);
                    for q in 0..4 {
                        dr[at + q] += 2.0 * c * g[q];
                        dr[at + 4 + q] += 2.0 * s * g[q];
                    }
                }
            }
        }
        let scale = 1.0 / points as f64;
        let d = DMatrix::from_fn(dim, 4, |a, q| dr[4 * a + q] * scale);
        let l = |k: usize| lc[k] * scale;
        // The sine of a negative harmonic is minus that of the positive one.
        let s = |k: isize| k.signum() as f64 * ls[k.unsigned_abs()] * scale;
        let sigma = DMatrix::from_fn(dim, dim, |a, b| {
            let (ka, cos_a) = basis_harmonic(a);
            let (kb, cos_b) = basis_harmonic(b);
            let (j, k) = (ka as isize, kb as isize);
            match (ka, kb, cos_a, cos_b) {
                (0, 0, _, _) => l(0),
                (0, _, _, true) => 2.0 * l(kb),
                (0, _, _, false) => 2.0 * s(k),
                (_, 0, true, _) => 2.0 * l(ka),
                (_, 0, false, _) => 2.0 * s(j),
                (_, _, true, true) => 2.0 * (l(ka.abs_diff(kb)) + l(ka + kb)),
                (_, _, false, false) => 2.0 * (l(ka.abs_diff(kb)) - l(ka + kb)),
                // 2 cos jψ · 2 sin kψ = 2 sin (k + j)ψ + 2 sin (k − j)ψ.
                (_, _, true, false) => 2.0 * (s(k + j) + s(k - j)),
                (_, _, false, true) => 2.0 * (s(j + k) + s(j - k)),
            }
        });
        (d, sigma)
    }
}

/// The time (s) an efficient estimator needs for `σ(x) ≤ target_rel` (the controller uses
/// 0.0033: a 1 % band at 3σ) from counts of `signal_count_rate_per_s` expected signal counts
/// per second (`C′`, background excluded): `T = N·var(x) / (rate · target²)`, with `N·var(x)`
/// the [`SawtoothBounds::amplitude_error_var`] of `m`, whose rotation must be unknown. `+∞`
/// at `|P| = 0`, where the counts hold no information on `x`.
pub fn information_lock_time_s(
    m: &SawtoothMeasurement,
    signal_count_rate_per_s: f64,
    target_rel: f64,
) -> Result<f64, BoundsError> {
    if m.rotation_known {
        return Err(invalid(
            "rotation_known",
            true,
            "must be false: the lock time is that of estimating x, which a known rotation \
             does not estimate",
        ));
    }
    if !(signal_count_rate_per_s > 0.0 && signal_count_rate_per_s.is_finite()) {
        return Err(invalid(
            "signal_count_rate_per_s",
            signal_count_rate_per_s,
            "must be finite and > 0 (expected signal counts per second)",
        ));
    }
    if !(target_rel > 0.0 && target_rel.is_finite()) {
        return Err(invalid(
            "target_rel",
            target_rel,
            "must be finite and > 0 (standard deviation of x = a/a0 − 1)",
        ));
    }
    let var_x = m
        .bounds()?
        .amplitude_error_var
        .ok_or(BoundsError::Singular)?;
    Ok(var_x / (signal_count_rate_per_s * target_rel * target_rel))
}

/// Midpoint `m` of `points` on `(−π, π)`.
fn midpoint(m: usize, points: usize) -> f64 {
    PI * (2.0 * (m as f64 + 0.5) / points as f64 - 1.0)
}

/// Harmonic of basis function `a` of `(1, 2 cos ψ, 2 sin ψ, 2 cos 2ψ, …)`, and whether it
/// is a cosine.
fn basis_harmonic(a: usize) -> (usize, bool) {
    if a == 0 {
        (0, true)
    } else {
        (a.div_ceil(2), a % 2 == 1)
    }
}

/// The lower triangle `f` mirrored, divided by `points`.
fn symmetrised(f: [[f64; 4]; 4], points: usize) -> [[f64; 4]; 4] {
    let mut out = [[0.0; 4]; 4];
    for j in 0..4 {
        for k in 0..4 {
            out[j][k] = f[j.max(k)][j.min(k)] / points as f64;
        }
    }
    out
}

/// Inverse of the leading `dim × dim` block of a symmetric positive definite `f`, by
/// Cholesky after scaling to unit diagonal (the parameters' scales differ); `None` if it is
/// not numerically positive definite.
fn invert_spd(f: &[[f64; 4]; 4], dim: usize) -> Option<[[f64; 4]; 4]> {
    let mut d = [0.0; 4];
    for k in 0..dim {
        if !(f[k][k] > 0.0 && f[k][k].is_finite()) {
            return None;
        }
        d[k] = f[k][k].sqrt();
    }
    let scaled = DMatrix::from_fn(dim, dim, |j, k| f[j][k] / (d[j] * d[k]));
    let inv = scaled.cholesky()?.inverse();
    let mut out = [[0.0; 4]; 4];
    for j in 0..dim {
        for k in 0..dim {
            out[j][k] = inv[(j, k)] / (d[j] * d[k]);
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cramer_rao::poisson_even;
    use nalgebra::SymmetricEigen;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Poisson};
    use rand_xoshiro::Xoshiro256PlusPlus;

    /// `(φ_j, weight_j)` of a test case.
    type Centres = &'static [(f64, f64)];

    fn measurement(
        p: f64,
        d: f64,
        centres: &[(f64, f64)],
        background_rel: f64,
        rotation_known: bool,
        information: Information,
    ) -> SawtoothMeasurement {
        SawtoothMeasurement {
            polarisation: p,
            phase_rad: d,
            centre_phases: centres
                .iter()
                .map(|&(phase_rad, weight)| CentrePhase { phase_rad, weight })
                .collect(),
            background_rel,
            rotation_known,
            information,
        }
    }

    fn rel(a: f64, b: f64) -> f64 {
        (a / b - 1.0).abs()
    }

    /// `a` against `b`, each element relative to `√(a_jj a_kk)` (the parameters' scales
    /// differ by orders of magnitude).
    fn assert_close(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4], tol: f64, what: &str) {
        for j in 0..4 {
            for k in 0..4 {
                let scale = (a[j][j] * a[k][k]).sqrt();
                assert!(
                    (a[j][k] - b[j][k]).abs() <= tol * scale,
                    "{what} [{j}][{k}]: {} vs {}",
                    a[j][k],
                    b[j][k]
                );
            }
        }
    }

    /// The model's rate at any θ = (C′, |P|, δ, x), written out again from the module's
    /// conventions.
    fn rate(t: &[f64; 4], psi: f64, centre_rad: f64, background_rel: f64) -> f64 {
        background_rel + t[0] * (1.0 + t[1] * ((1.0 + t[3]) * (psi + centre_rad) - t[2]).cos())
    }

    /// `−∂²/∂θ² E[ℓ]` by central differences of a function of θ.
    fn hessian(f: &dyn Fn(&[f64; 4]) -> f64, t0: [f64; 4], h: f64) -> [[f64; 4]; 4] {
        let mut out = [[0.0; 4]; 4];
        for j in 0..4 {
            for k in 0..4 {
                let at = |sj: f64, sk: f64| {
                    let mut t = t0;
                    t[j] += sj * h;
                    t[k] += sk * h;
                    f(&t)
                };
                out[j][k] = -(at(1.0, 1.0) - at(1.0, -1.0) - at(-1.0, 1.0) + at(-1.0, -1.0))
                    / (4.0 * h * h);
            }
        }
        out
    }

    #[test]
    fn counts_with_the_rotation_known_are_the_closed_form_of_physics_section_7() {
        for p in [0.01, 0.1, 0.3582, 0.6, 0.9] {
            for d in [0.0, 0.4, 2.5, -1.2] {
                // With Ω0 known an offset only moves the phase origin: same bounds.
                for centre in [0.0, 0.7] {
                    let m = measurement(p, d, &[(centre, 1.0)], 0.0, true, Information::Counts);
                    let b = m.bounds().unwrap();
                    let [vp, vd] = poisson_even(1.0, p);
                    assert!(rel(b.polarisation_var, vp) < 1e-6, "{p} {d}: {b:?}");
                    assert!(rel(b.phase_var_rad2, vd) < 1e-6, "{p} {d}: {b:?}");
                    assert!(rel(b.signal_rel_var, 1.0) < 1e-6);
                    assert_eq!(b.amplitude_error_var, None);
                }
            }
        }
    }

    /// The Fisher matrix as −∂² of the expected Poisson log-likelihood per signal count,
    /// `Σ_j w_j ⟨λ0 ln λ(θ) − λ(θ)⟩`, over 4000 phases of its own, by central finite
    /// differences (no analytic gradient).
    #[test]
    fn fisher_matches_brute_force_of_the_poisson_likelihood() {
        let cases: [(f64, f64, Centres, f64); 4] = [
            (0.3582, 0.4, &[(0.0, 1.0)], 0.0),
            (0.3582, 0.4, &[(0.9, 1.0)], 0.0),
            (0.2, -2.0, &[(0.6, 0.3), (-1.1, 0.7)], 0.0),
            (0.6, 1.3, &[(-0.4, 1.0)], 0.35),
        ];
        let samples = 4000;
        for (p, d, centres, b) in cases {
            let m = measurement(p, d, centres, b, false, Information::Counts);
            let t0 = [1.0, p, d, 0.0];
            let ell = |t: &[f64; 4]| {
                centres
                    .iter()
                    .map(|&(phi, w)| {
                        w * (0..samples)
                            .map(|k| {
                                let psi = midpoint(k, samples);
                                let (l0, l) = (rate(&t0, psi, phi, b), rate(t, psi, phi, b));
                                l0 * l.ln() - l
                            })
                            .sum::<f64>()
                            / samples as f64
                    })
                    .sum::<f64>()
            };
            let brute = hessian(&ell, t0, 1e-4);
            let bounds = m.bounds().unwrap();
            assert_close(
                &bounds.fisher,
                &brute,
                2e-6,
                &format!("{p} {d} {centres:?} {b}"),
            );
            let inv = invert_spd(&brute, 4).unwrap();
            assert!(rel(bounds.polarisation_var, inv[1][1]) < 1e-5);
            assert!(rel(bounds.phase_var_rad2, inv[2][2]) < 1e-5);
            assert!(rel(bounds.amplitude_error_var.unwrap(), inv[3][3]) < 1e-5);
        }
    }

    /// The lock-in statistics' Σ and D against the obvious sums: Σ = ⟨λ B Bᵀ⟩ over 4000
    /// phases (not through λ's Fourier coefficients), D by central differences of
    /// E[s](θ) = ⟨λ(θ) B⟩ (no analytic gradient); then F = Σ_j w_j Dᵀ Σ⁻¹ D.
    #[test]
    fn harmonic_information_is_the_sandwich_of_finite_differences() {
        let cases: [(f64, f64, Centres, f64, u32); 4] = [
            (0.3582, 0.4, &[(0.0, 1.0)], 0.0, 2),
            (0.3582, 0.4, &[(0.7, 1.0)], 0.1, 4),
            (0.12, 1.9, &[(PI / 4.0, 0.5), (-PI / 4.0, 0.5)], 0.0, 4),
            (0.6, -2.7, &[(1.2, 0.4), (-0.5, 0.6)], 0.3, 8),
        ];
        let samples = 4000;
        let h = 1e-5;
        for (p, d, centres, b, n) in cases {
            let m = measurement(p, d, centres, b, false, Information::Harmonics(n));
            let dim = 2 * n as usize + 1;
            let basis = |psi: f64| {
                let mut v = vec![1.0];
                for k in 1..=n {
                    v.push(2.0 * (k as f64 * psi).cos());
                    v.push(2.0 * (k as f64 * psi).sin());
                }
                v
            };
            let t0 = [1.0, p, d, 0.0];
            let mut f = [[0.0; 4]; 4];
            for &(phi, w) in centres {
                let mean = |t: &[f64; 4]| {
                    let mut s = vec![0.0; dim];
                    for k in 0..samples {
                        let psi = midpoint(k, samples);
                        let l = rate(t, psi, phi, b);
                        for (sa, ba) in s.iter_mut().zip(basis(psi)) {
                            *sa += l * ba / samples as f64;
                        }
                    }
                    s
                };
                let dfd = DMatrix::from_fn(dim, 4, |a, q| {
                    let (mut tp, mut tm) = (t0, t0);
                    tp[q] += h;
                    tm[q] -= h;
                    (mean(&tp)[a] - mean(&tm)[a]) / (2.0 * h)
                });
                let mut sigma = DMatrix::<f64>::zeros(dim, dim);
                for k in 0..samples {
                    let psi = midpoint(k, samples);
                    let bv = nalgebra::DVector::from_vec(basis(psi));
                    sigma += &bv * bv.transpose() * (rate(&t0, psi, phi, b) / samples as f64);
                }
                let (_, module_sigma) = m.harmonic_statistics(phi, n, QUADRATURE_POINTS);
                assert!((&module_sigma - &sigma).amax() < 1e-12, "Σ {p} {d} {phi}");
                let fj = dfd.transpose() * sigma.cholesky().unwrap().solve(&dfd);
                for j in 0..4 {
                    for q in 0..4 {
                        f[j][q] += w * fj[(j, q)];
                    }
                }
            }
            let bounds = m.bounds().unwrap();
            assert_close(
                &bounds.fisher,
                &f,
                2e-6,
                &format!("{p} {d} {centres:?} {b} {n}"),
            );
        }
    }

    /// Monte Carlo of the lock-in statistics: Poisson counts in 64 bins per period (fixed
    /// seed), `s = Σ_bins k B(ψ)/N_period`. Their mean is E[s], their covariance Σ/N_period,
    /// and the information of the empirical covariance with finite-difference D is the
    /// module's, within the Monte Carlo's spread.
    #[test]
    fn harmonic_statistics_match_monte_carlo() {
        let (p, d, phi, b, n) = (0.3582, 0.4, 0.3, 0.2, 3u32);
        let m = measurement(p, d, &[(phi, 1.0)], b, false, Information::Harmonics(n));
        let dim = 2 * n as usize + 1;
        let (bins, periods, per_period) = (64usize, 20_000usize, 400.0);
        let basis = |psi: f64| {
            let mut v = vec![1.0];
            for k in 1..=n {
                v.push(2.0 * (k as f64 * psi).cos());
                v.push(2.0 * (k as f64 * psi).sin());
            }
            v
        };
        let t0 = [1.0, p, d, 0.0];
        let dists: Vec<Poisson<f64>> = (0..bins)
            .map(|k| {
                Poisson::new(per_period * rate(&t0, midpoint(k, bins), phi, b) / bins as f64)
                    .unwrap()
            })
            .collect();
        let bvs: Vec<Vec<f64>> = (0..bins).map(|k| basis(midpoint(k, bins))).collect();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(14);
        let mut sum = vec![0.0; dim];
        let mut outer = DMatrix::<f64>::zeros(dim, dim);
        for _ in 0..periods {
            let mut s = vec![0.0; dim];
            for (dist, bv) in dists.iter().zip(&bvs) {
                let k = dist.sample(&mut rng);
                for (sa, ba) in s.iter_mut().zip(bv) {
                    *sa += k * ba / per_period;
                }
            }
            for a in 0..dim {
                sum[a] += s[a];
                for c in 0..dim {
                    outer[(a, c)] += s[a] * s[c];
                }
            }
        }
        let np = periods as f64;
        let mean: Vec<f64> = sum.iter().map(|x| x / np).collect();
        let cov = DMatrix::from_fn(dim, dim, |a, c| {
            (outer[(a, c)] - np * mean[a] * mean[c]) / (np - 1.0)
        });
        let (dmod, sigma) = m.harmonic_statistics(phi, n, QUADRATURE_POINTS);
        let sigma = sigma / per_period;
        // E[s] = ⟨λ B⟩, exact on 64 bins for a trig polynomial of degree ≤ 4.
        for a in 0..dim {
            let expect: f64 = (0..bins)
                .map(|k| rate(&t0, midpoint(k, bins), phi, b) * bvs[k][a] / bins as f64)
                .sum();
            let sd = (sigma[(a, a)] / np).sqrt();
            assert!(
                (mean[a] - expect).abs() < 5.0 * sd,
                "mean {a}: {} vs {expect}",
                mean[a]
            );
            for c in 0..dim {
                let sd =
                    ((sigma[(a, a)] * sigma[(c, c)] + sigma[(a, c)].powi(2)) / (np - 1.0)).sqrt();
                assert!(
                    (cov[(a, c)] - sigma[(a, c)]).abs() < 5.0 * sd,
                    "cov [{a}][{c}]: {} vs Σ {}",
                    cov[(a, c)],
                    sigma[(a, c)]
                );
            }
        }
        // Information from the empirical covariance, per signal count, against the module.
        let f_mc = dmod.transpose() * (cov * per_period).cholesky().unwrap().solve(&dmod);
        let mut f = [[0.0; 4]; 4];
        for j in 0..4 {
            for k in 0..4 {
                f[j][k] = f_mc[(j, k)];
            }
        }
        let inv = invert_spd(&f, 4).unwrap();
        let bounds = m.bounds().unwrap();
        let scaled_var = |v: f64, k: usize| if k >= 2 { v / (p * p) } else { v };
        for (k, v) in [
            (1, bounds.polarisation_var),
            (2, bounds.phase_var_rad2),
            (3, bounds.amplitude_error_var.unwrap()),
        ] {
            let mc = scaled_var(inv[k][k], k);
            assert!(rel(mc, v) < 0.05, "{k}: Monte Carlo {mc} vs {v}");
        }
    }

    /// Fisher matrices scaled to the unit diagonal of `big`: smallest eigenvalue of
    /// `big − small` (≥ 0 when `big` holds at least the information of `small`).
    fn smallest_gain(big: &[[f64; 4]; 4], small: &[[f64; 4]; 4]) -> f64 {
        let d = DMatrix::from_fn(4, 4, |j, k| {
            (big[j][k] - small[j][k]) / (big[j][j] * big[k][k]).sqrt()
        });
        SymmetricEigen::new(d).eigenvalues.min()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// Harmonics(n) information grows with n (in the matrix sense) and stays below
        /// Counts; so do the variances, the other way.
        #[test]
        fn harmonic_information_grows_with_n_and_stays_below_counts(
            p in 0.01f64..0.9,
            d in -PI..PI,
            phi in -PI..PI,
            b in 0.0f64..1.0,
        ) {
            let at = |information| {
                measurement(p, d, &[(phi, 1.0)], b, false, information).bounds().unwrap()
            };
            let counts = at(Information::Counts);
            let mut last = at(Information::Harmonics(2));
            for n in [3, 4, 6, 10] {
                let next = at(Information::Harmonics(n));
                prop_assert!(smallest_gain(&next.fisher, &last.fisher) > -1e-9, "{n}");
                prop_assert!(next.polarisation_var <= last.polarisation_var * (1.0 + 1e-9));
                prop_assert!(next.phase_var_rad2 <= last.phase_var_rad2 * (1.0 + 1e-9));
                prop_assert!(
                    next.amplitude_error_var.unwrap()
                        <= last.amplitude_error_var.unwrap() * (1.0 + 1e-9)
                );
                last = next;
            }
            prop_assert!(smallest_gain(&counts.fisher, &last.fisher) > -1e-9);
            prop_assert!(counts.amplitude_error_var.unwrap()
                <= last.amplitude_error_var.unwrap() * (1.0 + 1e-9));
            prop_assert!(counts.polarisation_var <= last.polarisation_var * (1.0 + 1e-9));
        }

    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        /// Any input gives bounds or an error, never a panic, and bounds are never NaN.
        #[test]
        fn any_input_gives_bounds_or_an_error(
            p in prop_oneof![4 => 0.0f64..1.0, 1 => Just(0.0), 1 => Just(1.0),
                1 => Just(f64::NAN), 1 => -0.5f64..1.5],
            d in prop_oneof![4 => -10.0f64..10.0, 1 => Just(f64::INFINITY)],
            phi in prop_oneof![4 => -10.0f64..10.0, 1 => Just(f64::NAN)],
            w in prop_oneof![4 => 0.0f64..1.0, 1 => Just(1.0), 1 => Just(-1.0)],
            b in prop_oneof![4 => 0.0f64..10.0, 1 => Just(-1.0), 1 => Just(f64::INFINITY)],
            n in prop_oneof![4 => 1u32..6, 1 => Just(0u32), 1 => Just(65u32), 1 => any::<u32>()],
            counts in any::<bool>(),
            known in any::<bool>(),
        ) {
            let info = if counts { Information::Counts } else { Information::Harmonics(n) };
            let m = measurement(p, d, &[(phi, w), (0.3, 1.0 - w)], b, known, info);
            if let Ok(r) = m.bounds() {
                prop_assert!(r.polarisation_var > 0.0 && r.polarisation_var.is_finite());
                prop_assert!(r.signal_rel_var > 0.0 && r.signal_rel_var.is_finite());
                prop_assert!(r.phase_var_rad2 > 0.0);
                prop_assert!(r.amplitude_error_var.is_none_or(|v| v > 0.0));
            }
            match information_lock_time_s(&m, 3.6e5, 0.0033) {
                Ok(t) => prop_assert!(t > 0.0),
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
        }
    }

    /// Every variance moves by less than 1e-6 relative when the quadrature points double
    /// (the error of `M` points is 4/3 of that change for a `1/M²` error).
    #[test]
    fn quadrature_is_converged() {
        let mut worst: f64 = 0.0;
        for p in [0.001, 0.358, 0.9, 0.99] {
            for d in [0.0, 0.84, 3.0] {
                for centre in [0.0, 2.5] {
                    for info in [Information::Counts, Information::Harmonics(4)] {
                        let m = measurement(p, d, &[(centre, 1.0)], 0.0, false, info);
                        let a = m.bounds_with(QUADRATURE_POINTS).unwrap();
                        let b = m.bounds_with(2 * QUADRATURE_POINTS).unwrap();
                        for (x, y) in [
                            (a.signal_rel_var, b.signal_rel_var),
                            (a.polarisation_var, b.polarisation_var),
                            (a.phase_var_rad2, b.phase_var_rad2),
                            (
                                a.amplitude_error_var.unwrap(),
                                b.amplitude_error_var.unwrap(),
                            ),
                        ] {
                            worst = worst.max(4.0 / 3.0 * rel(x, y));
                        }
                    }
                }
            }
        }
        assert!(worst < 1e-6, "{worst:e}");
    }

    /// The Python reference (`tools/sawtooth_bounds_reference.py`: complex-step gradients,
    /// Gauss–Legendre quadrature, numpy linear algebra), committed as JSON.
    #[test]
    fn golden_values_of_the_python_reference() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/sawtooth_bounds_reference.json");
        let g: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let cases = g["cases"].as_array().unwrap();
        assert!(cases.len() > 130);
        let num = |v: &serde_json::Value| v.as_f64().unwrap();
        for c in cases {
            let centres: Vec<(f64, f64)> = c["centre_phases"]
                .as_array()
                .unwrap()
                .iter()
                .map(|pw| (num(&pw[0]), num(&pw[1])))
                .collect();
            let info = match c["harmonics"].as_u64() {
                None => Information::Counts,
                Some(n) => Information::Harmonics(n as u32),
            };
            let (p, d, b) = (
                num(&c["polarisation"]),
                num(&c["phase_rad"]),
                num(&c["background_rel"]),
            );
            let what = format!("{p} {d} {centres:?} {b} {info:?}");
            for (known, key) in [(true, "known"), (false, "unknown")] {
                let expect = &c[key];
                if expect.is_null() {
                    continue;
                }
                let r = measurement(p, d, &centres, b, known, info)
                    .bounds()
                    .unwrap();
                let mut f = [[0.0; 4]; 4];
                for (j, row) in f.iter_mut().enumerate() {
                    for (k, v) in row.iter_mut().enumerate() {
                        *v = num(&c["fisher"][j][k]);
                    }
                }
                assert_close(&r.fisher, &f, 1e-5, &what);
                let mut pairs = vec![
                    (r.signal_rel_var, num(&expect["signal_rel_var"])),
                    (r.polarisation_var, num(&expect["polarisation_var"])),
                    (r.phase_var_rad2, num(&expect["phase_var_rad2"])),
                ];
                if !known {
                    pairs.push((
                        r.amplitude_error_var.unwrap(),
                        num(&expect["amplitude_error_var"]),
                    ));
                }
                for (ours, theirs) in pairs {
                    assert!(rel(ours, theirs) < 1e-5, "{what} {key}: {ours} vs {theirs}");
                }
            }
        }
    }

    /// The numbers docs/physics-notes.md §1 quotes (Counts, no background).
    #[test]
    fn the_numbers_of_physics_notes_section_1() {
        let at = |p: f64, d: f64, centres: &[(f64, f64)], known: bool, info| {
            measurement(p, d, centres, 0.0, known, info)
                .bounds()
                .unwrap()
        };
        let one = [(0.0, 1.0)];
        let k = at(0.358, 0.4, &one, true, Information::Counts);
        let u = at(0.358, 0.4, &one, false, Information::Counts);
        let close = |a: f64, b: f64, tol: f64| (a - b).abs() <= tol;
        assert!(close(k.polarisation_var, 1.806, 5e-4), "{k:?}");
        assert!(close(u.polarisation_var, 2.221, 5e-4), "{u:?}");
        assert!(close(k.phase_var_rad2, 15.09, 5e-3));
        assert!(close(u.phase_var_rad2, 16.49, 5e-3));
        assert!(close(u.amplitude_error_var.unwrap(), 12.17, 5e-3));
        // The |P| ratio known/unknown against the ramp-centre phase δc = δ (φ = 0).
        for (dc, ratio) in [(0.0, 0.530), (0.4, 0.813), (0.84, 1.000), (PI / 2.0, 0.935)] {
            let k = at(0.358, dc, &one, true, Information::Counts);
            let u = at(0.358, dc, &one, false, Information::Counts);
            let r = k.polarisation_var / u.polarisation_var;
            assert!(close(r, ratio, 5e-4), "{dc}: {r}");
        }
        // Lock-time information at |P| = 0.12, δ = 0.4: all counts and harmonics 0…4.
        let counts = at(0.12, 0.4, &one, false, Information::Counts);
        let harm = at(0.12, 0.4, &one, false, Information::Harmonics(4));
        assert!(close(counts.amplitude_error_var.unwrap(), 130.0, 0.5));
        assert!(close(harm.amplitude_error_var.unwrap(), 155.4, 0.5));
    }

    /// The offsets of physics-notes §1: a ramp-centre phase δc ≈ ±1.18 keeps both ratios
    /// ≥ 0.96 when the sample sits there (φ = 0), and the mixture of ±π/4 keeps them
    /// ≥ 0.98 for every sample phase, |P| ≤ 0.6, with no knowledge of δ.
    #[test]
    fn ramp_centre_offsets_recover_the_calibration_free_loss() {
        let ratios = |p: f64, d: f64, centres: &[(f64, f64)]| {
            let k = measurement(p, d, centres, 0.0, true, Information::Counts);
            let u = SawtoothMeasurement {
                rotation_known: false,
                ..k.clone()
            };
            let (k, u) = (k.bounds().unwrap(), u.bounds().unwrap());
            (
                k.polarisation_var / u.polarisation_var,
                k.phase_var_rad2 / u.phase_var_rad2,
            )
        };
        for p in [0.01, 0.03, 0.12, 0.358, 0.6] {
            for dc in [1.18, -1.18] {
                let (rp, rd) = ratios(p, dc, &[(0.0, 1.0)]);
                assert!(rp >= 0.96 && rd >= 0.96, "{p} {dc}: {rp} {rd}");
            }
            let mix = [(PI / 4.0, 0.5), (-PI / 4.0, 0.5)];
            for k in 0..32 {
                let d = -PI + (k as f64 + 0.5) * PI / 16.0;
                let (rp, rd) = ratios(p, d, &mix);
                assert!(rp >= 0.98 && rd >= 0.98, "{p} {d}: {rp} {rd}");
            }
        }
    }

    #[test]
    fn zero_polarisation_has_no_phase_and_no_lock() {
        let known = measurement(0.0, 0.4, &[(0.0, 1.0)], 0.0, true, Information::Counts);
        let b = known.bounds().unwrap();
        assert!(rel(b.polarisation_var, poisson_even(1.0, 0.0)[0]) < 1e-9);
        assert_eq!(b.phase_var_rad2, f64::INFINITY);
        for info in [Information::Counts, Information::Harmonics(4)] {
            let m = SawtoothMeasurement {
                rotation_known: false,
                information: info,
                ..known.clone()
            };
            let b = m.bounds().unwrap();
            assert_eq!(b.phase_var_rad2, f64::INFINITY);
            assert_eq!(b.amplitude_error_var, Some(f64::INFINITY));
            assert_eq!(
                information_lock_time_s(&m, 3.6e5, 0.0033),
                Ok(f64::INFINITY)
            );
            // var(|P|) is continuous at |P| = 0.
            let small = SawtoothMeasurement {
                polarisation: 1e-6,
                ..m.clone()
            };
            let s = small.bounds().unwrap();
            assert!(
                rel(s.polarisation_var, b.polarisation_var) < 1e-6,
                "{s:?} {b:?}"
            );
        }
    }

    #[test]
    fn lock_time_follows_the_amplitude_error_bound() {
        let m = SawtoothMeasurement::new(0.358, 0.4);
        let var_x = m.bounds().unwrap().amplitude_error_var.unwrap();
        let t = information_lock_time_s(&m, 3.6e5, 0.0033).unwrap();
        assert!(rel(t, var_x / (3.6e5 * 0.0033 * 0.0033)) < 1e-12);
        // 12.17 / (3.6e5 s⁻¹ · 0.0033²) = 3.1 s of counts.
        assert!((t - 3.105).abs() < 1e-3, "{t}");
        let known = SawtoothMeasurement {
            rotation_known: true,
            ..m.clone()
        };
        for (r, field) in [
            (
                information_lock_time_s(&known, 3.6e5, 0.0033),
                "rotation_known",
            ),
            (
                information_lock_time_s(&m, 0.0, 0.0033),
                "signal_count_rate_per_s",
            ),
            (
                information_lock_time_s(&m, f64::NAN, 0.0033),
                "signal_count_rate_per_s",
            ),
            (information_lock_time_s(&m, 3.6e5, -1.0), "target_rel"),
            (
                information_lock_time_s(&m, 3.6e5, f64::INFINITY),
                "target_rel",
            ),
        ] {
            match r {
                Err(BoundsError::Invalid { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }

    #[test]
    fn invalid_input_names_the_field() {
        let good = SawtoothMeasurement::new(0.358, 0.4);
        let two = |a: (f64, f64), b: (f64, f64)| {
            vec![
                CentrePhase {
                    phase_rad: a.0,
                    weight: a.1,
                },
                CentrePhase {
                    phase_rad: b.0,
                    weight: b.1,
                },
            ]
        };
        let cases: Vec<(SawtoothMeasurement, &str)> = vec![
            (SawtoothMeasurement::new(1.0, 0.4), "polarisation"),
            (SawtoothMeasurement::new(-0.1, 0.4), "polarisation"),
            (SawtoothMeasurement::new(f64::NAN, 0.4), "polarisation"),
            (SawtoothMeasurement::new(0.3, f64::INFINITY), "phase_rad"),
            (
                SawtoothMeasurement {
                    background_rel: -0.1,
                    ..good.clone()
                },
                "background_rel",
            ),
            (
                SawtoothMeasurement {
                    background_rel: f64::NAN,
                    ..good.clone()
                },
                "background_rel",
            ),
            (
                SawtoothMeasurement {
                    centre_phases: vec![],
                    ..good.clone()
                },
                "centre_phases",
            ),
            (
                SawtoothMeasurement {
                    centre_phases: two((0.1, 0.5), (f64::NAN, 0.5)),
                    ..good.clone()
                },
                "centre_phases[1].phase_rad",
            ),
            (
                SawtoothMeasurement {
                    centre_phases: two((0.1, 1.5), (0.2, -0.5)),
                    ..good.clone()
                },
                "centre_phases[1].weight",
            ),
            (
                SawtoothMeasurement {
                    centre_phases: two((0.1, 0.5), (0.2, 0.5 + 2e-9)),
                    ..good.clone()
                },
                "centre_phases[..].weight (sum)",
            ),
            (
                SawtoothMeasurement {
                    information: Information::Harmonics(0),
                    ..good.clone()
                },
                "information",
            ),
            (
                SawtoothMeasurement {
                    information: Information::Harmonics(65),
                    ..good.clone()
                },
                "information",
            ),
            (
                SawtoothMeasurement {
                    information: Information::Harmonics(1),
                    ..good.clone()
                },
                "information",
            ),
        ];
        for (m, field) in cases {
            match m.bounds() {
                Err(e @ BoundsError::Invalid { .. }) => {
                    let BoundsError::Invalid { field: f, .. } = &e else {
                        unreachable!()
                    };
                    assert_eq!(f, field);
                    let text = e.to_string();
                    assert!(text.starts_with(&format!("`{field}` = ")), "{text}");
                }
                other => panic!("{field}: {other:?}"),
            }
        }
        // The limits themselves are allowed.
        let edge = SawtoothMeasurement {
            information: Information::Harmonics(MAX_HARMONIC),
            centre_phases: two((0.1, 0.5), (0.2, 0.5 + 5e-10)),
            ..good.clone()
        };
        assert!(edge.bounds().is_ok());
        let one_f = SawtoothMeasurement {
            information: Information::Harmonics(1),
            rotation_known: true,
            ..good
        };
        assert!(one_f.bounds().is_ok());
    }
}
