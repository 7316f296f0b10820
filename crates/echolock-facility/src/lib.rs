//! The Cambridge helium-3 spin-echo facility's files and conventions (data README in
//! `../shared/data/cambridge/`): everything that is specific to the facility rather than to
//! a measurement method.
//!
//! * [`mat`]: a MATLAB v5 `.mat` reader (the facility's `dy` files), bounded by the file
//!   and by the memory limit of [`limits`] (512 MiB unless set);
//! * [`dy_mat`]: a `dy` measurement from its `.mat` file; [`export`]: from the CSV export
//!   with its JSON sidecar, the facility's own results, calibration scans;
//! * [`reduction`]: the facility's four-point reduction of a `dy` measurement, reproduced
//!   exactly, with uncertainties (on `echolock-analysis`'s N-point fit);
//! * [`isf_files`]: an ISF scan (P against spin-echo time) from a raw dy file
//!   ([`isf_raw`]: reduced here, `.mat` or the CSV export) or a processed ISF file
//!   ([`isf_processed`]), the reader chosen from the file;
//! * [`constants`]: the facility's rounded constants and relations (E0, FWHM, spin-echo
//!   time), which reproduce its stored numbers to the last bits.
//!
//! Conventions are those of `echolock-analysis`: SI units with the unit in the name,
//! `P = (A + iB)/(C − background)`, `δ = atan2(B, A)`.

pub mod constants;
pub mod dy_mat;
pub mod export;
pub mod isf_files;
pub mod isf_processed;
pub mod isf_raw;
pub mod limits;
pub mod mat;
pub mod reduction;

pub use export::FacilityError;
pub use reduction::{DyMeasurement, NoiseChoice, Reduction, reduce};
