//! `echolock._echolock`: the extension module of the Python package `echolock`
//! (`python/`, built by maturin).
//!
//! Every function here calls the command line's own library functions
//! (`echolock_cli::commands::*`) and hands their results to Python unchanged: a command's
//! JSON becomes a dict (its lists of numbers float64 numpy arrays), its CSV tables dicts of
//! float64 numpy arrays, column by column. Nothing is computed here that the command line
//! does not compute the same way; the conversions are in [`convert`], the mapping of
//! keyword arguments to the command's options in [`options`].
//!
//! Errors: bad input raises `ValueError` with the command line's one-line message (exit
//! code 2 there); a file that cannot be opened raises `OSError` (checked before the call);
//! other failures `RuntimeError`. Long calls run without the GIL ([`Python::detach`]) and
//! look at Python's signal handlers about a hundred times a run, so Ctrl-C stops them
//! (`KeyboardInterrupt`).

mod analysis;
mod convert;
mod errors;
mod options;
mod simulate;

use pyo3::prelude::*;

/// The extension module.
#[pymodule]
fn _echolock(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(simulate::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::fourpoint, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::read_dy, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::response_fit, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::isf, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::compare, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::cramer_rao_gaussian_even, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::cramer_rao_poisson_even, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::cramer_rao_poisson_sawtooth, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
