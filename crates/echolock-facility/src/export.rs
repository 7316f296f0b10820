//! Readers for the Cambridge facility's exports (data README, "Layout"): the raw four-point
//! readings `dy/<name>_raw.csv` with their JSON sidecar `dy/<name>.json`, the facility's
//! per-loop results `_facility.csv` and loop means `_facility_mean.csv`, and calibration
//! scans `calib/*_scan.csv`.
//!
//! The readers are strict and say exactly what is wrong, on one line, naming the file, the
//! line and the column or JSON field:
//!
//! ```text
//! ASSA_dy019253_raw.csv:17: 12 columns, expected 13 (as in the header)
//! ASSA_dy019253_raw.csv:5: `n3_A` = "abc": not a number
//! ASSA_dy019253_raw.csv:9: `I2_A` = NaN: phase-coil currents must be finite
//! ASSA_dy019253.json: `npoints` = 131: does not match ASSA_dy019253_raw.csv (130 points)
//! ```
//!
//! Nothing depends on the particular files shipped: the number of phase-coil points per set
//! is taken from the header (`I1_A … IN_A`, `n1_A … nN_A`), any PSU name, tilt and loop count
//! is accepted, and a truncated last loop is kept.

use crate::reduction::{BeamCalibration, DyLoop, DyMeasurement, FacilityValues, RawSet};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// A problem with a facility file, ready to print on one line.
#[derive(Clone, Debug, PartialEq)]
pub struct FacilityError {
    /// The file (as given).
    pub file: String,
    /// 1-based line, for text files.
    pub line: Option<u64>,
    /// Column, JSON field or MATLAB field path.
    pub field: Option<String>,
    /// What is wrong and what is allowed.
    pub message: String,
}

impl FacilityError {
    /// A problem in `file`.
    pub fn new(file: &Path, message: impl ToString) -> Self {
        FacilityError {
            file: file.display().to_string(),
            line: None,
            field: None,
            message: message.to_string(),
        }
    }

    /// At a line.
    pub fn at_line(mut self, line: u64) -> Self {
        self.line = Some(line);
        self
    }

    /// In a column or field.
    pub fn in_field(mut self, field: impl ToString) -> Self {
        self.field = Some(field.to_string());
        self
    }
}

impl std::fmt::Display for FacilityError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
        }
        write!(f, ": ")?;
        if let Some(k) = &self.field {
            write!(f, "`{k}` ")?;
        }
        let msg: String = self
            .message
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ");
        write!(f, "{msg}")
    }
}

impl std::error::Error for FacilityError {}

/// A calibration scan: detector current against a coil current.
#[derive(Clone, Debug, PartialEq)]
pub struct Scan {
    /// Coil currents (A).
    pub currents_a: Vec<f64>,
    /// Detector currents (A).
    pub detector_a: Vec<f64>,
}

/// Rows of a CSV file (cells borrowed from the text) with their 1-based line numbers.
struct Table<'t> {
    header: Vec<String>,
    rows: Vec<(u64, Vec<&'t str>)>,
}

/// A CSV or JSON file's text. Parsed, a byte of text takes at most
/// [`TEXT_EXPANSION`] bytes (a one-byte cell is a 16-byte slice and an 8-byte number), so
/// the file may be at most the memory limit over that ([`crate::limits`]).
fn read_text(path: &Path) -> Result<String, FacilityError> {
    crate::limits::read_text(path, TEXT_EXPANSION).map_err(|e| FacilityError::new(path, e))
}

/// How many bytes of memory a byte of CSV or JSON text may take once parsed.
pub const TEXT_EXPANSION: usize = 32;

fn split_table<'t>(path: &Path, text: &'t str) -> Result<Table<'t>, FacilityError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let header = match lines.next() {
        Some((_, h)) => h
            .trim_start_matches('\u{feff}')
            .split(',')
            .map(|s| s.trim().to_string())
            .collect(),
        None => {
            return Err(FacilityError::new(
                path,
                "empty file: expected a header line",
            ));
        }
    };
    let rows = lines
        .map(|(i, l)| (i as u64 + 1, l.split(',').map(str::trim).collect()))
        .collect();
    Ok(Table { header, rows })
}

fn check_columns(
    path: &Path,
    table: &Table,
    check: impl Fn(&[String]) -> Result<(), String>,
) -> Result<(), FacilityError> {
    check(&table.header).map_err(|m| FacilityError::new(path, m).at_line(1))?;
    for (line, r) in &table.rows {
        if r.len() != table.header.len() {
            return Err(FacilityError::new(
                path,
                format!(
                    "{} columns, expected {} (as in the header)",
                    r.len(),
                    table.header.len()
                ),
            )
            .at_line(*line));
        }
    }
    Ok(())
}

