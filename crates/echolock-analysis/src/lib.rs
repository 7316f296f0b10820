//! Analysis of measurements, simulated or recorded: the four-point (N-point) reduction and
//! the calibration-scan fit (issue 4), the apparatus response function from square-wave
//! traces (issue 5), and Cramér–Rao bounds for polarisation measurements (PHYSICS.md §7).
//!
//! Conventions are those of `echolock-physics`: SI units with the unit in the name, angles in
//! radians, `P = (A + iB) / (C − background)`, `δ = atan2(B, A)`, Fourier sign e^{−iωt}.

pub mod assa;
pub mod calibration;
pub mod cambridge;
pub mod cramer_rao;
pub mod fourpoint;
pub mod response;
