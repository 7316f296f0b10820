//! Physical constants (CODATA 2018) and helium-3 properties.

/// Planck constant h (J s), exact in the SI.
pub const PLANCK_J_S: f64 = 6.626_070_15e-34;
/// Reduced Planck constant ħ = h/2π (J s).
pub const HBAR_J_S: f64 = PLANCK_J_S / (2.0 * core::f64::consts::PI);
/// Elementary charge e (C), exact in the SI; also J per eV.
pub const ELEMENTARY_CHARGE_C: f64 = 1.602_176_634e-19;
/// Boltzmann constant k_B (J/K), exact in the SI.
pub const BOLTZMANN_J_PER_K: f64 = 1.380_649e-23;
/// Atomic mass constant u (kg).
pub const ATOMIC_MASS_KG: f64 = 1.660_539_066_60e-27;
/// Mass of a helium-3 atom: 3.01603 u (PHYSICS.md §2), in kg.
pub const HE3_MASS_KG: f64 = 3.01603 * ATOMIC_MASS_KG;
/// Gyromagnetic ratio of the helium-3 nucleus |γ| (rad s⁻¹ T⁻¹). The sign does not matter
/// for the signal model: it only flips the sense of precession.
pub const HE3_GYROMAGNETIC_RAD_PER_S_T: f64 = 2.037_894_569e8;
/// Joules per meV.
pub const J_PER_MEV: f64 = ELEMENTARY_CHARGE_C * 1e-3;

#[cfg(test)]
mod tests {
    use super::*;

    /// Known answers from the CODATA 2018 tables, each in a second unit so that a typing
    /// error in one shows: the shielded helion gyromagnetic ratio γ'_h/2π = 32.434 099 42 MHz/T,
    /// the atomic mass constant's energy equivalent 931.494 102 42 MeV.
    #[test]
    fn constants_are_codata_2018() {
        let mhz_per_t = HE3_GYROMAGNETIC_RAD_PER_S_T / (2.0 * core::f64::consts::PI) / 1e6;
        assert!(
            (mhz_per_t / 32.434_099_42 - 1.0).abs() < 3e-10,
            "{mhz_per_t}"
        );
        let c = 299_792_458.0f64;
        let mev = ATOMIC_MASS_KG * c * c / ELEMENTARY_CHARGE_C / 1e6;
        assert!((mev / 931.494_102_42 - 1.0).abs() < 1e-9, "{mev}");
        assert_eq!(PLANCK_J_S, 6.626_070_15e-34);
        assert_eq!(BOLTZMANN_J_PER_K, 1.380_649e-23);
    }
}
