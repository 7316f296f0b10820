//! One module per subcommand: its options (clap) and what it runs. The computing is in the
//! library crates; a command reads its inputs, calls them, and writes and prints the results.

pub mod board;
pub mod calibrate;
pub mod compare;
pub mod compare_scan;
pub mod figures;
pub mod four_point;
pub mod harmonics;
pub mod isf;
pub mod log;
pub mod monitor;
pub mod response;
pub mod simulate;
