//! Numerical model of a helium-3 spin-echo instrument (the paper's Simulink model, Figs.
//! S6–S7, made faithful and fast): beam, coils, time of flight, detector response, noise and
//! the converters, stepped sample by sample, plus runners that drive it open loop or close
//! the loop with the `echolock-core` controller through the raw-code interface.
//!
//! Conventions are those of `echolock-physics` (signal model, Fourier sign) and
//! `echolock-core` (sawtooth, lock-in references). Units are SI with the unit in every name;
//! energies in meV.

pub mod closed_loop;
pub mod config;
pub mod controller;
pub mod detector;
pub mod fastmath;
pub mod four_point_run;
pub mod fourier;
pub mod instrument;
pub mod noise;
pub mod open_loop;
pub mod poisson;
pub mod schedule;
pub mod square_wave;

pub use config::{Config, ConfigError};
pub use instrument::{Instrument, Probe};