fn number(path: &Path, line: u64, column: &str, cell: &str) -> Result<f64, FacilityError> {
    cell.parse::<f64>().map_err(|_| {
        FacilityError::new(path, format!("= {cell:?}: not a number"))
            .at_line(line)
            .in_field(column)
    })
}

fn finite(
    path: &Path,
    line: u64,
    column: &str,
    cell: &str,
    what: &str,
) -> Result<f64, FacilityError> {
    let v = number(path, line, column, cell)?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(
            FacilityError::new(path, format!("= {v}: {what} must be finite"))
                .at_line(line)
                .in_field(column),
        )
    }
}

fn index(path: &Path, line: u64, column: &str, cell: &str) -> Result<usize, FacilityError> {
    match cell.parse::<usize>() {
        Ok(v) if v >= 1 => Ok(v),
        _ => Err(
            FacilityError::new(path, format!("= {cell:?}: must be a whole number ≥ 1"))
                .at_line(line)
                .in_field(column),
        ),
    }
}

fn expect_header(header: &[String], expected: &[&str]) -> Result<(), String> {
    if header.len() != expected.len() {
        return Err(format!(
            "header has {} columns, expected {}: {}",
            header.len(),
            expected.len(),
            expected.join(",")
        ));
    }
    for (k, (h, e)) in header.iter().zip(expected).enumerate() {
        if h != e {
            return Err(format!("column {} is `{h}`, expected `{e}`", k + 1));
        }
    }
    Ok(())
}

