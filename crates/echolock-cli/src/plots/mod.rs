//! Figures drawn from finished results (with `echolock-plot`), one module per kind of result;
//! the commands that make the results call them, and `echolock figures` calls them all.

pub mod bode;
pub mod closed_loop;
pub mod four_point;
pub mod harmonics;
pub mod isf;
