//! `simulate` (the spin-rotator's closed loop or the four-point method on the simulated
//! instrument) and `compare` (the Monte Carlo of both at equal beam time).

use crate::{convert, errors, options};
use echolock_cli::commands::compare::{self as compare_cmd, CompareArgs};
use echolock_cli::commands::simulate::{apply_overrides, four_point, spin_rotator};
use echolock_cli::table::{SAMPLE_COLUMNS, sample_row};
use echolock_runs::Config;
use echolock_runs::closed_loop::{LoopPeriod, LoopSample, Observer, run_closed_loop};
use echolock_runs::four_point::{
    Calibration, FourPointObserver, FourPointSample, Phase, run_four_point,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use std::time::Instant;

/// The configuration: `None` the `paper` preset, a path a TOML file, a dict the file's
/// shape (named `config` in messages), each over the preset as the command line loads it.
pub fn load_config(config: Option<&Bound<'_, PyAny>>) -> PyResult<Config> {
    let Some(c) = config.filter(|c| !c.is_none()) else {
        return echolock_runs::load(None, None).map_err(|e| errors::input(e.to_string()));
    };
    if c.is_instance_of::<PyDict>() {
        let table = convert::to_toml(c, "")?;
        let text = toml::to_string(&table)
            .map_err(|e| errors::input(format!("config: not a TOML table: {e}")))?;
        return echolock_runs::config_file::parse(&text, "config", "paper")
            .map_err(|e| errors::input(e.to_string()));
    }
    let path: PathBuf = c.extract().map_err(|_| {
        errors::input("config: must be None, a dict in the TOML file's shape, or a path")
    })?;
    errors::readable(&path)?;
    echolock_runs::load(Some(&path), None).map_err(|e| errors::input(e.to_string()))
}

/// The resolved configuration as a dict: `config.toml` as the command writes it, read back
/// (so `f32` settings read as the decimal the file shows, 0.4, not 0.4000000059604645).
fn config_dict(py: Python<'_>, config: &Config) -> PyResult<Py<PyAny>> {
    let text = echolock_runs::config_file::to_toml(config);
    let v: toml::Value = toml::from_str(&text)
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
    convert::toml(py, &v)
}

/// Columns filled row by row, reserved to their expected length so that they never move.
struct Table<const N: usize> {
    cols: [Vec<f64>; N],
}

impl<const N: usize> Table<N> {
    fn new(rows: usize) -> Self {
        Table {
            cols: std::array::from_fn(|_| Vec::with_capacity(rows)),
        }
    }

    fn push(&mut self, row: [f64; N]) {
        for (c, x) in self.cols.iter_mut().zip(row) {
            c.push(x);
        }
    }

    fn named(self, names: [&'static str; N]) -> Vec<(&'static str, Vec<f64>)> {
        names.into_iter().zip(self.cols).collect()
    }
}

/// Ctrl-C: Python's signal handlers, run from the simulation's thread with the GIL taken
/// for a moment (only the main thread's handlers run; elsewhere this is a no-op).
#[derive(Default)]
struct Interrupt {
    error: Option<PyErr>,
}

impl Interrupt {
    fn check(&mut self) -> bool {
        if self.error.is_none() {
            if let Err(e) = Python::attach(|py| py.check_signals()) {
                self.error = Some(e);
            }
        }
        self.error.is_some()
    }
}

/// The spin-rotator run's observer: the periods (`periods.csv`'s columns) and, when asked
/// for, the samples (`timeseries.csv`'s, every `record_every`-th as the command writes).
struct Recorder {
    series: Option<Table<{ SAMPLE_COLUMNS.len() }>>,
    periods: Table<{ spin_rotator::PERIOD_COLUMNS.len() }>,
    every: u64,
    k: u64,
    interrupt: Interrupt,
}

impl Observer for Recorder {
    fn sample(&mut self, s: &LoopSample) {
        if let Some(t) = self.series.as_mut() {
            if self.k % self.every == 0 {
                t.push(sample_row(s));
            }
        }
        self.k += 1;
    }

    fn period(&mut self, p: &LoopPeriod) {
        self.periods.push(spin_rotator::period_row(p));
    }

    fn wants_samples(&self) -> bool {
        self.series.is_some()
    }

    fn cancelled(&mut self) -> bool {
        self.interrupt.check()
    }
}

/// The four-point run's observer: the measurement's samples, as `timeseries.csv`.
struct FourPointRecorder {
    series: Option<Table<{ SAMPLE_COLUMNS.len() }>>,
    every: u64,
    k: u64,
}

impl FourPointObserver for FourPointRecorder {
    fn sample(&mut self, s: &FourPointSample) {
        if s.phase != Phase::Measurement {
            return;
        }
        if let Some(t) = self.series.as_mut() {
            if self.k % self.every == 0 {
                t.push([
                    s.t_s,
                    s.coil_a,
                    s.detector_a,
                    s.command_a,
                    s.dac_code as f64,
                    s.adc_code as f64,
                ]);
            }
        }
        self.k += 1;
    }
}

/// Run a simulated measurement; see `echolock.simulate` (python/echolock/__init__.py).
#[pyfunction]
#[pyo3(signature = (config=None, *, method="spin-rotator", series=true, seed=None, duration_s=None))]
pub fn simulate(
    py: Python<'_>,
    config: Option<&Bound<'_, PyAny>>,
    method: &str,
    series: bool,
    seed: Option<u64>,
    duration_s: Option<f64>,
) -> PyResult<Py<PyDict>> {
    let mut config = load_config(config)?;
    apply_overrides(&mut config, duration_s, seed).map_err(errors::cli)?;
    let every = config.run.record_every.max(1) as u64;
    let samples = (config.run.duration_s * config.run.sample_rate_hz)
        .round()
        .max(0.0) as usize;
    let rows = samples / every as usize + 1;
    let out = PyDict::new(py);
    match method {
        "spin-rotator" => {
            let periods = (config.run.duration_s * config.controller.sawtooth_frequency_hz as f64)
                .ceil()
                .max(0.0) as usize
                + 2;
            let mut rec = Recorder {
                series: series.then(|| Table::new(rows)),
                periods: Table::new(periods),
                every,
                k: 0,
                interrupt: Interrupt::default(),
            };
            let result = py.detach(|| {
                let started = Instant::now();
                let summary = run_closed_loop(&config, None, &mut rec);
                (summary, started.elapsed().as_secs_f64())
            });
            if let Some(e) = rec.interrupt.error.take() {
                return Err(e);
            }
            let (summary, wall) = result;
            let summary = summary.map_err(|e| errors::input(e.to_string()))?;
            let mut v = spin_rotator::summary_json(&summary, wall, &config);
            v["response"] = spin_rotator::response_json(None, &config);
            out.set_item("summary", convert::json_plain(py, &v)?)?;
            out.set_item(
                "periods",
                convert::columns(py, rec.periods.named(spin_rotator::PERIOD_COLUMNS))?,
            )?;
            match rec.series {
                Some(t) => {
                    out.set_item("series", convert::columns(py, t.named(SAMPLE_COLUMNS))?)?
                }
                None => out.set_item("series", py.None())?,
            }
        }
        "four-point" => {
            let mut rec = FourPointRecorder {
                series: series.then(|| Table::new(rows)),
                every,
                k: 0,
            };
            let (summary, wall) = py.detach(|| {
                let started = Instant::now();
                let s = run_four_point(&config, Calibration::Scan, &mut rec);
                (s, started.elapsed().as_secs_f64())
            });
            let s = summary.map_err(|e| errors::input(e.to_string()))?;
            let v = four_point::summary_json(&s, wall, &config);
            out.set_item("summary", convert::json_plain(py, &v)?)?;
            out.set_item("periods", PyDict::new(py))?;
            match rec.series {
                Some(t) => {
                    out.set_item("series", convert::columns(py, t.named(SAMPLE_COLUMNS))?)?
                }
                None => out.set_item("series", py.None())?,
            }
        }
        other => {
            return Err(errors::input(format!(
                "method = {other:?}: must be \"spin-rotator\" or \"four-point\""
            )));
        }
    }
    out.set_item("config", config_dict(py, &config)?)?;
    Ok(out.unbind())
}

/// The Monte Carlo comparison; see `echolock.compare`.
#[pyfunction]
#[pyo3(signature = (config=None, **options))]
pub fn compare(
    py: Python<'_>,
    config: Option<&Bound<'_, PyAny>>,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<Py<PyAny>> {
    let base = load_config(config)?;
    let argv = options::argv(
        "compare",
        options,
        &["json", "out", "config", "preset"],
        &[],
    )?;
    let a: CompareArgs = options::parse(&argv)?;
    let (_, v) = if a.is_scan() {
        py.detach(|| compare_cmd::scan_comparison(&a, &base, &|_| {}).map(|(_, v)| ((), v)))
    } else {
        py.detach(|| compare_cmd::comparison(&a, &base, &|_| {}).map(|(_, v)| ((), v)))
    }
    .map_err(errors::cli)?;
    convert::json(py, &v)
}
