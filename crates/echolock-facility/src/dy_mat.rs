//! A facility dy file read straight from its MATLAB v5 `.mat` (the `meas` struct, data
//! README "Provenance"): `meas.{psu, tilt, ibase, numloops, beam.{omega0, sigma},
//! phasecoil.{wratio, smpsufreq, PCfreq}, sepoint.poly_coeff, loop(k).{bkg,
//! rawdata(j).{Ip, counts}, A, B, C, Preal, Pimag, Pmag}}`.
//!
//! Loops the file set up but never filled (`numloops` larger than the loops with data) are
//! left out; the last loop may be incomplete. The stored per-loop results, when present and
//! complete, are attached for comparison. Every problem names the MATLAB field path.

use crate::export::FacilityError;
use crate::mat::{self, MatValue};
use crate::reduction::{BeamCalibration, DyLoop, DyMeasurement, FacilityValues, RawSet};
use std::path::Path;

/// Read a dy `.mat` file.
pub fn read_dy_mat(path: &Path) -> Result<DyMeasurement, FacilityError> {
    let bytes = crate::limits::read_file(path, 1).map_err(|e| FacilityError::new(path, e))?;
    dy_from_bytes(path, &bytes)
}

/// Parse a dy `.mat` file already in memory (`path` is used in messages only).
pub fn dy_from_bytes(path: &Path, bytes: &[u8]) -> Result<DyMeasurement, FacilityError> {
    let file = mat::parse(bytes).map_err(|e| {
        let err = FacilityError::new(path, format!("byte {}: {}", e.offset, e.message));
        if e.path.is_empty() {
            err
        } else {
            err.in_field(e.path)
        }
    })?;
    dy_from_mat(path, &file)
}

/// A dy measurement from a parsed `.mat` file (`path` is used in messages only).
pub fn dy_from_mat(path: &Path, file: &mat::MatFile) -> Result<DyMeasurement, FacilityError> {
    let Some(meas) = file.get("meas") else {
        let names: Vec<&str> = file.variables.iter().map(|(n, _)| n.as_str()).collect();
        return Err(FacilityError::new(
            path,
            format!(
                "no variable `meas` (a facility dy file holds one); variables: {}",
                if names.is_empty() {
                    "none".to_string()
                } else {
                    names.join(", ")
                }
            ),
        ));
    };
    let r = Reader { path };
    let psu = r.text(meas, "meas", "psu")?;
    let tilt_deg = r.scalar(meas, "meas", "tilt")?;
    let ibase_a = r.finite_numbers(meas, "meas", "ibase")?.to_vec();
    if ibase_a.is_empty() {
        return Err(r.err("meas.ibase", "is empty: the file holds no points"));
    }
    let numloops = r.scalar(meas, "meas", "numloops")?;
    let beam = r.child(meas, "meas", "beam")?;
    let omega0 = r.scalar(beam, "meas.beam", "omega0")?;
    let sigma = r.scalar(beam, "meas.beam", "sigma")?;
    let pc = r.child(meas, "meas", "phasecoil")?;
    let wratio = r.scalar(pc, "meas.phasecoil", "wratio")?;
    if let (Ok(a), Ok(b)) = (
        r.scalar(pc, "meas.phasecoil", "smpsufreq"),
        r.scalar(pc, "meas.phasecoil", "PCfreq"),
    ) {
        if (a / b - wratio).abs() > 1e-12 * wratio.abs() {
            return Err(r.err(
                "meas.phasecoil.wratio",
                format!("= {wratio}: does not match smpsufreq/PCfreq = {}", a / b),
            ));
        }
    }
    let sepoint = r.child(meas, "meas", "sepoint")?;
    let poly = r
        .finite_numbers(sepoint, "meas.sepoint", "poly_coeff")?
        .to_vec();
    if poly.is_empty() {
        return Err(r.err("meas.sepoint.poly_coeff", "is empty"));
    }

    let loops_v = r.child(meas, "meas", "loop")?;
    let MatValue::Struct(ls) = loops_v else {
        return Err(r.err(
            "meas.loop",
            format!("is a {}, expected a struct array", loops_v.describe()),
        ));
    };
    let mut loops = Vec::new();
    let mut facility: Vec<Vec<FacilityValues>> = Vec::new();
    let mut facility_complete = true;
    let mut ended = false;
    for k in 0..ls.elements.len() {
        let lp = format!("meas.loop({})", k + 1);
        let rawdata = loops_v
            .field_at(k, "rawdata")
            .ok_or_else(|| r.err(&format!("{lp}.rawdata"), "is missing"))?;
        let sets_n = match rawdata {
            MatValue::Struct(s) => s.elements.len(),
            MatValue::Numeric(a) if a.real.is_empty() => 0,
            other => {
                return Err(r.err(
                    &format!("{lp}.rawdata"),
                    format!("is a {}, expected a struct array", other.describe()),
                ));
            }
        };
        if sets_n == 0 {
            // A loop never measured; only trailing loops may be empty.
            ended = true;
            continue;
        }
        if ended {
            return Err(r.err(
                &format!("{lp}.rawdata"),
                "has data after an empty loop: loops must be filled in order",
            ));
        }
        if sets_n > ibase_a.len() {
            return Err(r.err(
                &format!("{lp}.rawdata"),
                format!(
                    "has {sets_n} sets but meas.ibase has {} points",
                    ibase_a.len()
                ),
            ));
        }
        let bkg = r.scalar_at(loops_v, k, &lp, "bkg")?;
        let mut sets = Vec::with_capacity(sets_n);
        for j in 0..sets_n {
            let rp = format!("{lp}.rawdata({})", j + 1);
            let ip = r.finite_numbers_at(rawdata, j, &rp, "Ip", "phase-coil currents")?;
            let counts = r.finite_numbers_at(rawdata, j, &rp, "counts", "detector readings")?;
            if ip.len() < 3 {
                return Err(r.err(
                    &format!("{rp}.Ip"),
                    format!("holds {} currents: a set needs at least 3", ip.len()),
                ));
            }
            if counts.len() != ip.len() {
                return Err(r.err(
                    &format!("{rp}.counts"),
                    format!(
                        "holds {} readings but Ip holds {} currents",
                        counts.len(),
                        ip.len()
                    ),
                ));
            }
            sets.push(RawSet {
                currents_a: ip.to_vec(),
                readings_a: counts.to_vec(),
            });
        }
        // Stored results, when complete for this loop.
        let stored: Option<Vec<&[f64]>> = ["A", "B", "C", "Preal", "Pimag", "Pmag"]
            .iter()
            .map(|f| {
                loops_v
                    .field_at(k, f)
                    .and_then(MatValue::numbers)
                    .filter(|v| v.len() >= sets_n)
            })
            .collect();
        match stored {
            Some(v) if facility_complete => facility.push(
                (0..sets_n)
                    .map(|j| FacilityValues {
                        a: v[0][j],
                        b: v[1][j],
                        c: v[2][j],
                        preal: v[3][j],
                        pimag: v[4][j],
                        pmag: v[5][j],
                    })
                    .collect(),
            ),
            _ => facility_complete = false,
        }
        loops.push(DyLoop {
            background_a: bkg,
            sets,
        });
    }
    if loops.is_empty() {
        return Err(r.err("meas.loop", "holds no loop with data"));
    }
    if (loops.len() as f64) > numloops {
        return Err(r.err(
            "meas.numloops",
            format!("= {numloops}: but {} loops hold data", loops.len()),
        ));
    }
    for (k, l) in loops.iter().enumerate().take(loops.len() - 1) {
        if l.sets.len() != ibase_a.len() {
            return Err(r.err(
                &format!("meas.loop({}).rawdata", k + 1),
                format!(
                    "has {} sets but meas.ibase has {} points; only the last loop may be incomplete",
                    l.sets.len(),
                    ibase_a.len()
                ),
            ));
        }
    }
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(DyMeasurement {
        name,
        psu,
        tilt_deg,
        ibase_a,
        loops,
        beam: BeamCalibration {
            omega0_rad_per_a: omega0,
            sigma_a: sigma,
        },
        wratio,
        sepoint_poly_coeff: poly,
        facility: facility_complete.then_some(facility),
    })
}

