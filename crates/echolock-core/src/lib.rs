//! `no_std`, allocation-free `f32` controller blocks for measuring spin polarisation in a
//! spin-echo spectrometer: the spin-rotator (continuous sawtooth rotation with lock-in
//! read-out and amplitude feedback) and the four-point sequencer. The same code runs on the
//! microcontroller, on the host against a virtual board and inside the instrument simulator.
//!
//! # Conventions (written once, here)
//!
//! * Units: SI with the unit in the name (`current_a`, `time_constant_s`, `frequency_hz`).
//!   Detector samples enter in *detector units*: any linear unit (ADC volts, ADC codes, amps);
//!   backgrounds and input limits are given in the same unit.
//! * Settings are physical (`*Settings`: seconds, hertz, polarisations), each defined once
//!   with its unit, default and range by [`settings!`] (which also generates the key tables,
//!   the text access and the validation the board protocol and the configuration files use),
//!   and converted once into coefficients (`*Config`); run-time state lives in separate
//!   `*State` types. Every block implements [`process::Process`], after QUARTIQ idsp:
//!   `config.process(&mut state, x)`.
//! * Angles in radians; phases of the sawtooth in *turns* (0 … 1 over one period).
//! * Sawtooth: the coil current ramps from `−a` to `+a` over one period `T = 1/f` and flies
//!   back. Sample `k` of a period (of `N`) commands `−a + 2a(k + ½)/N`, the ramp's value at
//!   the middle of the sample interval. The lock-in reference of the detector sample taken at
//!   the start of interval `k` is `ψ_k = π(2k/N − 1)`, the spin phase the ramp has there when
//!   `a = a0`.
//! * Fourier coefficients over one period: `X_n = (2/N) Σ y cos(nψ)`, `Y_n = (2/N) Σ y sin(nψ)`,
//!   so `y ≈ C + Σ_n X_n cos(nψ) + Y_n sin(nψ)`; the complex coefficient with the Fourier sign
//!   e^{−iωt} is `c_n = X_n − iY_n`. A delay τ multiplies `c_n` by `e^{−2πinfτ}`.
//! * Polarisation: `A1 + iA2 = X1 + iY1`, `|P| = |A1 + iA2| / (C − background)`,
//!   `δ = atan2(A2, A1)` (paper eq. 4 with the Cambridge facility's `C − background`).
//! * All `f32` arithmetic is IEEE-754 with no fused operations and every transcendental comes
//!   from the `libm` crate or from this crate's polynomials, so the host and the
//!   microcontroller builds compute bit-identical results.

#![no_std]

// The `settings!` macro names this crate by its path in serde attributes.
extern crate self as echolock_core;

#[cfg(feature = "serde")]
#[doc(hidden)]
pub use serde as __serde;

pub mod amplitude_estimate;
pub mod amplitude_tracker;
pub mod coil;
pub mod coil_lag;
pub mod complex;
pub mod drive;
pub mod error_detector;
pub mod four_point;
pub mod guard;
pub mod integrator;
pub mod lockin;
pub mod lowpass;
mod model_sums;
pub mod period_average;
pub mod pre_emphasis;
pub mod process;
pub mod response;
pub mod sawtooth;
pub mod sawtooth_model;
pub mod settings;
pub mod spin_rotator;
pub mod trig;
pub mod window;

pub use complex::Cf32;
pub use error_detector::ErrorDetectorKind;
pub use four_point::{
    FourPointConfig, FourPointInstrument, FourPointResult, FourPointSequencer, FourPointSettings,
    FourPointState,
};
pub use guard::InputGuard;
pub use process::Process;
pub use response::{ResponseModel, ResponseSource};
pub use sawtooth_model::{Harmonics, OffsetHistory, SawtoothModel};
pub use settings::{Key, SetError, SettingError, SettingValue};
pub use spin_rotator::{
    Averaging, InstrumentSettings, Readout, SpinRotator, SpinRotatorConfig, SpinRotatorSettings,
    SpinRotatorState,
};
pub use window::{PeriodStatistics, Window, WindowEstimate};
