//! Values between Rust and Python: JSON (the command line's results) and TOML (the
//! configuration) to Python objects, a configuration dict to TOML, and columns to numpy
//! arrays that own the Rust allocation (no copy).

use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString};

/// A column as a float64 numpy array: the vector's buffer becomes the array's, not copied.
pub fn array(py: Python<'_>, v: Vec<f64>) -> Py<PyAny> {
    PyArray1::from_vec(py, v).into_any().unbind()
}

/// Named columns as a dict of float64 numpy arrays, in order.
pub fn columns(py: Python<'_>, cols: Vec<(&str, Vec<f64>)>) -> PyResult<Py<PyDict>> {
    let d = PyDict::new(py);
    for (name, v) in cols {
        d.set_item(name, array(py, v))?;
    }
    Ok(d.unbind())
}

/// A JSON value as Python: objects as dicts, strings, booleans, null as None, integers as
/// int, other numbers as float (the same double the command line prints), and a non-empty
/// list whose elements are all numbers as a float64 numpy array (other lists as lists).
pub fn json(py: Python<'_>, v: &serde_json::Value) -> PyResult<Py<PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Null => py.None(),
        Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any().unbind(),
        Value::Number(n) => number(py, n)?,
        Value::String(s) => PyString::new(py, s).into_any().unbind(),
        Value::Array(items) => {
            if !items.is_empty() && items.iter().all(Value::is_number) {
                let xs: Vec<f64> = items.iter().filter_map(Value::as_f64).collect();
                array(py, xs)
            } else {
                let l = PyList::empty(py);
                for x in items {
                    l.append(json(py, x)?)?;
                }
                l.into_any().unbind()
            }
        }
        Value::Object(m) => {
            let d = PyDict::new(py);
            for (k, x) in m {
                d.set_item(k, json(py, x)?)?;
            }
            d.into_any().unbind()
        }
    })
}

/// A JSON value as Python with its lists as lists (what `json.loads` of the command's
/// output gives, key for key).
pub fn json_plain(py: Python<'_>, v: &serde_json::Value) -> PyResult<Py<PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Array(items) => {
            let l = PyList::empty(py);
            for x in items {
                l.append(json_plain(py, x)?)?;
            }
            l.into_any().unbind()
        }
        Value::Object(m) => {
            let d = PyDict::new(py);
            for (k, x) in m {
                d.set_item(k, json_plain(py, x)?)?;
            }
            d.into_any().unbind()
        }
        other => json(py, other)?,
    })
}

fn number(py: Python<'_>, n: &serde_json::Number) -> PyResult<Py<PyAny>> {
    if let Some(u) = n.as_u64() {
        Ok(u.into_pyobject(py)?.into_any().unbind())
    } else if let Some(i) = n.as_i64() {
        Ok(i.into_pyobject(py)?.into_any().unbind())
    } else {
        Ok(PyFloat::new(py, n.as_f64().unwrap_or(f64::NAN))
            .into_any()
            .unbind())
    }
}

/// A TOML value (the resolved configuration) as Python: tables as dicts.
pub fn toml(py: Python<'_>, v: &toml::Value) -> PyResult<Py<PyAny>> {
    use toml::Value;
    Ok(match v {
        Value::String(s) => PyString::new(py, s).into_any().unbind(),
        Value::Integer(i) => i.into_pyobject(py)?.into_any().unbind(),
        Value::Float(x) => PyFloat::new(py, *x).into_any().unbind(),
        Value::Boolean(b) => PyBool::new(py, *b).to_owned().into_any().unbind(),
        Value::Datetime(d) => PyString::new(py, &d.to_string()).into_any().unbind(),
        Value::Array(items) => {
            let l = PyList::empty(py);
            for x in items {
                l.append(toml(py, x)?)?;
            }
            l.into_any().unbind()
        }
        Value::Table(t) => {
            let d = PyDict::new(py);
            for (k, x) in t {
                d.set_item(k, toml(py, x)?)?;
            }
            d.into_any().unbind()
        }
    })
}

/// A configuration dict (the TOML file's shape) as TOML; `where_` names the key in errors.
pub fn to_toml(v: &Bound<'_, PyAny>, where_: &str) -> PyResult<toml::Value> {
    use toml::Value;
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, x) in d.iter() {
            let key: String = k.extract().map_err(|_| {
                crate::errors::input(format!(
                    "config{where_}: keys must be strings, not {}",
                    k.repr().map(|r| r.to_string()).unwrap_or_default()
                ))
            })?;
            let sub = format!("{where_}.{key}");
            t.insert(key, to_toml(&x, &sub)?);
        }
        return Ok(Value::Table(t));
    }
    if v.is_instance_of::<PyBool>() {
        return Ok(Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        return v.extract::<i64>().map(Value::Integer).map_err(|_| {
            crate::errors::input(format!("config{where_}: {v} does not fit in 64 bits"))
        });
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(Value::String(v.extract()?));
    }
    if let Ok(items) = v.try_iter() {
        let mut out = Vec::new();
        for x in items {
            out.push(to_toml(&x?, where_)?);
        }
        return Ok(Value::Array(out));
    }
    // numpy scalars and other numbers.
    if let Ok(x) = v.extract::<f64>() {
        return Ok(Value::Float(x));
    }
    Err(crate::errors::input(format!(
        "config{where_}: {} is not a TOML value (a dict, list, string, number or bool)",
        v.repr().map(|r| r.to_string()).unwrap_or_default()
    )))
}
