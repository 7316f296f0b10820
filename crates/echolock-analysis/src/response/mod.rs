//! The apparatus response function from square-wave measurements (paper, section "Apparatus
//! Response Function", eq. `transferfunction` and `gainphase`, Table I, `fig:bodeplot`;
//! PHYSICS.md §5).
//!
//! A square wave of phase-coil current is applied, the coil current and the detector signal
//! are recorded (a [`Trace`]), and [`analyse`] turns them into the measured response at the
//! square wave's odd harmonics ([`BodeData`]); [`fit`] fits
//!
//! `H(s) = G e^{−sτ} / ((s/2πf1 + 1)(s/2πf2 + 1))`
//!
//! the paper's way or jointly ([`FitMethod`]); [`file`] writes and reads the response file;
//! [`trace_file`] reads a trace from CSV; [`settling`] turns a fitted response into the
//! four-point method's settling time.
//!
//! # Conventions
//!
//! * Fourier sign e^{−iωt} (as everywhere in echolock): `H(f) = Y(f)/X(f)` with X the coil
//!   current's and Y the detector signal's spectrum, so a delay gives a phase `−2πfτ`, and
//!   the phase of H at DC is 0 for G > 0 and π for G < 0.
//! * G carries the detector signal's unit per ampere of coil current (V/A for the
//!   simulator's traces, whose detector column is the electrometer output in volts) and its
//!   sign is the sign of the slope of the detector signal against the coil current at the
//!   operating point.
//! * Frequencies in Hz, times in s, phases in rad; poles are reported with `f1 ≤ f2`.
//!
//! ```
//! use echolock_analysis::response::{AnalysisOptions, FitMethod, Trace, analyse, fit};
//! use echolock_physics::{ApparatusResponse, Complex64};
//!
//! // A band-limited square wave at 10 Hz, sampled at 4 kHz, through a known response.
//! let h = ApparatusResponse { dc_gain: -3.0, f1_hz: 25.0, f2_hz: 120.0, tau_s: 2.0e-3 };
//! let (fs, f, n) = (4000.0, 10.0, 4000);
//! let t: Vec<f64> = (0..n).map(|i| i as f64 / fs).collect();
//! let (mut coil, mut det) = (vec![0.0; n], vec![1.0; n]);
//! for k in (1..200).step_by(2) {
//!     let c = Complex64::new(0.0, -0.1 / (std::f64::consts::PI * k as f64));
//!     for i in 0..n {
//!         let e = Complex64::from_polar(1.0, std::f64::consts::TAU * k as f64 * f * t[i]);
//!         coil[i] += (c * e).re;
//!         det[i] += (h.eval(k as f64 * f) * c * e).re;
//!     }
//! }
//! let bode = analyse(&Trace::new(t, coil, det)?, &AnalysisOptions::new(f))?;
//! let r = fit(&bode, FitMethod::Joint)?.response;
//! assert!((r.tau_s / h.tau_s - 1.0).abs() < 1e-9 && (r.dc_gain / h.dc_gain - 1.0).abs() < 1e-9);
//! # Ok::<(), echolock_analysis::response::ResponseError>(())
//! ```

pub mod bode;
pub mod chi2;
pub mod edges;
pub mod error;
pub mod file;
pub mod fit;
pub mod segments;
pub mod settling;
pub mod spectrum;
pub mod trace;
pub mod trace_file;

pub use bode::{BodeData, BodePoint, ComplexMean, Linearity};
pub use error::ResponseError;
pub use fit::{FitMethod, ResponseFit, fit, fit_joint, fit_paper, starting_values};
pub use segments::{MIN_SAMPLES_PER_THREAD, worker_threads};
pub use settling::{
    conservative_settling_s, four_point_settling_s, rule_of_thumb_settling_s, settling_time_s,
};
pub use spectrum::{AnalysisOptions, analyse};
pub use trace::Trace;
