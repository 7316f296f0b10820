//! `echolock response measure` (a square-wave measurement on the simulated instrument) and
//! `echolock response fit` (the apparatus response from any such trace).

use crate::config_args::ConfigArgs;
use crate::error::CliError;
use crate::format::num;
use crate::format::pm;
use crate::plots;
use crate::progress::Progress;
use crate::table::CsvStream;
use clap::{Args, Subcommand};
use echolock_analysis::response::file as response_file;
use echolock_analysis::response::trace_file::TraceColumns;
use echolock_analysis::response::{
    AnalysisOptions, BodeData, FitMethod, ResponseFit, Trace, analyse, fit,
};
use echolock_physics::ApparatusResponse;
use echolock_runs::response::{SquareWaveSummary, run_square_wave};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `echolock response …`
#[derive(Args, Debug)]
pub struct ResponseArgs {
    #[command(subcommand)]
    command: ResponseCommand,
}

#[derive(Subcommand, Debug)]
enum ResponseCommand {
    /// Apply a square wave of phase-coil current to the simulated instrument and record
    /// `t_s,coil_a,detector_v` (the electrometer output in V) with the configured noise.
    Measure(MeasureArgs),
    /// Gain and phase at the square wave's odd harmonics, and a fit of
    /// H(s) = G e^(−sτ)/((s/2πf1 + 1)(s/2πf2 + 1)), from any such trace.
    Fit(FitArgs),
}

/// Options of `echolock response measure`; each overrides its `[response]` key.
#[derive(Args, Debug)]
pub struct MeasureArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Square-wave frequency (Hz); `[response] frequency_hz`.
    #[arg(long, allow_negative_numbers = true, value_name = "F")]
    frequency_hz: Option<f64>,
    /// Whole cycles to record; `[response] cycles`.
    #[arg(long, value_name = "N")]
    cycles: Option<u32>,
    /// Mean of the two coil currents (A); `[response] operating_point_a`.
    #[arg(long, allow_negative_numbers = true, value_name = "A")]
    operating_point_a: Option<f64>,
    /// Step between the two coil currents (A); `[response] step_a`.
    #[arg(long, allow_negative_numbers = true, value_name = "A")]
    step_a: Option<f64>,
    /// Sampling rate of the recording (Hz); `[response] sample_rate_hz`.
    #[arg(long, allow_negative_numbers = true, value_name = "HZ")]
    sample_rate_hz: Option<f64>,
    /// Random seed; `[run] seed`.
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// The trace to write (CSV). What the simulator was configured with is written next to
    /// it as `<name>.measure.json`.
    #[arg(long, value_name = "TRACE.csv")]
    out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// Options of `echolock response fit`.
#[derive(Args, Debug)]
pub struct FitArgs {
    /// The trace (CSV with `t_s`, `coil_a` and a `detector` or `detector_<unit>` column).
    #[arg(long, value_name = "TRACE.csv")]
    trace: PathBuf,
    /// Square-wave frequency (Hz).
    #[arg(long, allow_negative_numbers = true, value_name = "F")]
    frequency_hz: f64,
    /// `joint` (all four parameters on the complex ratio, the default) or `paper` (gain
    /// first for G, f1, f2, then τ from the phase).
    #[arg(long, value_name = "METHOD", default_value = "joint")]
    method: String,
    /// Highest harmonic frequency used (Hz); default: a fortieth of the sample rate.
    #[arg(long, allow_negative_numbers = true, value_name = "HZ")]
    max_frequency_hz: Option<f64>,
    /// Smallest signal-to-noise ratio of a harmonic used in the fit.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "SNR",
        default_value_t = 5.0
    )]
    min_snr: f64,
    /// Threads for the spectra (default: every core, one per 200 000 samples at most; the
    /// result is the same, bit for bit).
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// The detector column, when the trace has several.
    #[arg(long, value_name = "NAME")]
    detector_column: Option<String>,
    /// Print the response file (JSON) to standard output.
    #[arg(long)]
    json: bool,
    /// Write `bode.csv`, `response.json` (the response file) and the Bode plot
    /// (`bodeplot.png`, `.svg`) to this folder.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Do not draw the Bode plot.
    #[arg(long)]
    no_figures: bool,
}

