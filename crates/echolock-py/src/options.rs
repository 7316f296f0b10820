//! Keyword arguments as the command's options: `name=value` is `--name value` (underscores
//! as hyphens), `True` a flag given, `False`/`None` not given, a list the option repeated,
//! a dict `NAME=VALUE` pairs repeated (`fix={"c": 0.3}` is `--fix c=0.3`). The command's
//! own parser (clap) then reads them, with its defaults, so that a call and the command
//! line give the same options.

use crate::errors;
use clap::{Args, Command, FromArgMatches};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyList, PyTuple};

/// One value as the command line's text: floats by `repr` (the shortest text that reads
/// back to the same float), everything else by `str`.
fn text(v: &Bound<'_, PyAny>) -> PyResult<String> {
    if v.is_instance_of::<PyFloat>() {
        Ok(v.repr()?.to_string())
    } else if let Ok(p) = v.extract::<std::path::PathBuf>() {
        Ok(p.display().to_string())
    } else {
        Ok(v.str()?.to_string())
    }
}

/// The arguments `kwargs` stand for, after `positional` (given after `--`).
pub fn argv(
    function: &str,
    kwargs: Option<&Bound<'_, PyDict>>,
    refused: &[&str],
    positional: &[String],
) -> PyResult<Vec<String>> {
    let mut out = vec![function.to_string()];
    if let Some(kw) = kwargs {
        for (k, v) in kw.iter() {
            let key: String = k.extract()?;
            if refused.contains(&key.as_str()) {
                return Err(errors::input(format!(
                    "echolock.{function}: `{key}` is the command line's (it writes or prints); the results are returned"
                )));
            }
            let flag = format!("--{}", key.replace('_', "-"));
            if v.is_none() {
                continue;
            }
            if v.is_instance_of::<PyBool>() {
                if v.extract::<bool>()? {
                    out.push(flag);
                }
                continue;
            }
            if let Ok(d) = v.cast::<PyDict>() {
                for (n, x) in d.iter() {
                    out.push(format!("{flag}={}={}", text(&n)?, text(&x)?));
                }
                continue;
            }
            if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
                for x in v.try_iter()? {
                    out.push(format!("{flag}={}", text(&x?)?));
                }
                continue;
            }
            out.push(format!("{flag}={}", text(&v)?));
        }
    }
    if !positional.is_empty() {
        out.push("--".into());
        out.extend(positional.iter().cloned());
    }
    Ok(out)
}

/// Parse `argv` with the command's options `A`; a parser error is a `ValueError` naming the
/// function and the option (`echolock.isf: unexpected argument '--modle' found`).
pub fn parse<A: Args + FromArgMatches>(argv: &[String]) -> PyResult<A> {
    let name = argv.first().cloned().unwrap_or_default();
    let cmd = A::augment_args(Command::new("echolock"));
    let matches = cmd.try_get_matches_from(argv).map_err(|e| {
        let message = e.to_string();
        let first = message
            .lines()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("bad arguments")
            .trim_start_matches("error: ");
        errors::input(format!("echolock.{name}: {first}"))
    })?;
    A::from_arg_matches(&matches).map_err(|e| errors::input(format!("echolock.{name}: {e}")))
}
