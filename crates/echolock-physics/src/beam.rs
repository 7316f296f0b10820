//! Beam kinematics: nozzle temperature ⇔ energy ⇔ speed ⇔ de Broglie wavelength.
//!
//! A supersonic expansion of a monatomic gas gives atoms of mean energy
//! `E0 = (5/2) k_B T_nozzle` (paper, section "Experimental Results"); the atom's speed is
//! `v = √(2 E0 / m)` and its wavelength `λ0 = h / (m v)`.
//!
//! ```
//! use echolock_physics::beam::*;
//! let e = energy_mev_from_nozzle_k(37.13);
//! assert!((e - 8.0).abs() < 1e-3);
//! let tof = time_of_flight_s(4.7, 8.0);
//! assert!((tof - 6.57e-3).abs() < 1e-5);
//! ```

use crate::constants::{BOLTZMANN_J_PER_K, HE3_MASS_KG, J_PER_MEV, PLANCK_J_S};

/// Beam energy (meV) of a supersonic ³He beam from its nozzle temperature (K):
/// `E0 = 5/2 k_B T`.
pub fn energy_mev_from_nozzle_k(nozzle_k: f64) -> f64 {
    2.5 * BOLTZMANN_J_PER_K * nozzle_k / J_PER_MEV
}

/// Nozzle temperature (K) for a beam energy (meV): `T = 2 E0 / (5 k_B)`.
pub fn nozzle_k_from_energy_mev(energy_mev: f64) -> f64 {
    energy_mev * J_PER_MEV / (2.5 * BOLTZMANN_J_PER_K)
}

/// Speed (m/s) of a ³He atom of kinetic energy `energy_mev`: `v = √(2E/m)`.
pub fn speed_m_per_s_from_energy_mev(energy_mev: f64) -> f64 {
    (2.0 * energy_mev * J_PER_MEV / HE3_MASS_KG).sqrt()
}

/// Kinetic energy (meV) of a ³He atom moving at `speed_m_per_s`: `E = m v² / 2`.
pub fn energy_mev_from_speed_m_per_s(speed_m_per_s: f64) -> f64 {
    0.5 * HE3_MASS_KG * speed_m_per_s * speed_m_per_s / J_PER_MEV
}

/// De Broglie wavelength (m) of a ³He atom of energy `energy_mev`: `λ = h / √(2 m E)`.
pub fn wavelength_m_from_energy_mev(energy_mev: f64) -> f64 {
    PLANCK_J_S / (2.0 * HE3_MASS_KG * energy_mev * J_PER_MEV).sqrt()
}

/// Energy (meV) of a ³He atom of de Broglie wavelength `wavelength_m`: `E = h² / (2 m λ²)`.
pub fn energy_mev_from_wavelength_m(wavelength_m: f64) -> f64 {
    PLANCK_J_S * PLANCK_J_S / (2.0 * HE3_MASS_KG * wavelength_m * wavelength_m) / J_PER_MEV
}

/// Time of flight (s) over `path_m` for atoms of energy `energy_mev`: `t = L / v`.
pub fn time_of_flight_s(path_m: f64, energy_mev: f64) -> f64 {
    path_m / speed_m_per_s_from_energy_mev(energy_mev)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// PHYSICS.md §2 and the issue: 8 meV ⇔ 37.1 K ⇔ λ0 = 1.849 Å ⇔ 715.4 m/s ⇔ 6.57 ms over 4.7 m.
    #[test]
    fn eight_mev_reference_numbers() {
        let e = 8.0;
        assert!((nozzle_k_from_energy_mev(e) - 37.1).abs() < 0.05);
        assert!((wavelength_m_from_energy_mev(e) * 1e10 - 1.849).abs() < 5e-4);
        assert!((speed_m_per_s_from_energy_mev(e) - 715.4).abs() < 0.05);
        assert!((time_of_flight_s(4.7, e) * 1e3 - 6.57).abs() < 0.005);
    }

    #[test]
    fn round_trips_are_exact_to_rounding() {
        for &e in &[1.0, 6.0, 8.0, 9.5, 12.0, 60.0] {
            let t = nozzle_k_from_energy_mev(e);
            assert!((energy_mev_from_nozzle_k(t) - e).abs() < 1e-12 * e);
            let v = speed_m_per_s_from_energy_mev(e);
            assert!((energy_mev_from_speed_m_per_s(v) - e).abs() < 1e-12 * e);
            let l = wavelength_m_from_energy_mev(e);
            assert!((energy_mev_from_wavelength_m(l) - e).abs() < 1e-12 * e);
        }
    }

    /// λ v = h/m for every energy (an independent relation).
    #[test]
    fn wavelength_times_speed_is_h_over_m() {
        let e = 7.3;
        let product = wavelength_m_from_energy_mev(e) * speed_m_per_s_from_energy_mev(e);
        let h_over_m = PLANCK_J_S / HE3_MASS_KG;
        assert!((product / h_over_m - 1.0).abs() < 1e-14);
    }
}