/// Run `echolock response …`.
pub fn run(a: ResponseArgs) -> Result<(), CliError> {
    match a.command {
        ResponseCommand::Measure(m) => measure(m),
        ResponseCommand::Fit(f) => fit_trace(f),
    }
}

fn params_json(r: &ApparatusResponse) -> serde_json::Value {
    json!({"dc_gain": r.dc_gain, "f1_hz": r.f1_hz, "f2_hz": r.f2_hz, "tau_s": r.tau_s})
}

fn measure_json(s: &SquareWaveSummary, trace: &Path, wall_s: f64, seed: u64) -> serde_json::Value {
    json!({
        "trace": trace.display().to_string(),
        "columns": ["t_s", "coil_a", "detector_v"],
        "detector_unit": "V (electrometer output)",
        "samples": s.samples,
        "sample_rate_hz": s.sample_rate_hz,
        "frequency_hz": s.frequency_hz,
        "cycles": s.cycles,
        "settle_s": s.settle_s,
        "low_current_a": s.low_current_a,
        "high_current_a": s.high_current_a,
        "operating_point_a": s.operating_point_a,
        "mean_detector_v": s.mean_detector_v,
        "tangent_gain_v_per_a": s.tangent_gain_v_per_a,
        "secant_gain_v_per_a": s.secant_gain_v_per_a,
        "expected": params_json(&s.expected),
        "seed": seed,
        "wall_seconds": wall_s,
    })
}

fn measure(a: MeasureArgs) -> Result<(), CliError> {
    let mut config = a.config.load()?;
    let r = &mut config.response;
    if let Some(v) = a.frequency_hz {
        r.frequency_hz = v;
    }
    if let Some(v) = a.cycles {
        r.cycles = v;
    }
    if let Some(v) = a.operating_point_a {
        r.operating_point_a = v;
    }
    if let Some(v) = a.step_a {
        r.step_a = v;
    }
    if let Some(v) = a.sample_rate_hz {
        r.sample_rate_hz = v;
    }
    if let Some(s) = a.seed {
        config.run.seed = s;
    }
    config.validate()?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))?;
    }
    let mut csv = CsvStream::create(&a.out, &["t_s", "coil_a", "detector_v"])
        .map_err(|e| CliError::io(&a.out, e))?;
    let mut write_err = None;
    let progress = Progress::new("measure");
    let started = Instant::now();
    let summary = run_square_wave(
        &config,
        |s| {
            if write_err.is_none() {
                if let Err(e) = csv.row(&[s.t_s, s.coil_a, s.detector_v]) {
                    write_err = Some(e);
                }
            }
        },
        |f| progress.set(f),
    )?;
    progress.finish();
    if let Some(e) = write_err {
        return Err(CliError::io(&a.out, e));
    }
    csv.finish().map_err(|e| CliError::io(&a.out, e))?;
    let wall = started.elapsed().as_secs_f64();
    let v = measure_json(&summary, &a.out, wall, config.run.seed);
    let sidecar = a.out.with_extension("measure.json");
    crate::files::write(
        &sidecar,
        serde_json::to_string_pretty(&v).map_err(CliError::failure)? + "\n",
    )
    .map_err(|e| CliError::io(&sidecar, e))?;
    if a.json {
        say!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        let e = &summary.expected;
        say!(
            "square wave {} … {} A at {} Hz, {} cycles, {} samples at {} Hz ({:.3} s wall)",
            summary.low_current_a,
            summary.high_current_a,
            summary.frequency_hz,
            summary.cycles,
            summary.samples,
            summary.sample_rate_hz,
            wall
        );
        say!(
            "  configured: G = {:.5} V/A (slope at {} A × electrometer gain; secant over the step {:.5} V/A), f1 = {} Hz, f2 = {} Hz, τ = {:.6} ms",
            e.dc_gain,
            summary.operating_point_a,
            summary.secant_gain_v_per_a,
            e.f1_hz,
            e.f2_hz,
            e.tau_s * 1e3
        );
        say!("  wrote {}", a.out.display());
        say!("  wrote {}", sidecar.display());
    }
    Ok(())
}

