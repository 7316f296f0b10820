//! Simulated measurements: the controllers of `echolock-core` closed around the instrument of
//! `echolock-sim` through the raw-code interface, exactly as a board drives a real one, and
//! what the analysis of `echolock-analysis` makes of them.
//!
//! * [`config`]: the run configuration (the TOML files' schema: the instrument's sections,
//!   the controllers' settings, the runs' own) and [`config_file`], its loading with
//!   one-line errors that name the key;
//! * [`controller`]: what a controller is told about the configured instrument;
//! * [`closed_loop`]: the spin-rotator closed loop; [`four_point`]: the calibration scan and
//!   four-point sets; [`response`]: the square-wave response measurement; [`open_loop`]: a
//!   fixed sawtooth and the harmonic sweep ([`fourier`]);
//! * [`compare`]: the two methods at equal beam time, by Monte Carlo;
//! * [`scan`]: a spin-echo scan of a sample with a decaying ISF (`[scan]`, [`scan_config`]),
//!   with either method, and its ISF fit;
//! * [`finite`]: the guard that stops a run at the first non-finite sample or estimate.
//!
//! Conventions are those of `echolock-physics` and `echolock-core`; units SI with the unit in
//! every name, energies in meV.

pub mod closed_loop;
pub mod compare;
pub mod config;
pub mod config_file;
pub mod controller;
pub mod finite;
pub mod four_point;
pub mod fourier;
pub mod open_loop;
pub mod response;
pub mod scan;
pub mod scan_config;

pub use config::{Config, ConfigError};
pub use config_file::{ConfigFileError, load, parse};
