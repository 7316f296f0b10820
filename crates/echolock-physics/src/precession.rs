//! Spin precession in a coil: rotation constant Ω, envelope width σ, perfect sawtooth
//! amplitude, spin-echo time and the closed-form polarisation of a Gaussian beam.
//!
//! An atom crossing a coil of field integral per amp `B` (T·m/A) that carries a current `I`
//! precesses by `φ = γ B I / v = γ m λ B I / h` (Larmor frequency γB times the transit time
//! dz/v, integrated along the path). Hence the rotation constant
//! `Ω0 = γ B / v0` (rad/A) at the mean speed `v0` (PHYSICS.md §2: 4.273 rad/A for
//! B = 1.5e-5 T·m/A at 8 meV).
//!
//! Note: the paper's eq. S1 writes `φ = κ I λ` with `κ = γ m B / h` and then uses
//! `e^{2πiκIλ}`; the two differ by 2π. The physical precession angle is `γ m λ B I / h`,
//! which is also the relation the Cambridge facility uses (`E0 = ½ m (γ B / ω0)²`, data
//! README); we follow it.
//!
//! For a Gaussian distribution of `x = λ/λ0` with relative width `s = σλ/λ0`, the
//! polarisation after a total precession `φ0` (at λ0) is the characteristic function
//! `E[e^{iφ0 x}] = e^{iφ0} e^{−(s φ0)²/2}` (paper eq. S4; PHYSICS.md §3), so as a function of
//! the current in one coil: `P(I) = e^{−I²/2σ²} e^{iΩ0 I}` with `σ = 1 / (Ω0 s)`.

use crate::beam::speed_m_per_s_from_energy_mev;
use crate::constants::{HBAR_J_S, HE3_GYROMAGNETIC_RAD_PER_S_T, HE3_MASS_KG, J_PER_MEV};
use num_complex::Complex64;

/// Rotation constant Ω (rad/A) of a coil with field integral per amp
/// `field_integral_t_m_per_a` for ³He atoms of energy `energy_mev`: `Ω = γ B / v`.
///
/// ```
/// let omega = echolock_physics::precession_constant_rad_per_a(1.5e-5, 8.0);
/// assert!((omega - 4.273).abs() < 1e-3);
/// ```
pub fn precession_constant_rad_per_a(field_integral_t_m_per_a: f64, energy_mev: f64) -> f64 {
    HE3_GYROMAGNETIC_RAD_PER_S_T * field_integral_t_m_per_a
        / speed_m_per_s_from_energy_mev(energy_mev)
}

/// Width σ (A) of the Gaussian envelope `e^{−I²/2σ²}` of a coil with rotation constant
/// `omega_rad_per_a`, for a beam of relative wavelength spread `spread_rel = σλ/λ0`:
/// `σ = 1 / (Ω s)` (paper eq. S5).
pub fn envelope_width_a(omega_rad_per_a: f64, spread_rel: f64) -> f64 {
    1.0 / (omega_rad_per_a * spread_rel)
}

/// Perfect sawtooth amplitude `a0 = π / Ω0` (A): a ramp from −a0 to +a0 rotates the spin
/// by exactly one turn (PHYSICS.md §4).
pub fn perfect_amplitude_a(omega_rad_per_a: f64) -> f64 {
    core::f64::consts::PI / omega_rad_per_a
}

/// Closed-form polarisation `E[e^{iφ0 x}] = e^{iφ0 − (s φ0)²/2}` of a beam with Gaussian
/// relative wavelength spread `spread_rel` after a precession `phase_rad` (at λ0).
pub fn polarisation_gaussian(phase_rad: f64, spread_rel: f64) -> Complex64 {
    let sp = spread_rel * phase_rad;
    Complex64::from_polar((-0.5 * sp * sp).exp(), phase_rad)
}