/// The analysis names its options by their fields; on the command line they are flags.
fn flags(message: &str) -> String {
    let mut m = message.to_string();
    for (field, flag) in [
        ("`frequency_hz`", "--frequency-hz"),
        ("`max_frequency_hz`", "--max-frequency-hz"),
        ("`min_snr`", "--min-snr"),
        ("`threads`", "--threads"),
        ("`detector_column`", "--detector-column"),
    ] {
        m = m.replace(field, flag);
    }
    m
}

/// The response analysis and fit of a trace's columns (named `source` in messages) and its
/// response file (`--json`): what `echolock response fit` computes.
pub fn fit_columns(source: &str, cols: TraceColumns, a: &FitArgs) -> Result<FittedTrace, CliError> {
    let method = fit_method(a)?;
    let in_file = |e: echolock_analysis::response::ResponseError| {
        CliError::input(format!("{source}: {}", flags(&e.to_string())))
    };
    let started = Instant::now();
    let trace = Trace::new(cols.t_s, cols.coil_a, cols.detector).map_err(in_file)?;
    let options = AnalysisOptions {
        frequency_hz: a.frequency_hz,
        max_frequency_hz: a.max_frequency_hz,
        min_snr: a.min_snr,
        threads: a.threads,
    };
    let bode = analyse(&trace, &options).map_err(|e| match e {
        // Option errors name the flag, not the file.
        echolock_analysis::response::ResponseError::InvalidOption { .. } => {
            CliError::input(flags(&e.to_string()))
        }
        other => in_file(other),
    })?;
    let main = fit(&bode, method).map_err(in_file)?;
    let other_method = match method {
        FitMethod::Joint => FitMethod::Paper,
        FitMethod::Paper => FitMethod::Joint,
    };
    let other = fit(&bode, other_method).ok();
    let wall = started.elapsed().as_secs_f64();
    let mut v = response_file::to_json(&main, other.as_ref(), &bode, &cols.detector_unit, source);
    v["detector_column"] = json!(cols.detector_column);
    v["analysis_wall_seconds"] = num(Some(wall));
    Ok(FittedTrace {
        bode,
        main,
        other,
        detector_unit: cols.detector_unit,
        json: v,
    })
}

/// What [`fit_columns`] gives.
pub struct FittedTrace {
    /// Gain and phase at the harmonics.
    pub bode: BodeData,
    /// The fit by the chosen method.
    pub main: ResponseFit,
    /// The fit by the other method, if it converged.
    pub other: Option<ResponseFit>,
    /// The detector's unit.
    pub detector_unit: String,
    /// The response file (`--json`).
    pub json: serde_json::Value,
}

fn fit_method(a: &FitArgs) -> Result<FitMethod, CliError> {
    FitMethod::from_name(&a.method).ok_or_else(|| {
        CliError::input(format!(
            "--method = {}: must be `joint` or `paper`",
            a.method
        ))
    })
}

/// The trace file's columns, as `echolock response fit` reads them (`--trace`,
/// `--detector-column`).
pub fn read_columns(a: &FitArgs) -> Result<TraceColumns, CliError> {
    echolock_analysis::response::trace_file::read_trace(&a.trace, a.detector_column.as_deref())
        .map_err(|e| CliError::input(flags(&e.to_string())))
}

