//! The echolock board's application logic and drivers, `no_std` and generic over the
//! hardware, so that the RP2040 firmware (`firmware/`) and the virtual board
//! (`echolock board virtual`) run the same code:
//!
//! * [`app::Board`]: the fixed-rate sample step (ADC code → method → DAC code), telemetry
//!   frames, commands that change settings (validated whole, then swapped in, then stored);
//! * [`method`]: the measurement methods behind one [`method::Controller`] interface (the
//!   spin-rotator today; the four-point sequencer plugs in as a second variant);
//! * [`settings`]: the board's settings (the controller's, defined once in `echolock-core`,
//!   plus the board's own), their keys and text forms; [`prepare`]: the validation of a
//!   whole set of settings into a method ready to install; [`wire`]: the protocol's frames
//!   with this record;
//! * [`store`]: the settings record kept in flash (and [`store::MemoryStore`], in RAM);
//! * [`mcp4725`]: the MCP4725 DAC over `embedded-hal` 1.0 I²C; [`hardware`]: the ADC, DAC
//!   and store traits;
//! * [`vector`]: a deterministic closed-loop test vector (host ⇔ emulated chip comparison).
//!
//! # Conventions (written once, here)
//!
//! * SI units with the unit in every name; detector levels are volts at the ADC input
//!   (`DetectorAdc::volts`, the centre of the code's bin); coil currents in amperes relative
//!   to the DAC's mid-scale code.
//! * One call of [`app::Board::sample`] per sample interval: it takes the ADC code converted at
//!   the start of the interval and returns the DAC code to hold over it (the core's timing
//!   convention).
//! * Nothing allocates, nothing panics on input from the link; a refused command changes
//!   nothing.
#![cfg_attr(not(test), no_std)]
// No allocator: a refusal (key and reason, 224 bytes) is returned by value; it is rare and off
// the sample path.
#![allow(clippy::result_large_err)]

pub mod app;
pub mod hardware;
pub mod mcp4725;
pub mod method;
pub mod prepare;
pub mod settings;
pub mod store;
pub mod tx;
pub mod vector;
pub mod wire;

pub use app::{Board, FIRMWARE, PeriodWork, Plan, plan, plan_deferred};
pub use hardware::{CoilOutput, DetectorInput, Hardware, SettingsStore};
pub use method::{Controller, Method, MethodConfig, MethodStatus};
pub use prepare::{Prepared, prepare, validate};
pub use settings::{BoardOptions, BoardSettings, MethodKind, default_settings, keys};
pub use store::MemoryStore;
