//! The Cambridge facility's own rounded constants (ASSA `load_chess_parameters.m`) and the
//! relations it uses between a calibration scan and the beam (data README, "Calibration
//! relations"). They differ from CODATA (in `echolock-physics`) in the 5th–6th digit, which
//! is why they live here, with the facility's formats: reproducing the facility's E0, FWHM
//! and spin-echo times to the last bits needs exactly these numbers ([`Assa`]).

/// Planck constant h (J s), as ASSA rounds it.
pub const H_J_S: f64 = 6.62608e-34;
/// Reduced Planck constant ħ (J s), as ASSA rounds it.
pub const HBAR_J_S: f64 = 1.05457e-34;
/// Elementary charge e (C), as ASSA rounds it.
pub const E_C: f64 = 1.60218e-19;
/// Atomic mass unit (kg), as ASSA rounds it.
pub const AMU_KG: f64 = 1.66054e-27;
/// Helium-3 mass (kg): 3.01603 amu.
pub const M3_KG: f64 = 3.01603 * AMU_KG;
/// Helium-3 gyromagnetic ratio (rad s⁻¹ T⁻¹), as ASSA rounds it.
pub const GAMMA_RAD_PER_S_T: f64 = 2.037895e8;
/// Field integral per amp of the spin-echo solenoid `Beff1` (T m/A).
pub const BEFF1_T_M_PER_A: f64 = 7.26e-3;

use echolock_analysis::calibration::BeamEnergyRelation;

/// Beam energy (meV) from the rotation constant ω0 (rad/A) of a coil of field integral per
/// amp `field_integral_t_m_per_a`: `E0 = ½ m3 (γ B / ω0)² / e · 10³` (the speed is `γB/ω0`).
pub fn e0_mev(omega0_rad_per_a: f64, field_integral_t_m_per_a: f64) -> f64 {
    let v = GAMMA_RAD_PER_S_T * field_integral_t_m_per_a / omega0_rad_per_a;
    0.5 * M3_KG * v * v / E_C * 1e3
}

/// The facility's relation between a coil's rotation constant and the beam energy, for
/// [`echolock_analysis::calibration::CalibrationFit::beam_energy`]: it gives the stored
/// E0 and FWHM of the facility's calibrations to the last bits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Assa;

impl BeamEnergyRelation for Assa {
    fn e0_mev(&self, omega0_rad_per_a: f64, field_integral_t_m_per_a: f64) -> f64 {
        e0_mev(omega0_rad_per_a, field_integral_t_m_per_a)
    }
}

/// Spin-echo time (ps) the facility stores as `setime`:
/// `4π² γ m3² Beff1 / (h² k_i³) · ibase · cos(tilt) / 10⁻¹²`, `k_i = √(2 m3 E0 e / 1000)/ħ`.
pub fn setime_ps(ibase_a: f64, tilt_deg: f64, e0_mev: f64) -> f64 {
    let k = (2.0 * M3_KG * e0_mev * E_C / 1000.0).sqrt() / HBAR_J_S;
    let pi = core::f64::consts::PI;
    4.0 * pi * pi * GAMMA_RAD_PER_S_T * M3_KG * M3_KG * BEFF1_T_M_PER_A
        / (H_J_S * H_J_S * k * k * k)
        * ibase_a
        * (tilt_deg * pi / 180.0).cos()
        / 1e-12
}

#[cfg(test)]
mod tests {
    use super::*;
    use echolock_analysis::calibration::fwhm_mev;

    /// The stored pairs of the facility's calibrations (data README, `calib/*.json`):
    /// E0 and FWHM follow from ω0 and σ to ≤ 7e-16.
    #[test]
    fn reproduces_the_stored_calibrations() {
        let cases = [
            // omega0, sigma, E0, FWHM (beam_2021-06-23T10-22-19, beam_2021-10-22T09-26-17)
            (
                2064.744905476258,
                0.04296463152381968,
                8.02504985977284,
                0.4260474441380964,
            ),
            (
                2055.53721027601,
                0.04637603649041268,
                8.09710665474067,
                0.40003556833243087,
            ),
            // phasecoil small-PSU: smpsufreq, sigma, energy, FWHM
            (
                2054.7306683789966,
                0.03938175714073621,
                8.1034646048106,
                0.47163764959325183,
            ),
        ];
        for (w, s, e, f) in cases {
            let e0 = e0_mev(w, BEFF1_T_M_PER_A);
            assert!((e0 / e - 1.0).abs() < 2e-15, "{e0} vs {e}");
            assert!((fwhm_mev(e0, w, s) / f - 1.0).abs() < 2e-15);
        }
    }

    /// CODATA and ASSA agree to their rounding: the physics crate's speed from Ω gives the
    /// same energy to ~1e-5.
    #[test]
    fn close_to_codata() {
        let e = e0_mev(2064.7, BEFF1_T_M_PER_A);
        let omega = echolock_physics::precession_constant_rad_per_a(BEFF1_T_M_PER_A, e);
        assert!((omega / 2064.7 - 1.0).abs() < 2e-5, "{omega}");
    }
}
