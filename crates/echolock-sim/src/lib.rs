//! Numerical model of a helium-3 spin-echo instrument (the paper's Simulink model, Figs.
//! S6–S7, made faithful and fast): beam, coils, time of flight, detector response, noise and
//! the converters, stepped sample by sample or a block at a time. It knows nothing of the
//! methods that drive it: the runs crate closes the loop with the `echolock-core`
//! controllers through the raw-code interface ([`Instrument::step_raw`]), exactly as a board
//! would.
//!
//! Conventions are those of `echolock-physics` (signal model, Fourier sign) and
//! `echolock-core` (timing of a sample interval). Units are SI with the unit in every name;
//! energies in meV.

pub mod config;
pub mod detector;
pub mod draws;
pub mod fastmath;
pub mod instrument;
pub mod noise;
pub mod normal;
pub mod poisson;
pub mod schedule;

pub use config::{ConfigError, InstrumentConfig, Sampling};
pub use instrument::{Instrument, Probe};
