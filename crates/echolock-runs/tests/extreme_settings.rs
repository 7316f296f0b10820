//! Issue 18: every setting of the configuration at the extremes of what a file can hold
//! (0, ±1, ±1e-300, ±1e300, ±inf, NaN, its default × 1e±6; integers 0, 1 and the largest)
//! either runs correctly — every detector sample and every estimate finite, in the closed
//! loop, the open loop, the four-point method and the square-wave response measurement —
//! or is refused on one line that names the key the file gave (`[section] key`, never a
//! derived setting), the value and what is allowed. None panics.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_runs::closed_loop::{LoopSample, Observer, run_closed_loop};
use echolock_runs::config_file::parse;
use echolock_runs::four_point::{Calibration, FourPointObserver, FourPointSample, run_four_point};
use echolock_runs::open_loop::run_open_loop;
use echolock_runs::response::run_square_wave;
use echolock_runs::{Config, ConfigError};
use toml::Value;

/// The short runs every case starts from (the keys under test replace these).
const BASE: &str = "
[run]
duration_s = 10.0
[calibration]
duration_s = 10.0
[response]
cycles = 4
settle_s = 0.5
";

/// Runs longer than this many samples are only validated (their settings are checked at
/// the other values).
const MAX_SAMPLES: f64 = 2.0e5;

/// Every leaf key of the default configuration with its default value, and the optional
/// keys a file may add.
fn leaf_keys() -> Vec<(String, Value)> {
    fn walk(prefix: &str, v: &Value, out: &mut Vec<(String, Value)>) {
        match v {
            Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&key, v, out);
                }
            }
            other => out.push((prefix.to_string(), other.clone())),
        }
    }
    let mut out = Vec::new();
    walk("", &Value::try_from(Config::default()).unwrap(), &mut out);
    for optional in [
        "response.settle_s",
        "four_point.base_current_a",
        "sample.vanish_start_s",
        "sample.vanish_duration_s",
    ] {
        if !out.iter().any(|(k, _)| k == optional) {
            out.push((optional.to_string(), Value::Float(1.0)));
        }
    }
    out
}