fn fit_trace(a: FitArgs) -> Result<(), CliError> {
    // The method's name is checked before the file is read.
    fit_method(&a)?;
    let cols = read_columns(&a)?;
    let FittedTrace {
        bode,
        main,
        other,
        detector_unit,
        json: v,
    } = fit_columns(&a.trace.display().to_string(), cols, &a)?;
    let mut written = Vec::new();
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))?;
        written.push(write_bode_csv(dir, &bode, &main)?);
        let p = dir.join("response.json");
        crate::files::write(
            &p,
            serde_json::to_string_pretty(&v).map_err(CliError::failure)? + "\n",
        )
        .map_err(|e| CliError::io(&p, e))?;
        written.push(p);
        if !a.no_figures {
            written.extend(plots::bode::bode_plot(&bode, &main, &detector_unit, dir)?);
        }
    }
    if a.json {
        say!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        print_summary(&main, other.as_ref(), &bode, &detector_unit);
        for p in written {
            say!("  wrote {}", p.display());
        }
    }
    Ok(())
}

fn print_summary(main: &ResponseFit, other: Option<&ResponseFit>, b: &BodeData, unit: &str) {
    let unit = if unit.is_empty() {
        "(detector unit)/A".to_string()
    } else {
        format!("{unit}/A")
    };
    say!(
        "{} segments of {} cycle(s), {} odd harmonics used ({} … {} Hz, SNR ≥ {})",
        b.segments,
        b.cycles_per_segment,
        b.used_count(),
        b.frequency_hz,
        b.used().last().map(|p| p.frequency_hz).unwrap_or(f64::NAN),
        b.min_snr
    );
    for f in std::iter::once(main).chain(other) {
        let r = &f.response;
        say!(
            "  {:5}: G = {} {unit}, f1 = {} Hz, f2 = {} Hz, τ = {} ms, χ²/dof = {:.3} (p = {:.3})",
            f.method.name(),
            pm(r.dc_gain, f.dc_gain_err),
            pm(r.f1_hz, f.f1_hz_err),
            pm(r.f2_hz, f.f2_hz_err),
            pm(r.tau_s * 1e3, f.tau_s_err * 1e3),
            f.chi2_per_dof(),
            f.p_value
        );
    }
    let l = &b.linearity;
    say!(
        "  linearity (rising against falling edges): Fisher χ² = {:.1} for {} dof (p = {:.3}), gain differs by ≤ {:.2} %, phase by ≤ {:.4} rad: {}",
        l.chi2,
        l.dof,
        l.p_value,
        100.0 * l.max_gain_difference_rel,
        l.max_phase_difference_rad,
        if l.consistent {
            "consistent with a linear response"
        } else {
            "NOT consistent with a linear response"
        }
    );
}

fn write_bode_csv(dir: &Path, b: &BodeData, f: &ResponseFit) -> Result<PathBuf, CliError> {
    let p = dir.join("bode.csv");
    let mut csv = CsvStream::create(
        &p,
        &[
            "frequency_hz",
            "harmonic",
            "used",
            "gain",
            "gain_err",
            "phase_rad",
            "phase_err_rad",
            "re",
            "im",
            "re_err",
            "im_err",
            "snr",
            "coil_amplitude_a",
            "detector_amplitude",
            "rising_gain",
            "rising_phase_rad",
            "falling_gain",
            "falling_phase_rad",
            "fit_gain",
            "fit_phase_rad",
        ],
    )
    .map_err(|e| CliError::io(&p, e))?;
    for q in &b.points {
        let model = f.response.phase_rad(q.frequency_hz);
        let unwrap = |x: f64| model + echolock_analysis::response::fit::wrap_rad(x - model);
        csv.row(&[
            q.frequency_hz,
            q.harmonic as f64,
            q.used as u8 as f64,
            q.gain,
            q.gain_err,
            unwrap(q.phase_rad),
            q.phase_err_rad,
            q.ratio.mean.re,
            q.ratio.mean.im,
            q.ratio.var_re.sqrt(),
            q.ratio.var_im.sqrt(),
            q.snr,
            q.coil_amplitude_a,
            q.detector_amplitude,
            q.rising.norm(),
            unwrap(q.rising.arg()),
            q.falling.norm(),
            unwrap(q.falling.arg()),
            f.response.gain(q.frequency_hz),
            model,
        ])
        .map_err(|e| CliError::io(&p, e))?;
    }
    csv.finish().map_err(|e| CliError::io(&p, e))
}