/// The column names of a raw file with `n` phase-coil points per set.
fn raw_header(n: usize) -> Vec<String> {
    let mut h: Vec<String> = ["loop", "point", "ibase_A", "setime_ps"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    h.extend((1..=n).map(|k| format!("I{k}_A")));
    h.extend((1..=n).map(|k| format!("n{k}_A")));
    h.push("bkg_A".into());
    h
}

/// The raw readings of a `dy/<name>_raw.csv` file, before the metadata is applied.
#[derive(Clone, Debug, PartialEq)]
pub struct RawFile {
    /// Base current per point (A).
    pub ibase_a: Vec<f64>,
    /// Spin-echo time per point (ps; NaN where not stored).
    pub setime_ps: Vec<f64>,
    /// Loops in order.
    pub loops: Vec<DyLoop>,
    /// 1-based line of each loop's first row (for messages).
    pub loop_lines: Vec<u64>,
}

/// Read `dy/<name>_raw.csv`.
pub fn read_raw_csv(path: &Path) -> Result<RawFile, FacilityError> {
    let text = read_text(path)?;
    let t = split_table(path, &text)?;
    let ncols = t.header.len();
    if ncols < 4 + 2 * 3 + 1 || (ncols - 5) % 2 != 0 {
        return Err(FacilityError::new(
            path,
            format!(
                "header has {ncols} columns: expected loop,point,ibase_A,setime_ps, I1_A…IN_A, n1_A…nN_A, bkg_A with N ≥ 3"
            ),
        )
        .at_line(1));
    }
    let n = (ncols - 5) / 2;
    let expected = raw_header(n);
    let expected_ref: Vec<&str> = expected.iter().map(|s| s.as_str()).collect();
    check_columns(path, &t, |h| expect_header(h, &expected_ref))?;
    if t.rows.is_empty() {
        return Err(FacilityError::new(path, "no data rows"));
    }
    let mut loops: Vec<DyLoop> = Vec::new();
    let mut loop_lines = Vec::new();
    let mut ibase: Vec<f64> = Vec::new();
    let mut setime: Vec<f64> = Vec::new();
    for (line, r) in &t.rows {
        let line = *line;
        let lp = index(path, line, "loop", r[0])?;
        let pt = index(path, line, "point", r[1])?;
        let ib = finite(path, line, "ibase_A", r[2], "the base current")?;
        let se = number(path, line, "setime_ps", r[3])?;
        let mut currents = Vec::with_capacity(n);
        let mut readings = Vec::with_capacity(n);
        for k in 0..n {
            currents.push(finite(
                path,
                line,
                &expected[4 + k],
                r[4 + k],
                "phase-coil currents",
            )?);
        }
        for k in 0..n {
            readings.push(finite(
                path,
                line,
                &expected[4 + n + k],
                r[4 + n + k],
                "detector readings",
            )?);
        }
        let bkg = finite(path, line, "bkg_A", r[4 + 2 * n], "the background")?;
        // Loops in order 1, 2, …; points in order 1, 2, … within each loop.
        if lp == loops.len() + 1 {
            if pt != 1 {
                return Err(FacilityError::new(
                    path,
                    format!("= {pt}: loop {lp} must start at point 1"),
                )
                .at_line(line)
                .in_field("point"));
            }
            loops.push(DyLoop {
                background_a: bkg,
                sets: Vec::new(),
            });
            loop_lines.push(line);
        } else if lp != loops.len() {
            return Err(FacilityError::new(
                path,
                format!(
                    "= {lp}: rows must be in loop order (expected {} or {})",
                    loops.len().max(1),
                    loops.len() + 1
                ),
            )
            .at_line(line)
            .in_field("loop"));
        }
        let Some(current) = loops.last_mut() else {
            return Err(FacilityError::new(path, "no loop").at_line(line));
        };
        if pt != current.sets.len() + 1 {
            return Err(FacilityError::new(
                path,
                format!(
                    "= {pt}: points must run 1, 2, … within a loop (expected {})",
                    current.sets.len() + 1
                ),
            )
            .at_line(line)
            .in_field("point"));
        }
        if bkg.to_bits() != current.background_a.to_bits() {
            return Err(FacilityError::new(
                path,
                format!(
                    "= {bkg}: the background must be constant within a loop (loop {lp} started with {})",
                    current.background_a
                ),
            )
            .at_line(line)
            .in_field("bkg_A"));
        }
        if pt > ibase.len() {
            ibase.push(ib);
            setime.push(se);
        } else if ibase[pt - 1].to_bits() != ib.to_bits() {
            return Err(FacilityError::new(
                path,
                format!(
                    "= {ib}: point {pt} has ibase {} in an earlier loop; ibase is per point",
                    ibase[pt - 1]
                ),
            )
            .at_line(line)
            .in_field("ibase_A"));
        }
        current.sets.push(RawSet {
            currents_a: currents,
            readings_a: readings,
        });
    }
    // Every loop but the last must be complete.
    for (k, l) in loops.iter().enumerate().take(loops.len().saturating_sub(1)) {
        if l.sets.len() != ibase.len() {
            return Err(FacilityError::new(
                path,
                format!(
                    "loop {} has {} points but loop 1 has {}; only the last loop may be incomplete",
                    k + 1,
                    l.sets.len(),
                    ibase.len()
                ),
            )
            .at_line(loop_lines[k]));
        }
    }
    Ok(RawFile {
        ibase_a: ibase,
        setime_ps: setime,
        loops,
        loop_lines,
    })
}

/// Read `dy/<name>_facility.csv`: the facility's values per loop and point.
pub fn read_facility_csv(path: &Path) -> Result<Vec<Vec<FacilityValues>>, FacilityError> {
    let text = read_text(path)?;
    let t = split_table(path, &text)?;
    let cols = ["loop", "point", "A", "B", "C", "Preal", "Pimag", "Pmag"];
    check_columns(path, &t, |h| expect_header(h, &cols))?;
    let mut out: Vec<Vec<FacilityValues>> = Vec::new();
    for (line, r) in &t.rows {
        let lp = index(path, *line, "loop", r[0])?;
        let pt = index(path, *line, "point", r[1])?;
        let mut v = [0.0; 6];
        for k in 0..6 {
            v[k] = number(path, *line, cols[2 + k], r[2 + k])?;
        }
        if lp == out.len() + 1 {
            out.push(Vec::new());
        }
        let ok = lp == out.len() && out.last().is_some_and(|l| l.len() + 1 == pt);
        if !ok {
            return Err(FacilityError::new(
                path,
                "rows must run loop by loop, points 1, 2, … within each loop",
            )
            .at_line(*line));
        }
        if let Some(l) = out.last_mut() {
            l.push(FacilityValues {
                a: v[0],
                b: v[1],
                c: v[2],
                preal: v[3],
                pimag: v[4],
                pmag: v[5],
            });
        }
    }
    Ok(out)
}

/// One row of `dy/<name>_facility_mean.csv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FacilityMean {
    /// 1-based point.
    pub point: usize,
    /// Base current (A).
    pub ibase_a: f64,
    /// The facility's loop means.
    pub values: FacilityValues,
}