/// Spin-echo time (s) of a solenoid with field-integral × current `field_integral_t_m`
/// (T·m) for atoms of energy `energy_mev`:
/// `t_SE = 4π² γ m² B_eff I / (h² k³) = γ ħ B_eff I / (m v³)` with `k = m v / ħ`
/// (the facility's `setime`, data README).
pub fn spin_echo_time_s(field_integral_t_m: f64, energy_mev: f64) -> f64 {
    let v = (2.0 * energy_mev * J_PER_MEV / HE3_MASS_KG).sqrt();
    HE3_GYROMAGNETIC_RAD_PER_S_T * field_integral_t_m * HBAR_J_S / (HE3_MASS_KG * v * v * v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::constants::PLANCK_J_S;

    #[test]
    fn paper_numbers() {
        // PHYSICS.md §2: 4.273 rad/A at 8 meV; a0 = 0.735 A at 8 meV and 0.90 A at 12 meV.
        let w8 = precession_constant_rad_per_a(1.5e-5, 8.0);
        assert!((w8 - 4.273).abs() < 5e-4, "{w8}");
        // To rounding against γB/v worked out independently (Python, the CODATA 2018 values
        // typed anew: v = √(2E/m), m = 3.01603 u): 4.272677956186565 rad/A at 8 meV and
        // 3.4886269426315955 at 12 meV.
        assert!((w8 / 4.272_677_956_186_565 - 1.0).abs() < 1e-13, "{w8}");
        let w12x = precession_constant_rad_per_a(1.5e-5, 12.0);
        assert!(
            (w12x / 3.488_626_942_631_595_5 - 1.0).abs() < 1e-13,
            "{w12x}"
        );
        assert!((perfect_amplitude_a(w8) - 0.735).abs() < 5e-4);
        let w12 = precession_constant_rad_per_a(1.5e-5, 12.0);
        assert!((perfect_amplitude_a(w12) - 0.90).abs() < 5e-3);
        // Incoming solenoid: Ω_in ≈ 2068 rad/A at 8 meV.
        let win = precession_constant_rad_per_a(7.26e-3, 8.0);
        assert!((win - 2068.0).abs() < 1.0, "{win}");
    }

    #[test]
    fn omega_scales_as_one_over_sqrt_energy() {
        let a = precession_constant_rad_per_a(1e-5, 8.0);
        let b = precession_constant_rad_per_a(1e-5, 32.0);
        assert!((a / b - 2.0).abs() < 1e-12);
    }

    /// Ω = γ m λ B / h, the form of the paper's eq. S1 (without its 2π slip).
    #[test]
    fn omega_equals_gamma_m_lambda_b_over_h() {
        let e = 9.1;
        let lambda = crate::beam::wavelength_m_from_energy_mev(e);
        let direct = HE3_GYROMAGNETIC_RAD_PER_S_T * HE3_MASS_KG * lambda * 2.0e-5 / PLANCK_J_S;
        assert!((precession_constant_rad_per_a(2.0e-5, e) / direct - 1.0).abs() < 1e-13);
    }

    #[test]
    fn gaussian_polarisation_envelope() {
        let s = 0.0105;
        let omega = 4.273;
        let sigma = envelope_width_a(omega, s);
        for &i in &[0.0, 0.3, -0.7, 5.0, 20.0] {
            let p = polarisation_gaussian(omega * i, s);
            let expect = (-i * i / (2.0 * sigma * sigma)).exp();
            assert!((p.norm() - expect).abs() < 1e-14);
            assert!((p.arg() - (omega * i).sin().atan2((omega * i).cos())).abs() < 1e-12);
        }
    }

    /// Spin-echo time written the facility's way, 4π²γm²B/(h²k³)·I.
    #[test]
    fn spin_echo_time_matches_facility_form() {
        let e = 8.0;
        let v = speed_m_per_s_from_energy_mev(e);
        let k = HE3_MASS_KG * v / HBAR_J_S;
        let bi = 7.26e-3 * 3.0;
        let facility = 4.0
            * core::f64::consts::PI.powi(2)
            * HE3_GYROMAGNETIC_RAD_PER_S_T
            * HE3_MASS_KG.powi(2)
            * bi
            / (PLANCK_J_S.powi(2) * k.powi(3));
        assert!((spin_echo_time_s(bi, e) / facility - 1.0).abs() < 1e-12);
    }
}
