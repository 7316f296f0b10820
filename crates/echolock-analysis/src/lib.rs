//! Analysis of measurements, simulated or recorded, independent of any facility's file
//! formats: the N-point (four-point) least-squares reduction ([`four_point`]), the
//! calibration-scan fit ([`calibration`]), the ISF fits, jump model and Arrhenius law
//! ([`isf`]), the apparatus response function from square-wave traces ([`response`]),
//! Cramér–Rao bounds for polarisation measurements ([`cramer_rao`], PHYSICS.md §7), and the
//! Fisher information of the spin-rotator's sawtooth count model: all the counts or only the
//! lock-in harmonics, Ω0 known or not, ramp-centre offsets, the lock time it allows
//! ([`sawtooth_bounds`], docs/physics-notes.md §1).
//!
//! Conventions are those of `echolock-physics`: SI units with the unit in the name, angles in
//! radians, `P = (A + iB) / (C − background)`, `δ = atan2(B, A)`, Fourier sign e^{−iωt}.

pub mod calibration;
pub mod cramer_rao;
pub mod four_point;
pub mod isf;
pub mod response;
pub mod sawtooth_bounds;