/// Read `dy/<name>_facility_mean.csv`.
pub fn read_facility_mean_csv(path: &Path) -> Result<Vec<FacilityMean>, FacilityError> {
    let text = read_text(path)?;
    let t = split_table(path, &text)?;
    let cols = ["point", "ibase_A", "A", "B", "C", "Preal", "Pimag", "Pmag"];
    check_columns(path, &t, |h| expect_header(h, &cols))?;
    t.rows
        .iter()
        .map(|(line, r)| {
            let point = index(path, *line, "point", r[0])?;
            let ibase_a = number(path, *line, "ibase_A", r[1])?;
            let mut v = [0.0; 6];
            for k in 0..6 {
                v[k] = number(path, *line, cols[2 + k], r[2 + k])?;
            }
            Ok(FacilityMean {
                point,
                ibase_a,
                values: FacilityValues {
                    a: v[0],
                    b: v[1],
                    c: v[2],
                    preal: v[3],
                    pimag: v[4],
                    pmag: v[5],
                },
            })
        })
        .collect()
}

/// Read a calibration scan `I_A,detector_A` (the data folder's `calib/*_scan.csv`).
pub fn read_scan_csv(path: &Path) -> Result<Scan, FacilityError> {
    let text = read_text(path)?;
    let t = split_table(path, &text)?;
    check_columns(path, &t, |h| expect_header(h, &["I_A", "detector_A"]))?;
    let mut s = Scan {
        currents_a: Vec::with_capacity(t.rows.len()),
        detector_a: Vec::with_capacity(t.rows.len()),
    };
    for (line, r) in &t.rows {
        s.currents_a
            .push(finite(path, *line, "I_A", r[0], "currents")?);
        s.detector_a.push(finite(
            path,
            *line,
            "detector_A",
            r[1],
            "detector readings",
        )?);
    }
    if s.currents_a.is_empty() {
        return Err(FacilityError::new(path, "no data rows"));
    }
    Ok(s)
}

/// The JSON sidecar `dy/<name>.json`, reduced to what the four-point reduction needs and
/// what can be checked against the raw file.
#[derive(Clone, Debug, PartialEq)]
pub struct DyMeta {
    /// Export name.
    pub name: String,
    /// PSU name.
    pub psu: String,
    /// Tilt (degrees).
    pub tilt_deg: f64,
    /// Loops the measurement was set up for.
    pub numloops: usize,
    /// Loops in the file, if stated.
    pub loops_present: Option<usize>,
    /// Points per loop.
    pub npoints: usize,
    /// Background of each loop (A).
    pub loop_bkg_a: Vec<f64>,
    /// Beam calibration.
    pub beam: BeamCalibration,
    /// Beam energy stated with the calibration (meV), if any.
    pub e0_mev: Option<f64>,
    /// `phasecoil.wratio`.
    pub wratio: f64,
    /// `phasecoil.smpsufreq_rad_per_A`, `PCfreq_rad_per_A`, if given.
    pub smpsufreq_pcfreq: Option<(f64, f64)>,
    /// Sepoint polynomial, highest power first.
    pub poly_coeff: Vec<f64>,
    /// Stored Ωp, σp (cross-checked).
    pub omegap_sigmap: Option<(f64, f64)>,
    /// Stored first current `Is` and phase step (cross-checked).
    pub is_step: Option<(f64, f64)>,
    /// Name of the facility results file, if any.
    pub facility_file: Option<String>,
}

fn get<'a>(path: &Path, root: &'a Value, dotted: &str) -> Result<&'a Value, FacilityError> {
    let mut v = root;
    for part in dotted.split('.') {
        v = v
            .get(part)
            .ok_or_else(|| FacilityError::new(path, "is missing").in_field(dotted))?;
    }
    Ok(v)
}

fn opt<'a>(root: &'a Value, dotted: &str) -> Option<&'a Value> {
    let mut v = root;
    for part in dotted.split('.') {
        v = v.get(part)?;
    }
    (!v.is_null()).then_some(v)
}

fn json_number(path: &Path, v: &Value, dotted: &str) -> Result<f64, FacilityError> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x),
        _ => Err(
            FacilityError::new(path, format!("= {v}: must be a finite number")).in_field(dotted),
        ),
    }
}

fn json_count(path: &Path, v: &Value, dotted: &str) -> Result<usize, FacilityError> {
    match v.as_u64() {
        Some(x) if x >= 1 => Ok(x as usize),
        _ => Err(
            FacilityError::new(path, format!("= {v}: must be a whole number ≥ 1")).in_field(dotted),
        ),
    }
}

fn json_numbers(path: &Path, v: &Value, dotted: &str) -> Result<Vec<f64>, FacilityError> {
    let arr = v.as_array().ok_or_else(|| {
        FacilityError::new(path, format!("= {v}: must be an array of numbers")).in_field(dotted)
    })?;
    arr.iter()
        .enumerate()
        .map(|(k, x)| json_number(path, x, &format!("{dotted}[{k}]")))
        .collect()
}

