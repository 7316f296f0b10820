//! Files in and out: configuration (TOML, validated, one-line errors that name the key),
//! time series and results (CSV, JSON).

pub mod config_file;
pub mod facility;
pub mod facility_data;
pub mod facility_mat;
pub mod mat;
pub mod response_trace;
pub mod table;

pub use config_file::{ConfigFileError, load, parse};