/// The extreme values of a key (TOML text).
fn extremes(default: &Value) -> Vec<String> {
    match default {
        Value::Float(d) => {
            let mut v: Vec<String> = [
                "0.0", "-1.0", "1.0", "1e-300", "-1e-300", "1e300", "-1e300", "inf", "-inf", "nan",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            if *d != 0.0 {
                v.push(format!("{:e}", d * 1e6));
                v.push(format!("{:e}", d * 1e-6));
                v.push(format!("{:e}", -d));
            }
            v
        }
        Value::Integer(_) => ["0", "1", "2", "4294967295", "9223372036854775807", "-1"]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        Value::Boolean(_) => vec!["true".into(), "false".into()],
        Value::Array(_) => [
            "[]",
            "[1.0]",
            "[0.0, 1e300]",
            "[1e-300, 1.0]",
            "[0.5, 1.0, 1.5]",
            "[nan, 1.0]",
            "[1.0, inf]",
            "[-1.0, 1.0]",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        _ => Vec::new(),
    }
}

/// The configuration text of `key = value` over [`BASE`], with what the key needs to
/// matter (a schedule's kind, the quasi-elastic model, the other half of a pair).
fn case_text(key: &str, value: &str) -> String {
    let mut root: toml::Table = toml::from_str(BASE).unwrap();
    let mut extra = String::new();
    match key {
        k if k.starts_with("beam.schedule.") && k != "beam.schedule.kind" => {
            let kind = if k.ends_with("times_s") || k.ends_with("energies_mev") {
                "table"
            } else {
                "nozzle-ramp"
            };
            extra.push_str(&format!("beam.schedule.kind = \"{kind}\"\n"));
            if k.ends_with("times_s") {
                extra.push_str("beam.schedule.energies_mev = [8.0, 9.0]\n");
            } else if k.ends_with("energies_mev") {
                extra.push_str("beam.schedule.times_s = [0.0, 5.0]\n");
            }
        }
        "sample.spin_echo_time_ps" | "sample.lifetime_ps" => {
            extra.push_str("sample.model = \"quasi-elastic\"\n");
        }
        "sample.vanish_start_s" => extra.push_str("sample.vanish_duration_s = 2.0\n"),
        "sample.vanish_duration_s" => extra.push_str("sample.vanish_start_s = 2.0\n"),
        "beam.wavelength_table_rel" => {
            extra.push_str("beam.wavelength_table_density = [1.0, 2.0]\n");
        }
        "beam.wavelength_table_density" => {
            extra.push_str("beam.wavelength_table_rel = [0.9, 1.1]\n");
        }
        _ => {}
    }
    let line = format!("{key} = {value}\n{extra}");
    let patch: toml::Table = toml::from_str(&line).unwrap();
    fn merge(base: &mut toml::Table, over: toml::Table) {
        for (k, v) in over {
            match (base.get_mut(&k), v) {
                (Some(Value::Table(b)), Value::Table(o)) => merge(b, o),
                (_, v) => {
                    base.insert(k, v);
                }
            }
        }
    }
    merge(&mut root, patch);
    toml::to_string(&root).unwrap()
}

/// Detector samples seen by a run: the first non-finite one, if any.
#[derive(Default)]
struct Samples {
    bad: Option<(f64, f64)>,
}

impl Samples {
    fn see(&mut self, t_s: f64, detector_a: f64, coil_a: f64) {
        if self.bad.is_none() && !(detector_a.is_finite() && coil_a.is_finite()) {
            self.bad = Some((t_s, detector_a));
        }
    }
}

impl Observer for Samples {
    fn sample(&mut self, s: &LoopSample) {
        self.see(s.t_s, s.detector_a, s.coil_a);
    }
}

impl FourPointObserver for Samples {
    fn sample(&mut self, s: &FourPointSample) {
        self.see(s.t_s, s.detector_a, s.coil_a);
    }
}

/// A message is short: one line, no number written out to hundreds of digits.
fn short(line: &str) -> bool {
    let mut digits = 0;
    for c in line.chars() {
        digits = if c.is_ascii_digit() { digits + 1 } else { 0 };
        if digits > 24 {
            return false;
        }
    }
    !line.contains('\n') && line.len() <= 600
}

/// A refusal is one line naming a key of the file (or none, a run stopped by the guard).
fn check_refusal(keys: &[String], what: &str, e: &ConfigError) -> Result<(), String> {
    let line = e.to_string();
    if !short(&line) {
        return Err(format!("{what}: refused on more than a short line: {line}"));
    }
    if !(keys.contains(&e.key) || e.key.is_empty()) {
        return Err(format!("{what}: refused under a key no file has: {line}"));
    }
    Ok(())
}

fn finite_all(what: &str, values: &[(&str, f64)]) -> Result<(), String> {
    for (name, v) in values {
        if !v.is_finite() {
            return Err(format!("{what}: {name} = {v}"));
        }
    }
    Ok(())
}

/// Every run of the configuration: Ok when each is finite or refused cleanly; Ok(false)
/// when the runs are too long to do here.
fn run_all(keys: &[String], what: &str, c: &Config) -> Result<bool, String> {
    let fs = c.run.sample_rate_hz;
    let long = c.run.duration_s * fs > MAX_SAMPLES
        || (c.calibration.duration_s + c.run.duration_s) * fs > MAX_SAMPLES
        || c.response.sample_rate_hz / c.response.frequency_hz * f64::from(c.response.cycles)
            > MAX_SAMPLES
        || c.response.settle_s.unwrap_or(0.0) * c.response.sample_rate_hz > MAX_SAMPLES;
    if long {
        return Ok(false);
    }
    // Closed loop, every sample observed.
    let mut obs = Samples::default();
    match run_closed_loop(c, None, &mut obs) {
        Ok(s) => {
            if let Some((t, y)) = obs.bad {
                return Err(format!("{what}: closed loop: detector {y} at t = {t} s"));
            }
            finite_all(
                &format!("{what}: closed loop"),
                &[
                    ("perfect_amplitude_a", s.perfect_amplitude_a),
                    ("final_amplitude_a", s.final_amplitude_a),
                    ("true_polarisation", s.true_polarisation),
                    ("true_phase_rad", s.true_phase_rad),
                ],
            )?;
            if s.quarter_periods > 0 {
                finite_all(
                    &format!("{what}: closed loop"),
                    &[
                        ("polarisation", s.polarisation),
                        ("polarisation_uncertainty", s.polarisation_uncertainty),
                        ("phase_rad", s.phase_rad),
                        ("phase_uncertainty_rad", s.phase_uncertainty_rad),
                    ],
                )?;
            }
        }
        Err(e) => check_refusal(keys, &format!("{what}: closed loop"), &e)?,
    }
    // Open loop at the perfect amplitude (the command's default).
    let a0 = match c.new_instrument() {
        Ok(i) => i.perfect_amplitude_a(),
        Err(e) => return check_refusal(keys, &format!("{what}: instrument"), &e).map(|()| true),
    };
    if a0.is_finite() && a0 > 0.0 && a0 <= c.coil_driver.current_limit_a {
        let mut obs = Samples::default();
        match run_open_loop(
            c,
            a0,
            c.run.duration_s,
            |s| obs.see(s.t_s, s.detector_a, s.coil_a),
            |_| {},
        ) {
            Ok(s) => {
                if let Some((t, y)) = obs.bad {
                    return Err(format!("{what}: open loop: detector {y} at t = {t} s"));
                }
                for (k, h) in s.harmonics.iter().enumerate() {
                    finite_all(
                        &format!("{what}: open loop"),
                        &[(&format!("harmonic {k}"), h.norm())],
                    )?;
                }
            }
            Err(e) => check_refusal(keys, &format!("{what}: open loop"), &e)?,
        }
    }
    // The four-point method with its calibration scan.
    let mut obs = Samples::default();
    match run_four_point(c, Calibration::Scan, &mut obs) {
        Ok(s) => {
            if let Some((t, y)) = obs.bad {
                return Err(format!("{what}: four-point: detector {y} at t = {t} s"));
            }
            if !s.sets.is_empty() {
                finite_all(
                    &format!("{what}: four-point"),
                    &[
                        ("polarisation", s.polarisation),
                        ("phase_rad", s.phase_rad),
                        ("reported_polarisation_err", s.reported_polarisation_err),
                        ("reported_phase_err_rad", s.reported_phase_err_rad),
                        ("omega_p_rad_per_a", s.omega_p_rad_per_a),
                    ],
                )?;
            }
        }
        Err(e) => check_refusal(keys, &format!("{what}: four-point"), &e)?,
    }
    // The square-wave response measurement.
    let mut bad = None;
    match run_square_wave(
        c,
        |s| {
            if bad.is_none() && !(s.detector_v.is_finite() && s.coil_a.is_finite()) {
                bad = Some((s.t_s, s.detector_v));
            }
        },
        |_| {},
    ) {
        Ok(s) => {
            if let Some((t, y)) = bad {
                return Err(format!("{what}: response: detector {y} V at t = {t} s"));
            }
            finite_all(
                &format!("{what}: response"),
                &[
                    ("tangent_gain_v_per_a", s.tangent_gain_v_per_a),
                    ("secant_gain_v_per_a", s.secant_gain_v_per_a),
                ],
            )?;
        }
        Err(e) => check_refusal(keys, &format!("{what}: response"), &e)?,
    }
    Ok(true)
}

#[test]
fn every_setting_at_its_extremes_runs_finite_or_is_refused_under_its_key() {
    let leaves = leaf_keys();
    let keys: Vec<String> = leaves.iter().map(|(k, _)| k.clone()).collect();
    let mut failures = Vec::new();
    let (mut accepted, mut refused, mut long) = (0, 0, Vec::new());
    for (key, default) in &leaves {
        for value in extremes(default) {
            let what = format!("{key} = {value}");
            let text = case_text(key, &value);
            let outcome = std::panic::catch_unwind(|| match parse(&text, "x.toml", "paper") {
                Err(e) => {
                    let line = e.to_string();
                    let named = e
                        .key
                        .as_deref()
                        .map(|k| keys.iter().any(|x| x == k) || k == "preset")
                        .unwrap_or(false);
                    if !short(&line) || !named {
                        Err(format!("{what}: refusal: {line}"))
                    } else {
                        Ok(None)
                    }
                }
                Ok(c) => run_all(&keys, &what, &c).map(Some),
            });
            match outcome {
                Ok(Ok(Some(false))) => long.push(what),
                Ok(Ok(Some(true))) => {
                    accepted += 1;
                    if std::env::var_os("EXTREMES_LIST").is_some() {
                        eprintln!("accepted: {what}");
                    }
                }
                Ok(Ok(None)) => refused += 1,
                Ok(Err(f)) => failures.push(f),
                Err(_) => failures.push(format!("{what}: panicked")),
            }
        }
    }
    eprintln!(
        "{accepted} accepted and run, {refused} refused; accepted but too long to run here: {}",
        long.join(", ")
    );
    assert!(accepted > 200 && refused > 400, "{accepted} {refused}");
    // The README's counts: the table of cases is fixed and every outcome deterministic, so
    // exactly (a key added or a range changed moves them: update the README with them).
    assert_eq!(
        (accepted, refused, long.len()),
        (224, 676, 2),
        "accepted, refused, too long (the README's figures)"
    );
    // None used more than 1 GB: this process's peak resident memory (Linux).
    if let Ok(status) = std::fs::read_to_string("/proc/self/status") {
        let kb: u64 = status
            .lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .unwrap();
        eprintln!("peak RSS {:.1} MB", kb as f64 / 1e3);
        assert!(kb < 1_000_000, "peak RSS {kb} kB");
    }
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