/// Read the JSON sidecar `dy/<name>.json`.
pub fn read_dy_meta(path: &Path) -> Result<DyMeta, FacilityError> {
    let text = read_text(path)?;
    let root: Value = serde_json::from_str(&text).map_err(|e| {
        FacilityError::new(path, format!("not valid JSON: {e}")).at_line(e.line() as u64)
    })?;
    let s = |dotted: &str| -> Result<String, FacilityError> {
        let v = get(path, &root, dotted)?;
        v.as_str().map(str::to_string).ok_or_else(|| {
            FacilityError::new(path, format!("= {v}: must be a string")).in_field(dotted)
        })
    };
    let f = |dotted: &str| -> Result<f64, FacilityError> {
        json_number(path, get(path, &root, dotted)?, dotted)
    };
    let optf = |dotted: &str| -> Result<Option<f64>, FacilityError> {
        opt(&root, dotted)
            .map(|v| json_number(path, v, dotted))
            .transpose()
    };
    let name = opt(&root, "export_name")
        .and_then(|v| v.as_str())
        .map(str::to_string)
        .unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        });
    let numloops = json_count(path, get(path, &root, "numloops")?, "numloops")?;
    let loops_present = opt(&root, "loops_present")
        .map(|v| json_count(path, v, "loops_present"))
        .transpose()?;
    let npoints = json_count(path, get(path, &root, "npoints")?, "npoints")?;
    let smpsufreq_pcfreq = match (
        optf("phasecoil.smpsufreq_rad_per_A")?,
        optf("phasecoil.PCfreq_rad_per_A")?,
    ) {
        (Some(a), Some(b)) => Some((a, b)),
        _ => None,
    };
    let omegap_sigmap = match (
        optf("four_point.omegap_rad_per_A")?,
        optf("four_point.sigmap_A")?,
    ) {
        (Some(a), Some(b)) => Some((a, b)),
        _ => None,
    };
    let is_step = match (optf("four_point.Is_A")?, optf("four_point.phase_step_A")?) {
        (Some(a), Some(b)) => Some((a, b)),
        _ => None,
    };
    Ok(DyMeta {
        name,
        psu: s("psu")?,
        tilt_deg: f("tilt_deg")?,
        numloops,
        loops_present,
        npoints,
        loop_bkg_a: json_numbers(path, get(path, &root, "loop_bkg_A")?, "loop_bkg_A")?,
        beam: BeamCalibration {
            omega0_rad_per_a: f("beam.omega0_rad_per_A")?,
            sigma_a: f("beam.sigma_A")?,
        },
        e0_mev: optf("beam.E0_meV")?,
        wratio: f("phasecoil.wratio")?,
        smpsufreq_pcfreq,
        poly_coeff: json_numbers(
            path,
            get(path, &root, "four_point.poly_coeff_highest_first")?,
            "four_point.poly_coeff_highest_first",
        )?,
        omegap_sigmap,
        is_step,
        facility_file: opt(&root, "files.facility")
            .and_then(|v| v.as_str())
            .map(str::to_string),
    })
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs())
}