struct Reader<'p> {
    path: &'p Path,
}

impl Reader<'_> {
    fn err(&self, field: &str, message: impl ToString) -> FacilityError {
        FacilityError::new(self.path, message).in_field(field)
    }

    fn child<'v>(
        &self,
        v: &'v MatValue,
        at: &str,
        name: &str,
    ) -> Result<&'v MatValue, FacilityError> {
        self.child_at(v, 0, at, name)
    }

    fn child_at<'v>(
        &self,
        v: &'v MatValue,
        index: usize,
        at: &str,
        name: &str,
    ) -> Result<&'v MatValue, FacilityError> {
        v.field_at(index, name)
            .ok_or_else(|| self.err(&format!("{at}.{name}"), "is missing"))
    }

    fn text(&self, v: &MatValue, at: &str, name: &str) -> Result<String, FacilityError> {
        let c = self.child(v, at, name)?;
        c.text().map(|t| t.trim().to_string()).ok_or_else(|| {
            self.err(
                &format!("{at}.{name}"),
                format!("is a {}, expected text", c.describe()),
            )
        })
    }

    fn scalar(&self, v: &MatValue, at: &str, name: &str) -> Result<f64, FacilityError> {
        self.scalar_at(v, 0, at, name)
    }

    fn scalar_at(
        &self,
        v: &MatValue,
        index: usize,
        at: &str,
        name: &str,
    ) -> Result<f64, FacilityError> {
        let c = self.child_at(v, index, at, name)?;
        match c.numbers() {
            Some([x]) if x.is_finite() => Ok(*x),
            Some([x]) => Err(self.err(&format!("{at}.{name}"), format!("= {x}: must be finite"))),
            _ => Err(self.err(
                &format!("{at}.{name}"),
                format!("is a {}, expected one number", c.describe()),
            )),
        }
    }

    fn finite_numbers<'v>(
        &self,
        v: &'v MatValue,
        at: &str,
        name: &str,
    ) -> Result<&'v [f64], FacilityError> {
        self.finite_numbers_at(v, 0, at, name, "values")
    }

    fn finite_numbers_at<'v>(
        &self,
        v: &'v MatValue,
        index: usize,
        at: &str,
        name: &str,
        what: &str,
    ) -> Result<&'v [f64], FacilityError> {
        let c = self.child_at(v, index, at, name)?;
        let xs = c.numbers().ok_or_else(|| {
            self.err(
                &format!("{at}.{name}"),
                format!("is a {}, expected numbers", c.describe()),
            )
        })?;
        if let Some((k, x)) = xs.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(self.err(
                &format!("{at}.{name}"),
                format!("element {} = {x}: {what} must be finite", k + 1),
            ));
        }
        Ok(xs)
    }
}
