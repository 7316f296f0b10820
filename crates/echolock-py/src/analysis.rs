//! The analyses of measured data: `fourpoint`, `read_dy`, `calibrate`, `response_fit`,
//! `isf`, and the Cramér–Rao bounds.

use crate::{convert, errors, options};
use echolock_analysis::response::trace_file::TraceColumns;
use echolock_cli::commands::calibrate::{self as calibrate_cmd, CalibrateArgs};
use echolock_cli::commands::four_point::{self as four_point_cmd, FourpointArgs};
use echolock_cli::commands::isf::{self as isf_cmd, IsfArgs};
use echolock_cli::commands::response::{self as response_cmd, FitArgs};
use numpy::{PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::{Path, PathBuf};

/// A path argument (str or os.PathLike).
fn path_of(v: &Bound<'_, PyAny>, what: &str) -> PyResult<PathBuf> {
    v.extract::<PathBuf>()
        .map_err(|_| errors::input(format!("{what}: must be a path (str or os.PathLike)")))
}

/// A sequence of numbers (a numpy array, list, …) as float64 values.
fn floats(v: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<f64>> {
    v.extract::<Vec<f64>>()
        .map_err(|_| errors::input(format!("{what}: must be a sequence of numbers")))
}

/// The paths a call names that must be readable (`OSError` otherwise).
fn check_readable(options: Option<&Bound<'_, PyDict>>, keys: &[&str]) -> PyResult<()> {
    let Some(o) = options else { return Ok(()) };
    for k in keys {
        if let Some(v) = o.get_item(k)?.filter(|v| !v.is_none()) {
            errors::readable(&path_of(&v, k)?)?;
        }
    }
    Ok(())
}

/// Reduce a facility dy file the facility's way; see `echolock.fourpoint`.
#[pyfunction]
#[pyo3(signature = (path=None, **options))]
pub fn fourpoint(
    py: Python<'_>,
    path: Option<&Bound<'_, PyAny>>,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<Py<PyDict>> {
    let mut positional = Vec::new();
    if let Some(p) = path.filter(|p| !p.is_none()) {
        let p = path_of(p, "path")?;
        errors::readable(&p)?;
        positional.push(p.display().to_string());
    }
    check_readable(options, &["raw", "meta"])?;
    let argv = options::argv("fourpoint", options, &["json", "out"], &positional)?;
    let a: FourpointArgs = options::parse(&argv)?;
    let (_, r, _, _) = py
        .detach(|| four_point_cmd::reduce(&a))
        .map_err(errors::cli)?;
    let d = convert::columns(py, four_point_cmd::set_columns(&r))?;
    d.bind(py).set_item(
        "mean",
        convert::columns(py, four_point_cmd::mean_columns(&r))?,
    )?;
    Ok(d)
}

/// Rows of equal length as a 2-D float64 array; ragged rows as a list of 1-D arrays.
fn matrix(py: Python<'_>, rows: Vec<Vec<f64>>) -> PyResult<Py<PyAny>> {
    let width = rows.first().map_or(0, Vec::len);
    if rows.iter().all(|r| r.len() == width) {
        let n = rows.len();
        let flat: Vec<f64> = rows.into_iter().flatten().collect();
        let a = numpy::PyArray1::from_vec(py, flat).reshape([n, width])?;
        let a: Bound<'_, PyArray2<f64>> = a;
        Ok(a.into_any().unbind())
    } else {
        let l = PyList::empty(py);
        for r in rows {
            l.append(convert::array(py, r))?;
        }
        Ok(l.into_any().unbind())
    }
}

/// A dy file's contents; see `echolock.read_dy`.
#[pyfunction]
pub fn read_dy(py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<Py<PyDict>> {
    let path = path_of(path, "path")?;
    errors::readable(&path)?;
    let is_export = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv") || e.eq_ignore_ascii_case("json"));
    let (m, isf) = py.detach(|| {
        let m = if is_export {
            match echolock_facility::isf_files::export_pair(&path) {
                Some((raw, meta)) => echolock_facility::export::read_dy_export(&raw, &meta),
                None => echolock_facility::dy_mat::read_dy_mat(&path),
            }
        } else {
            echolock_facility::dy_mat::read_dy_mat(&path)
        };
        (m, echolock_facility::isf_files::read_isf(&path))
    });
    let m = m.map_err(|e| errors::input(e.to_string()))?;
    let d = PyDict::new(py);
    d.set_item("name", &m.name)?;
    d.set_item("psu", &m.psu)?;
    d.set_item("tilt_deg", m.tilt_deg)?;
    d.set_item("ibase_a", convert::array(py, m.ibase_a.clone()))?;
    let beam = PyDict::new(py);
    beam.set_item("omega0_rad_per_a", m.beam.omega0_rad_per_a)?;
    beam.set_item("sigma_a", m.beam.sigma_a)?;
    d.set_item("beam", beam)?;
    d.set_item("wratio", m.wratio)?;
    d.set_item(
        "sepoint_poly_coeff",
        convert::array(py, m.sepoint_poly_coeff.clone()),
    )?;
    let loops = PyList::empty(py);
    for l in &m.loops {
        let ld = PyDict::new(py);
        ld.set_item("background_a", l.background_a)?;
        let currents = l.sets.iter().map(|s| s.currents_a.clone()).collect();
        let readings = l.sets.iter().map(|s| s.readings_a.clone()).collect();
        ld.set_item("currents_a", matrix(py, currents)?)?;
        ld.set_item("readings_a", matrix(py, readings)?)?;
        loops.append(ld)?;
    }
    d.set_item("loops", loops)?;
    match &m.facility {
        Some(f) => {
            let l = PyList::empty(py);
            for lp in f {
                let col = |g: &dyn Fn(&echolock_facility::reduction::FacilityValues) -> f64| {
                    lp.iter().map(g).collect::<Vec<f64>>()
                };
                l.append(convert::columns(
                    py,
                    vec![
                        ("A", col(&|v| v.a)),
                        ("B", col(&|v| v.b)),
                        ("C", col(&|v| v.c)),
                        ("Preal", col(&|v| v.preal)),
                        ("Pimag", col(&|v| v.pimag)),
                        ("Pmag", col(&|v| v.pmag)),
                    ],
                )?)?;
            }
            d.set_item("facility", l)?;
        }
        None => d.set_item("facility", py.None())?,
    }
    // What `echolock isf` reads from the same file: P(t) with its times, ΔK, T.
    match isf {
        Ok(s) => {
            d.set_item("times_ps", convert::array(py, s.times_ps))?;
            d.set_item("dk_per_angstrom", s.dk_per_angstrom)?;
            d.set_item("temperature_k", s.temperature_k)?;
            d.set_item("polarisation", convert::array(py, s.polarisation))?;
            d.set_item(
                "polarisation_sigma_counts",
                s.sigma_counts.map(|v| convert::array(py, v)),
            )?;
            d.set_item(
                "polarisation_sigma_scatter",
                s.sigma_scatter.map(|v| convert::array(py, v)),
            )?;
        }
        Err(_) => {
            for k in [
                "times_ps",
                "dk_per_angstrom",
                "temperature_k",
                "polarisation",
                "polarisation_sigma_counts",
                "polarisation_sigma_scatter",
            ] {
                d.set_item(k, py.None())?;
            }
        }
    }
    Ok(d.unbind())
}

/// `(x, y)` from a pair of sequences or a dict with the two keys.
fn pair(v: &Bound<'_, PyAny>, keys: [&str; 2]) -> PyResult<(Vec<f64>, Vec<f64>)> {
    if let Ok(d) = v.cast::<PyDict>() {
        let get = |k: &str| -> PyResult<Vec<f64>> {
            let x = d
                .get_item(k)?
                .ok_or_else(|| errors::input(format!("missing column `{k}`")))?;
            floats(&x, k)
        };
        return Ok((get(keys[0])?, get(keys[1])?));
    }
    let (x, y): (Bound<'_, PyAny>, Bound<'_, PyAny>) = v.extract().map_err(|_| {
        errors::input(format!(
            "expected a path, a pair ({}, {}) of arrays or a dict with those keys",
            keys[0], keys[1]
        ))
    })?;
    Ok((floats(&x, keys[0])?, floats(&y, keys[1])?))
}

fn is_path(v: &Bound<'_, PyAny>) -> bool {
    v.extract::<PathBuf>().is_ok()
}

/// Fit a calibration scan; see `echolock.calibrate`.
#[pyfunction]
#[pyo3(signature = (scan, **options))]
pub fn calibrate(
    py: Python<'_>,
    scan: &Bound<'_, PyAny>,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<Py<PyAny>> {
    let (source, columns) = if is_path(scan) {
        let p = path_of(scan, "scan")?;
        errors::readable(&p)?;
        (p.display().to_string(), None)
    } else {
        (
            "<arrays>".to_string(),
            Some(pair(scan, ["I_A", "detector_A"])?),
        )
    };
    let mut argv = options::argv("calibrate", options, &["json", "out", "scan"], &[])?;
    argv.push(format!("--scan={source}"));
    let a: CalibrateArgs = options::parse(&argv)?;
    let (_, _, v) = py
        .detach(|| {
            let (i, y) = match columns {
                Some(c) => c,
                None => {
                    let s = echolock_facility::export::read_scan_csv(Path::new(&source))
                        .map_err(echolock_cli::error::CliError::input)?;
                    (s.currents_a, s.detector_a)
                }
            };
            calibrate_cmd::calibration(&source, &i, &y, &a)
        })
        .map_err(errors::cli)?;
    convert::json(py, &v)
}

/// Fit the apparatus response to a square-wave trace; see `echolock.response_fit`.
#[pyfunction]
#[pyo3(signature = (trace, frequency_hz, **options))]
pub fn response_fit(
    py: Python<'_>,
    trace: &Bound<'_, PyAny>,
    frequency_hz: f64,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<Py<PyAny>> {
    let columns = if is_path(trace) {
        let p = path_of(trace, "trace")?;
        errors::readable(&p)?;
        None
    } else {
        Some(trace_columns(trace)?)
    };
    let source = match &columns {
        None => path_of(trace, "trace")?.display().to_string(),
        Some(_) => "<arrays>".to_string(),
    };
    let mut argv = options::argv(
        "response_fit",
        options,
        &["json", "out", "no_figures", "trace", "frequency_hz"],
        &[],
    )?;
    argv.push(format!("--trace={source}"));
    argv.push(format!(
        "--frequency-hz={}",
        pyo3::types::PyFloat::new(py, frequency_hz).repr()?
    ));
    let a: FitArgs = options::parse(&argv)?;
    let fitted = py
        .detach(|| {
            let cols = match columns {
                Some(c) => c,
                None => response_cmd::read_columns(&a)?,
            };
            response_cmd::fit_columns(&source, cols, &a)
        })
        .map_err(errors::cli)?;
    convert::json(py, &fitted.json)
}

/// `(t_s, coil_a, detector)` arrays, or a dict with `t_s`, `coil_a` and one `detector…` key.
fn trace_columns(v: &Bound<'_, PyAny>) -> PyResult<TraceColumns> {
    let bad = || {
        errors::input(
            "trace: expected a path, a tuple (t_s, coil_a, detector) of arrays, or a dict with `t_s`, `coil_a` and a `detector` or `detector_<unit>` key",
        )
    };
    if let Ok(d) = v.cast::<PyDict>() {
        let get = |k: &str| -> PyResult<Vec<f64>> { floats(&d.get_item(k)?.ok_or_else(bad)?, k) };
        let detector_column = d
            .keys()
            .iter()
            .filter_map(|k| k.extract::<String>().ok())
            .find(|k| k == "detector" || k.starts_with("detector_"))
            .ok_or_else(bad)?;
        let unit = detector_column
            .strip_prefix("detector_")
            .map(|u| u.to_uppercase())
            .unwrap_or_default();
        return Ok(TraceColumns {
            t_s: get("t_s")?,
            coil_a: get("coil_a")?,
            detector: get(&detector_column)?,
            detector_column,
            detector_unit: unit,
        });
    }
    let (t, c, y): (Bound<'_, PyAny>, Bound<'_, PyAny>, Bound<'_, PyAny>) =
        v.extract().map_err(|_| bad())?;
    Ok(TraceColumns {
        t_s: floats(&t, "t_s")?,
        coil_a: floats(&c, "coil_a")?,
        detector: floats(&y, "detector")?,
        detector_column: "detector".into(),
        detector_unit: String::new(),
    })
}

/// Fit ISF files; see `echolock.isf`. Returns `(results, refused)`: the command's JSON and
/// the one-line refusal of each file it could not analyse.
#[pyfunction]
#[pyo3(signature = (paths, **options))]
pub fn isf(
    py: Python<'_>,
    paths: &Bound<'_, PyAny>,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<(Py<PyAny>, Vec<String>)> {
    let list: Vec<PathBuf> = if is_path(paths) {
        vec![path_of(paths, "paths")?]
    } else {
        paths
            .try_iter()
            .map_err(|_| errors::input("paths: must be a path or a sequence of paths"))?
            .map(|p| path_of(&p?, "paths"))
            .collect::<PyResult<_>>()?
    };
    for p in &list {
        errors::readable(p)?;
    }
    let positional: Vec<String> = list.iter().map(|p| p.display().to_string()).collect();
    let argv = options::argv("isf", options, &["json", "out"], &positional)?;
    let a: IsfArgs = options::parse(&argv)?;
    let outcome = py.detach(|| {
        let fitted = isf_cmd::fit_files(&a, &mut |_, _| {}).map_err(|e| (e, Vec::new()))?;
        if fitted.scans.is_empty() {
            let total = a_len(&fitted);
            return Err((isf_cmd::none_analysed(total), fitted.refused));
        }
        let (_, _, _, v) = isf_cmd::results(&a, &fitted);
        Ok((v, fitted.refused))
    });
    match outcome {
        Ok((v, refused)) => Ok((convert::json(py, &v)?, refused)),
        Err((e, refused)) if refused.is_empty() => Err(errors::cli(e)),
        Err((e, refused)) => Err(errors::input(format!("{e}: {}", refused.join("; ")))),
    }
}

fn a_len(f: &isf_cmd::IsfScans) -> usize {
    f.scans.len() + f.refused.len()
}

/// PHYSICS.md §7, Gaussian: see `echolock.cramer_rao.gaussian_even`.
#[pyfunction]
pub fn cramer_rao_gaussian_even(
    py: Python<'_>,
    n: f64,
    sigma: f64,
    c_prime: f64,
    polarisation: f64,
) -> PyResult<Py<PyDict>> {
    let [c, a, d, p] =
        echolock_analysis::cramer_rao::gaussian_even(n, sigma, c_prime, polarisation);
    let out = PyDict::new(py);
    out.set_item("var_c", c)?;
    out.set_item("var_a", a)?;
    out.set_item("var_phase_rad2", d)?;
    out.set_item("var_polarisation", p)?;
    Ok(out.unbind())
}

/// PHYSICS.md §7, Poisson: see `echolock.cramer_rao.poisson_even`.
#[pyfunction]
pub fn cramer_rao_poisson_even(
    py: Python<'_>,
    n_total: f64,
    polarisation: f64,
) -> PyResult<Py<PyDict>> {
    let [p, d] = echolock_analysis::cramer_rao::poisson_even(n_total, polarisation);
    let out = PyDict::new(py);
    out.set_item("var_polarisation", p)?;
    out.set_item("var_phase_rad2", d)?;
    Ok(out.unbind())
}

/// The spin-rotator's sawtooth count model: see `echolock.cramer_rao.poisson_sawtooth`.
#[pyfunction]
#[pyo3(signature = (n_total, polarisation, phase_rad=0.0, rotation_known=true))]
pub fn cramer_rao_poisson_sawtooth(
    py: Python<'_>,
    n_total: f64,
    polarisation: f64,
    phase_rad: f64,
    rotation_known: bool,
) -> PyResult<Py<PyDict>> {
    let [p, d] = echolock_analysis::cramer_rao::poisson_sawtooth(
        n_total,
        polarisation,
        phase_rad,
        rotation_known,
    );
    let out = PyDict::new(py);
    out.set_item("var_polarisation", p)?;
    out.set_item("var_phase_rad2", d)?;
    Ok(out.unbind())
}
