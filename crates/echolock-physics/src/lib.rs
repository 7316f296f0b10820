//! Helium-3 spin-echo physics as pure `f64` functions.
//!
//! # Conventions (used by every echolock crate)
//!
//! * SI units everywhere, with the unit in the name: `energy_mev`, `speed_m_per_s`,
//!   `current_a`, `omega_rad_per_a`, `tau_s`. Energies are in meV because that is how
//!   beam energies are quoted; everything else is SI.
//! * Angles are in radians. The spin phase accumulated by an atom of wavelength λ in a coil
//!   with field integral per amp `B` (T·m/A) carrying current `I` is
//!   `φ = γ m λ B I / h` (paper, eq. S1), so `φ ∝ λ ∝ 1/v`.
//! * The complex polarisation is `P = |P| e^{iδ}`. The detector signal as a function of the
//!   phase-coil current `I` is
//!   `n(I) = C' · [1 + env(I) · Re(P · e^{−iΩ0 I})] + background`
//!   ` = env(I)·[A1 cos(Ω0 I) + A2 sin(Ω0 I)] + C`,
//!   with `A1 + i A2 = C'·P`, `C = C' + background`, so that
//!   `|P| = |A1 + i A2| / (C − background)` and `δ = atan2(A2, A1)` (paper eq. 4, with the
//!   Cambridge facility's `C − background`; PHYSICS.md §3).
//! * Fourier sign: `c_k = (2/T) ∫ n(t) e^{−2πikt/T} dt`; a delay τ multiplies `c_k` by
//!   `e^{−2πikfτ}`.
//! * The sawtooth ramps from `−a` to `+a` over one period and flies back; one period
//!   rotates the spin by `2 a Ω0`, so the perfect amplitude is `a0 = π/Ω0`.
//!
//! Constants are CODATA 2018 (exact SI values where defined). The Cambridge facility's own
//! rounded constants, needed to reproduce its numbers bit for bit, live with the facility
//! readers in `echolock-analysis`.

pub mod beam;
pub mod constants;
pub mod distribution;
pub mod precession;
pub mod response;
pub mod sample;

pub use beam::{
    energy_mev_from_nozzle_k, energy_mev_from_speed_m_per_s, energy_mev_from_wavelength_m,
    nozzle_k_from_energy_mev, speed_m_per_s_from_energy_mev, time_of_flight_s,
    wavelength_m_from_energy_mev,
};
pub use distribution::WavelengthDistribution;
pub use num_complex::Complex64;
pub use precession::{
    envelope_width_a, perfect_amplitude_a, polarisation_gaussian, precession_constant_rad_per_a,
    spin_echo_time_s,
};
pub use response::ApparatusResponse;
pub use sample::SampleFactor;