/// Check the metadata against the raw file and combine them. Every disagreement is an error
/// naming the JSON field.
pub fn combine(
    meta_path: &Path,
    meta: &DyMeta,
    raw_path: &Path,
    raw: RawFile,
) -> Result<DyMeasurement, FacilityError> {
    let raw_name = raw_path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mismatch = |field: &str, value: String, found: String| {
        FacilityError::new(
            meta_path,
            format!("= {value}: does not match {raw_name} ({found})"),
        )
        .in_field(field)
    };
    if raw.ibase_a.len() != meta.npoints {
        return Err(mismatch(
            "npoints",
            meta.npoints.to_string(),
            format!("{} points", raw.ibase_a.len()),
        ));
    }
    let present = meta.loops_present.unwrap_or(meta.numloops);
    if raw.loops.len() != present {
        return Err(mismatch(
            if meta.loops_present.is_some() {
                "loops_present"
            } else {
                "numloops"
            },
            present.to_string(),
            format!("{} loops", raw.loops.len()),
        ));
    }
    if present > meta.numloops {
        return Err(FacilityError::new(
            meta_path,
            format!(
                "= {present}: more loops present than numloops = {}",
                meta.numloops
            ),
        )
        .in_field("loops_present"));
    }
    if meta.loop_bkg_a.len() < raw.loops.len() {
        return Err(mismatch(
            "loop_bkg_A",
            format!("{} values", meta.loop_bkg_a.len()),
            format!("{} loops", raw.loops.len()),
        ));
    }
    for (k, (l, &b)) in raw.loops.iter().zip(&meta.loop_bkg_a).enumerate() {
        if !close(l.background_a, b, 1e-12) {
            return Err(mismatch(
                &format!("loop_bkg_A[{k}]"),
                b.to_string(),
                format!("bkg_A = {} in loop {}", l.background_a, k + 1),
            ));
        }
    }
    let omegap = meta.beam.omega0_rad_per_a / meta.wratio;
    let sigmap = meta.beam.sigma_a * meta.wratio;
    if let Some((wp, sp)) = meta.omegap_sigmap {
        if !close(wp, omegap, 1e-12) {
            return Err(FacilityError::new(
                meta_path,
                format!(
                    "= {wp}: does not match beam.omega0_rad_per_A / phasecoil.wratio = {omegap}"
                ),
            )
            .in_field("four_point.omegap_rad_per_A"));
        }
        if !close(sp, sigmap, 1e-12) {
            return Err(FacilityError::new(
                meta_path,
                format!("= {sp}: does not match beam.sigma_A · phasecoil.wratio = {sigmap}"),
            )
            .in_field("four_point.sigmap_A"));
        }
    }
    if let Some((a, b)) = meta.smpsufreq_pcfreq {
        if !close(a / b, meta.wratio, 1e-12) {
            return Err(FacilityError::new(
                meta_path,
                format!(
                    "= {}: does not match smpsufreq_rad_per_A / PCfreq_rad_per_A = {}",
                    meta.wratio,
                    a / b
                ),
            )
            .in_field("phasecoil.wratio"));
        }
    }
    if let Some((is, step)) = meta.is_step {
        for (k, l) in raw.loops.iter().enumerate() {
            for (j, s) in l.sets.iter().enumerate() {
                let first = s.currents_a[0];
                let d = s.currents_a[1] - s.currents_a[0];
                if (first - is).abs() > 1e-9 * is.abs().max(1.0) {
                    return Err(mismatch(
                        "four_point.Is_A",
                        is.to_string(),
                        format!("I1_A = {first} in loop {}, point {}", k + 1, j + 1),
                    ));
                }
                if (d - step).abs() > 1e-9 * step.abs().max(1.0) {
                    return Err(mismatch(
                        "four_point.phase_step_A",
                        step.to_string(),
                        format!("I2_A − I1_A = {d} in loop {}, point {}", k + 1, j + 1),
                    ));
                }
            }
        }
    }
    Ok(DyMeasurement {
        name: meta.name.clone(),
        psu: meta.psu.clone(),
        tilt_deg: meta.tilt_deg,
        ibase_a: raw.ibase_a,
        loops: raw.loops,
        beam: meta.beam,
        wratio: meta.wratio,
        sepoint_poly_coeff: meta.poly_coeff.clone(),
        facility: None,
    })
}

/// Read a dy export: `raw` (`_raw.csv`) and `meta` (`.json`), checked against each other.
/// If the sidecar names a facility results file that exists next to it, the facility's
/// values are attached for comparison.
pub fn read_dy_export(raw: &Path, meta: &Path) -> Result<DyMeasurement, FacilityError> {
    let m = read_dy_meta(meta)?;
    let r = read_raw_csv(raw)?;
    let mut d = combine(meta, &m, raw, r)?;
    if let Some(name) = &m.facility_file {
        let p: PathBuf = meta.with_file_name(name);
        if p.exists() {
            d.facility = Some(read_facility_csv(&p)?);
        }
    }
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("echolock-facility-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    const RAW: &str = "loop,point,ibase_A,setime_ps,I1_A,I2_A,I3_A,I4_A,n1_A,n2_A,n3_A,n4_A,bkg_A
1,1,0.0,0.0,0.1,1.1,2.1,3.1,3.5e-11,6.5e-11,6.0e-11,2.9e-11,4.4e-13
1,2,0.1,1.0,0.1,1.1,2.1,3.1,4.9e-11,5.6e-11,4.7e-11,4.0e-11,4.4e-13
2,1,0.0,0.0,0.1,1.1,2.1,3.1,3.4e-11,6.6e-11,6.1e-11,2.8e-11,5.0e-13
";

    #[test]
    fn reads_a_small_raw_file() {
        let d = tmp("ok");
        let p = d.join("x_raw.csv");
        std::fs::write(&p, RAW).unwrap();
        let r = read_raw_csv(&p).unwrap();
        assert_eq!(r.ibase_a, vec![0.0, 0.1]);
        assert_eq!(r.loops.len(), 2);
        assert_eq!(r.loops[1].sets.len(), 1);
        assert_eq!(r.loops[1].background_a, 5.0e-13);
        assert_eq!(r.loops[0].sets[1].readings_a[2], 4.7e-11);
    }

    /// Each kind of bad row gives a one-line error naming the file, the line and the column.
    #[test]
    fn bad_rows_name_file_line_and_column() {
        let d = tmp("bad");
        let cases: [(&str, &str, &str); 9] = [
            (
                "1,1,0.0,0.0,0.1,1.1,2.1,3.1,3.5e-11,6.5e-11,6.0e-11,4.4e-13",
                ":2: ",
                "12 columns, expected 13",
            ),
            (
                "1,1,0.0,0.0,0.1,1.1,2.1,3.1,3.5e-11,abc,6.0e-11,2.9e-11,4.4e-13",
                ":2: ",
                "`n2_A` = \"abc\": not a number",
            ),
            (
                "1,1,0.0,0.0,0.1,NaN,2.1,3.1,3.5e-11,6.5e-11,6.0e-11,2.9e-11,4.4e-13",
                ":2: ",
                "`I2_A` = NaN: phase-coil currents must be finite",
            ),
            (
                "1,1,0.0,0.0,0.1,1.1,2.1,3.1,3.5e-11,6.5e-11,nan,2.9e-11,4.4e-13",
                ":2: ",
                "`n3_A` = NaN",
            ),
            (
                "0,1,0.0,0.0,0.1,1.1,2.1,3.1,3.5e-11,6.5e-11,6.0e-11,2.9e-11,4.4e-13",
                ":2: ",
                "`loop` = \"0\"",
            ),
            (
                "1,2,0.0,0.0,0.1,1.1,2.1,3.1,3.5e-11,6.5e-11,6.0e-11,2.9e-11,4.4e-13",
                ":2: ",
                "`point` = 2: loop 1 must start at point 1",
            ),
            (
                "2,1,0.0,0.0,0.1,1.1,2.1,3.1,3.5e-11,6.5e-11,6.0e-11,2.9e-11,4.4e-13",
                ":2: ",
                "`loop` = 2",
            ),
            (
                "1,1,inf,0.0,0.1,1.1,2.1,3.1,3.5e-11,6.5e-11,6.0e-11,2.9e-11,4.4e-13",
                ":2: ",
                "`ibase_A` = inf",
            ),
            (
                "1,1,0.0,0.0,0.1,1.1,2.1,3.1,3.5e-11,6.5e-11,6.0e-11,2.9e-11,",
                ":2: ",
                "`bkg_A` = \"\": not a number",
            ),
        ];
        let header = RAW.lines().next().unwrap();
        for (k, (row, at, msg)) in cases.iter().enumerate() {
            let p = d.join(format!("bad{k}_raw.csv"));
            std::fs::write(&p, format!("{header}\n{row}\n")).unwrap();
            let e = read_raw_csv(&p).unwrap_err().to_string();
            assert!(e.starts_with(&p.display().to_string()), "{e}");
            assert!(e.contains(at) && e.contains(msg), "{row}: {e}");
            assert_eq!(e.lines().count(), 1);
        }
        // Header problems.
        let p = d.join("h_raw.csv");
        std::fs::write(
            &p,
            "loop,point,ibase_A,setime_ps,I1_A,I2_A,I3_A,I4_A,n1_A,n2_A,n3_A,nX_A,bkg_A\n",
        )
        .unwrap();
        let e = read_raw_csv(&p).unwrap_err().to_string();
        assert!(
            e.contains(":1: ") && e.contains("`nX_A`, expected `n4_A`"),
            "{e}"
        );
        std::fs::write(&p, "").unwrap();
        assert!(
            read_raw_csv(&p)
                .unwrap_err()
                .to_string()
                .contains("empty file")
        );
        // Background changing within a loop, ibase differing between loops.
        let mut rows: Vec<String> = RAW.lines().map(str::to_string).collect();
        rows[2] = rows[2].replace("4.4e-13", "4.5e-13");
        std::fs::write(&p, rows.join("\n")).unwrap();
        let e = read_raw_csv(&p).unwrap_err().to_string();
        assert!(e.contains(":3: `bkg_A`"), "{e}");
        let mut rows: Vec<String> = RAW.lines().map(str::to_string).collect();
        rows[3] = rows[3].replacen("0.0,0.0", "0.5,0.0", 1);
        std::fs::write(&p, rows.join("\n")).unwrap();
        let e = read_raw_csv(&p).unwrap_err().to_string();
        assert!(e.contains(":4: `ibase_A`"), "{e}");
        assert!(read_raw_csv(&d.join("missing.csv")).is_err());
    }

    #[test]
    fn metadata_must_match_the_file() {
        let d = tmp("meta");
        let raw = d.join("x_raw.csv");
        std::fs::write(&raw, RAW).unwrap();
        let base = serde_json::json!({
            "export_name": "x", "psu": "deltacoarse", "tilt_deg": 315.0,
            "numloops": 2, "loops_present": 2, "npoints": 2,
            "loop_bkg_A": [4.4e-13, 5.0e-13],
            "beam": {"omega0_rad_per_A": 2055.5, "sigma_A": 0.046},
            "phasecoil": {"wratio": 1326.0, "smpsufreq_rad_per_A": 2652.0, "PCfreq_rad_per_A": 2.0},
            "four_point": {"poly_coeff_highest_first": [0.0, 1.46], "Is_A": 0.1, "phase_step_A": 1.0,
                           "omegap_rad_per_A": 2055.5 / 1326.0, "sigmap_A": 0.046 * 1326.0}
        });
        let meta = d.join("x.json");
        std::fs::write(&meta, base.to_string()).unwrap();
        let m = read_dy_export(&raw, &meta).unwrap();
        assert_eq!(m.loops.len(), 2);
        assert_eq!(m.psu, "deltacoarse");
        let cases: [(&str, serde_json::Value, &str); 9] = [
            (
                "npoints",
                serde_json::json!(3),
                "`npoints` = 3: does not match x_raw.csv (2 points)",
            ),
            ("loops_present", serde_json::json!(1), "`loops_present` = 1"),
            (
                "loop_bkg_A",
                serde_json::json!([4.4e-13, 5.1e-13]),
                "`loop_bkg_A[1]`",
            ),
            ("psu", serde_json::json!(3), "`psu` = 3: must be a string"),
            ("tilt_deg", serde_json::json!("x"), "`tilt_deg`"),
            ("numloops", serde_json::Value::Null, "`numloops`"),
            (
                "phasecoil",
                serde_json::json!({"wratio": 1000.0, "smpsufreq_rad_per_A": 2652.0, "PCfreq_rad_per_A": 2.0}),
                "`four_point.omegap_rad_per_A`",
            ),
            (
                "four_point",
                serde_json::json!({"poly_coeff_highest_first": [0.0, 1.46], "Is_A": 0.2, "phase_step_A": 1.0}),
                "`four_point.Is_A` = 0.2",
            ),
            (
                "four_point",
                serde_json::json!({"poly_coeff_highest_first": [0.0, "a"]}),
                "`four_point.poly_coeff_highest_first[1]`",
            ),
        ];
        for (key, value, msg) in cases {
            let mut v = base.clone();
            v[key] = value;
            std::fs::write(&meta, v.to_string()).unwrap();
            let e = read_dy_export(&raw, &meta).unwrap_err().to_string();
            assert!(
                e.starts_with(&meta.display().to_string()) && e.contains(msg),
                "{key}: {e}"
            );
        }
        let mut v = base.clone();
        v.as_object_mut().unwrap().remove("beam");
        std::fs::write(&meta, v.to_string()).unwrap();
        let e = read_dy_export(&raw, &meta).unwrap_err().to_string();
        assert!(e.contains("`beam.omega0_rad_per_A` is missing"), "{e}");
        std::fs::write(&meta, "{ not json").unwrap();
        assert!(
            read_dy_export(&raw, &meta)
                .unwrap_err()
                .to_string()
                .contains("not valid JSON")
        );
    }

    #[test]
    fn scan_files() {
        let d = tmp("scan");
        let p = d.join("s_scan.csv");
        std::fs::write(&p, "I_A,detector_A\n-0.02,3.7e-11\n0.0,4e-11\n").unwrap();
        let s = read_scan_csv(&p).unwrap();
        assert_eq!(s.currents_a, vec![-0.02, 0.0]);
        std::fs::write(&p, "I_A,detector_A\n-0.02,x\n").unwrap();
        let e = read_scan_csv(&p).unwrap_err().to_string();
        assert!(e.contains(":2: `detector_A` = \"x\""), "{e}");
        std::fs::write(&p, "I,detector_A\n").unwrap();
        assert!(
            read_scan_csv(&p)
                .unwrap_err()
                .to_string()
                .contains("`I`, expected `I_A`")
        );
    }
}
