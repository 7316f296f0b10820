//! The Cambridge facility's four-point reduction of a `dy` measurement, reproduced exactly
//! (data README, "Reconstruction formulas"):
//!
//! ```text
//! I0_j   = polyval(sepoint.poly_coeff, ibase_j · cos(tilt·π/180))
//! x_m    = I_m − I0_j,   w_m = exp(−x_m²/(2σp²))
//! n_m    = w_m [A cos(Ωp x_m) + B sin(Ωp x_m)] + C          (least squares)
//! P      = (A + iB)/(C − bkg_k),   Ωp = ω0/wratio,   σp = σ·wratio
//! ```
//!
//! with ω0, σ from the beam calibration and `wratio = smpsufreq/PCfreq` from the phase-coil
//! calibration. Nothing here is specific to one file: any PSU name, tilt, number of loops,
//! points per set (≥ 3) or truncated last loop is handled; spikes are kept, as the facility
//! keeps them in `meas.loop` (its `remove_spikes` step comes later).
//!
//! Uncertainties are this crate's addition: white noise per reading, either pooled over the
//! whole file from the fits' residuals (`σn² = ΣRSS/Σ(N − 3)`, default), per set, or given.

use echolock_analysis::four_point::{
    FitError, NPointDesign, NPointFit, NPointModel, NoiseModel, PolarisationEstimate,
};

/// One dy measurement: the raw readings and the calibrations its reduction needs.
#[derive(Clone, Debug, PartialEq)]
pub struct DyMeasurement {
    /// A name for messages (file name).
    pub name: String,
    /// Solenoid power supply (`deltafine`, `deltacoarse`, `norm`, …).
    pub psu: String,
    /// Tilt of the solenoid field (degrees).
    pub tilt_deg: f64,
    /// Base (solenoid-PSU) current of each point (A): `meas.ibase`.
    pub ibase_a: Vec<f64>,
    /// The loops present, in order.
    pub loops: Vec<DyLoop>,
    /// The beam calibration.
    pub beam: BeamCalibration,
    /// Ratio of the small-PSU to the phase-coil rotation constants, `smpsufreq/PCfreq`.
    pub wratio: f64,
    /// Spin-echo-point polynomial, highest power first (MATLAB `polyval` order).
    pub sepoint_poly_coeff: Vec<f64>,
    /// The facility's own per-loop results, if the file carries them (for comparison).
    pub facility: Option<Vec<Vec<FacilityValues>>>,
}

/// One loop of a dy measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct DyLoop {
    /// Background of the loop (A): `loop(k).bkg`.
    pub background_a: f64,
    /// One set per point, in point order (a truncated loop has fewer).
    pub sets: Vec<RawSet>,
}

/// The readings of one N-point set.
#[derive(Clone, Debug, PartialEq)]
pub struct RawSet {
    /// Phase-coil currents (A): `rawdata(j).Ip`.
    pub currents_a: Vec<f64>,
    /// Detector readings (A): `rawdata(j).counts`.
    pub readings_a: Vec<f64>,
}

/// The beam calibration (`meas.beam`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamCalibration {
    /// Solenoid rotation constant ω0 (rad/A).
    pub omega0_rad_per_a: f64,
    /// Envelope width σ in solenoid current (A).
    pub sigma_a: f64,
}

/// The facility's stored results for one loop and point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FacilityValues {
    /// A (A).
    pub a: f64,
    /// B (A).
    pub b: f64,
    /// C (A).
    pub c: f64,
    /// Re P.
    pub preal: f64,
    /// Im P.
    pub pimag: f64,
    /// |P|.
    pub pmag: f64,
}

/// Where the noise level per reading comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NoiseChoice {
    /// Pooled over the file: `σn² = ΣRSS / Σ(N − 3)` (default).
    Pooled,
    /// Each set's own residuals (one degree of freedom for N = 4: a very noisy estimate).
    PerSet,
    /// Counting noise, variance ∝ mean reading, its scale κ pooled over the file:
    /// `κ = ΣRSS / Σ_sets Σ_m (1 − h_mm) μ̂_m` (see [`NoiseModel::Shot`]).
    PooledShot,
    /// A given level (A).
    Given(f64),
}

/// Why a dy measurement could not be reduced.
#[derive(Clone, Debug, PartialEq)]
pub enum ReductionError {
    /// A calibration value is unusable.
    Calibration {
        /// The field (e.g. `beam.omega0`).
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
    /// The file holds no loop or no point.
    Empty(&'static str),
    /// A set could not be fitted.
    Set {
        /// 1-based loop.
        loop_number: usize,
        /// 1-based point.
        point: usize,
        /// Why.
        error: FitError,
    },
    /// A loop has more sets than there are points.
    TooManySets {
        /// 1-based loop.
        loop_number: usize,
        /// Sets in the loop.
        sets: usize,
        /// Points (`ibase` values).
        points: usize,
    },
    /// The pooled noise estimate is not usable (all fits exact, or N = 3 everywhere).
    NoNoiseEstimate,
}

impl std::fmt::Display for ReductionError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReductionError::Calibration {
                field,
                value,
                allowed,
            } => write!(f, "`{field}` = {value}: {allowed}"),
            ReductionError::Empty(what) => write!(f, "no {what} to reduce"),
            ReductionError::Set {
                loop_number,
                point,
                error,
            } => write!(f, "loop {loop_number}, point {point}: {error}"),
            ReductionError::TooManySets {
                loop_number,
                sets,
                points,
            } => write!(
                f,
                "loop {loop_number} has {sets} sets but the file has {points} points (ibase values)"
            ),
            ReductionError::NoNoiseEstimate => write!(
                f,
                "no noise estimate from the residuals (every fit is exact or has 3 points); give a noise level"
            ),
        }
    }
}

impl std::error::Error for ReductionError {}

/// The result of one loop and point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetResult {
    /// 1-based loop.
    pub loop_number: usize,
    /// 1-based point.
    pub point: usize,
    /// Phase reference I0 (A).
    pub reference_a: f64,
    /// Background subtracted (A).
    pub background_a: f64,
    /// The least-squares solution.
    pub fit: NPointFit,
    /// The polarisation and all uncertainties.
    pub estimate: PolarisationEstimate,
}

/// Loop average at one point (`meas.mean`): arithmetic means of A, B, C, Re P and Im P over
/// the loops present; `|P| = |mean P|` (not the mean of the |P|).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeanResult {
    /// 1-based point.
    pub point: usize,
    /// Base current (A).
    pub ibase_a: f64,
    /// Loops averaged.
    pub loops: usize,
    /// Mean A.
    pub a: f64,
    /// Mean B.
    pub b: f64,
    /// Mean C.
    pub c: f64,
    /// Mean Re P.
    pub preal: f64,
    /// Mean Im P.
    pub pimag: f64,
    /// |mean P|.
    pub pmag: f64,
    /// Propagated uncertainties (white noise) of the means: A, B, C, Re P, Im P, |P|.
    pub err: [f64; 6],
    /// Standard errors of the mean of Re P and Im P from the loop-to-loop scatter (`None`
    /// with fewer than two loops).
    pub scatter_err: Option<[f64; 2]>,
}

/// A reduced dy measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct Reduction {
    /// Ωp = ω0/wratio (rad/A).
    pub omegap_rad_per_a: f64,
    /// σp = σ·wratio (A).
    pub sigmap_a: f64,
    /// I0 per point (A).
    pub reference_a: Vec<f64>,
    /// Noise level per reading used (A); for `PerSet` and `PooledShot` the rms over sets.
    pub noise_a: f64,
    /// Per-loop results, loop-major.
    pub sets: Vec<SetResult>,
    /// Loop averages per point.
    pub means: Vec<MeanResult>,
}

/// MATLAB `polyval`: Horner's rule, coefficients highest power first.
pub fn polyval(coeff_highest_first: &[f64], x: f64) -> f64 {
    coeff_highest_first.iter().fold(0.0, |acc, &c| acc * x + c)
}

impl DyMeasurement {
    /// Ωp and σp of the phase coil from the beam and phase-coil calibrations.
    pub fn phase_coil_constants(&self) -> Result<(f64, f64), ReductionError> {
        let w0 = self.beam.omega0_rad_per_a;
        if !(w0.is_finite() && w0 != 0.0) {
            return Err(ReductionError::Calibration {
                field: "beam.omega0",
                value: w0,
                allowed: "must be finite and non-zero (rad/A)",
            });
        }
        let s = self.beam.sigma_a;
        if !(s.is_finite() && s > 0.0) {
            return Err(ReductionError::Calibration {
                field: "beam.sigma",
                value: s,
                allowed: "must be finite and > 0 (A)",
            });
        }
        let r = self.wratio;
        if !(r.is_finite() && r > 0.0) {
            return Err(ReductionError::Calibration {
                field: "phasecoil.wratio",
                value: r,
                allowed: "must be finite and > 0",
            });
        }
        Ok((w0 / r, s * r))
    }

    /// Phase reference I0 of each point: `polyval(poly, ibase · cos(tilt))`.
    pub fn references_a(&self) -> Result<Vec<f64>, ReductionError> {
        if !self.tilt_deg.is_finite() {
            return Err(ReductionError::Calibration {
                field: "tilt",
                value: self.tilt_deg,
                allowed: "must be finite (degrees)",
            });
        }
        if self.sepoint_poly_coeff.is_empty() {
            return Err(ReductionError::Calibration {
                field: "sepoint.poly_coeff",
                value: f64::NAN,
                allowed: "must hold at least one coefficient",
            });
        }
        if let Some(&c) = self.sepoint_poly_coeff.iter().find(|c| !c.is_finite()) {
            return Err(ReductionError::Calibration {
                field: "sepoint.poly_coeff",
                value: c,
                allowed: "must be finite",
            });
        }
        let tilt = (self.tilt_deg * core::f64::consts::PI / 180.0).cos();
        self.ibase_a
            .iter()
            .map(|&ib| {
                if ib.is_finite() {
                    Ok(polyval(&self.sepoint_poly_coeff, ib * tilt))
                } else {
                    Err(ReductionError::Calibration {
                        field: "ibase",
                        value: ib,
                        allowed: "must be finite (A)",
                    })
                }
            })
            .collect()
    }
}

/// Reduce every loop and point the facility's way, with uncertainties.
pub fn reduce(m: &DyMeasurement, noise: NoiseChoice) -> Result<Reduction, ReductionError> {
    let (omegap, sigmap) = m.phase_coil_constants()?;
    let refs = m.references_a()?;
    if m.loops.is_empty() {
        return Err(ReductionError::Empty("loop"));
    }
    if m.ibase_a.is_empty() {
        return Err(ReductionError::Empty("point"));
    }
    if let NoiseChoice::Given(s) = noise {
        if !(s.is_finite() && s > 0.0) {
            return Err(ReductionError::Calibration {
                field: "noise",
                value: s,
                allowed: "must be finite and > 0 (A)",
            });
        }
    }
    // The design depends on the currents and on I0 (i.e. the point), not on the loop:
    // factorise once per point and reuse it while the currents are bit-for-bit the same.
    // Sets that share the first set's currents (every set, in the facility's files) get
    // their phases by angle addition from one table of cos ΩI, sin ΩI.
    let common = m.loops.first().and_then(|l| l.sets.first()).map(|s| {
        (
            s.currents_a.clone(),
            NPointDesign::phase_factors(omegap, &s.currents_a),
        )
    });
    // Each design remembers the (loop, point) whose currents made it.
    let mut designs: Vec<((usize, usize), NPointDesign)> = Vec::with_capacity(refs.len());
    let mut cache: Vec<Option<usize>> = vec![None; refs.len()];
    let total: usize = m.loops.iter().map(|l| l.sets.len()).sum();
    let mut fits: Vec<(u32, u32, u32, NPointFit)> = Vec::with_capacity(total);
    let (mut rss, mut dof, mut shot_scale) = (0.0, 0usize, 0.0);
    for (k, lp) in m.loops.iter().enumerate() {
        if lp.sets.len() > refs.len() {
            return Err(ReductionError::TooManySets {
                loop_number: k + 1,
                sets: lp.sets.len(),
                points: refs.len(),
            });
        }
        if !lp.background_a.is_finite() {
            return Err(ReductionError::Calibration {
                field: "loop.bkg",
                value: lp.background_a,
                allowed: "must be finite (A)",
            });
        }
        for (j, set) in lp.sets.iter().enumerate() {
            let err = |error| ReductionError::Set {
                loop_number: k + 1,
                point: j + 1,
                error,
            };
            let index = match cache[j] {
                Some(d)
                    if same_bits(
                        &m.loops[designs[d].0.0].sets[designs[d].0.1].currents_a,
                        &set.currents_a,
                    ) =>
                {
                    d
                }
                _ => {
                    let model = NPointModel {
                        omega_rad_per_a: omegap,
                        envelope_width_a: sigmap,
                        reference_a: refs[j],
                    };
                    let d = match &common {
                        Some((c, f)) if same_bits(c, &set.currents_a) => {
                            NPointDesign::with_phase_factors(&model, &set.currents_a, f)
                        }
                        _ => NPointDesign::new(&model, &set.currents_a),
                    }
                    .map_err(err)?;
                    designs.push(((k, j), d));
                    cache[j] = Some(designs.len() - 1);
                    designs.len() - 1
                }
            };
            let design = &designs[index].1;
            let fit = design.fit(&set.readings_a).map_err(err)?;
            rss += fit.rss;
            dof += fit.dof;
            if noise == NoiseChoice::PooledShot {
                shot_scale += design.shot_rss_scale(&fit);
            }
            fits.push((k as u32, j as u32, index as u32, fit));
        }
    }
    let pooled = if dof > 0 {
        (rss / dof as f64).sqrt()
    } else {
        0.0
    };
    let kappa = if shot_scale > 0.0 {
        rss / shot_scale
    } else {
        0.0
    };
    if matches!(noise, NoiseChoice::Pooled) && !(pooled > 0.0)
        || matches!(noise, NoiseChoice::PooledShot) && !(kappa > 0.0)
    {
        return Err(ReductionError::NoNoiseEstimate);
    }
    let design_of = |index: u32| &designs[index as usize].1;
    let mut acc = vec![MeanAccumulator::default(); refs.len()];
    let mut sets = Vec::with_capacity(fits.len());
    let mut noise_sq = 0.0;
    for (k, j, index, fit) in fits {
        let (k, j) = (k as usize, j as usize);
        let bkg = m.loops[k].background_a;
        let estimate = match noise {
            NoiseChoice::Given(s) => design_of(index).estimate(&fit, NoiseModel::White(s), bkg),
            NoiseChoice::Pooled => design_of(index).estimate(&fit, NoiseModel::White(pooled), bkg),
            NoiseChoice::PooledShot => {
                design_of(index).estimate(&fit, NoiseModel::Shot(kappa), bkg)
            }
            NoiseChoice::PerSet => design_of(index).estimate_with_residual_noise(&fit, bkg),
        }
        .map_err(|error| ReductionError::Set {
            loop_number: k + 1,
            point: j + 1,
            error,
        })?;
        noise_sq += estimate.noise * estimate.noise;
        acc[j].add(&estimate);
        sets.push(SetResult {
            loop_number: k + 1,
            point: j + 1,
            reference_a: refs[j],
            background_a: bkg,
            fit,
            estimate,
        });
    }
    let noise_a = match noise {
        NoiseChoice::Given(s) => s,
        NoiseChoice::Pooled => pooled,
        NoiseChoice::PerSet | NoiseChoice::PooledShot => {
            (noise_sq / sets.len().max(1) as f64).sqrt()
        }
    };
    let means = acc
        .iter()
        .zip(&m.ibase_a)
        .enumerate()
        .filter_map(|(j, (a, &ib))| a.finish(j + 1, ib))
        .collect();
    Ok(Reduction {
        omegap_rad_per_a: omegap,
        sigmap_a: sigmap,
        reference_a: refs,
        noise_a,
        sets,
        means,
    })
}

fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Running sums for the loop average at one point.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct MeanAccumulator {
    n: usize,
    /// Σ A, B, C, Re P, Im P.
    sum: [f64; 5],
    /// Σ variances of A, B, C, Re P, Im P.
    var: [f64; 5],
    /// Σ cov_p (00, 01, 11).
    cov_p: [f64; 3],
    /// Σ Re P², Σ Im P².
    sq: [f64; 2],
}

impl MeanAccumulator {
    #[inline]
    fn add(&mut self, e: &PolarisationEstimate) {
        self.n += 1;
        let v = [e.a, e.b, e.c, e.p_re, e.p_im];
        let w = [
            e.cov_abc[0][0],
            e.cov_abc[1][1],
            e.cov_abc[2][2],
            e.cov_p[0][0],
            e.cov_p[1][1],
        ];
        for q in 0..5 {
            self.sum[q] += v[q];
            self.var[q] += w[q];
        }
        self.cov_p[0] += e.cov_p[0][0];
        self.cov_p[1] += e.cov_p[0][1];
        self.cov_p[2] += e.cov_p[1][1];
        self.sq[0] += e.p_re * e.p_re;
        self.sq[1] += e.p_im * e.p_im;
    }

    fn finish(&self, point: usize, ibase_a: f64) -> Option<MeanResult> {
        if self.n == 0 {
            return None;
        }
        let k = self.n as f64;
        let mean = self.sum.map(|x| x / k);
        let (preal, pimag) = (mean[3], mean[4]);
        let pmag = (preal * preal + pimag * pimag).sqrt();
        let k2 = k * k;
        let (c00, c01, c11) = (self.cov_p[0] / k2, self.cov_p[1] / k2, self.cov_p[2] / k2);
        let pmag_err = if pmag > 0.0 {
            ((preal * preal * c00 + 2.0 * preal * pimag * c01 + pimag * pimag * c11)
                / (pmag * pmag))
                .max(0.0)
                .sqrt()
        } else {
            (0.5 * (c00 + c11)).max(0.0).sqrt()
        };
        let e = self.var.map(|x| x.max(0.0).sqrt() / k);
        // Standard error of the mean from the scatter: √(Σ(x − x̄)²/(k − 1)/k), with
        // Σ(x − x̄)² = Σx² − k x̄² (clamped at 0 against rounding).
        let scatter_err = (self.n >= 2).then(|| {
            let sem = |sq: f64, mu: f64| ((sq - k * mu * mu).max(0.0) / (k - 1.0) / k).sqrt();
            [sem(self.sq[0], preal), sem(self.sq[1], pimag)]
        });
        Some(MeanResult {
            point,
            ibase_a,
            loops: self.n,
            a: mean[0],
            b: mean[1],
            c: mean[2],
            preal,
            pimag,
            pmag,
            err: [e[0], e[1], e[2], e[3], e[4], pmag_err],
            scatter_err,
        })
    }
}

/// Loop averages per point (see [`MeanResult`]).
pub fn loop_means(sets: &[SetResult], ibase_a: &[f64]) -> Vec<MeanResult> {
    let mut acc = vec![MeanAccumulator::default(); ibase_a.len()];
    for s in sets {
        if let Some(a) = s.point.checked_sub(1).and_then(|j| acc.get_mut(j)) {
            a.add(&s.estimate);
        }
    }
    acc.iter()
        .zip(ibase_a)
        .enumerate()
        .filter_map(|(j, (a, &ib))| a.finish(j + 1, ib))
        .collect()
}

/// Largest normalised difference from the facility's values, and where it occurs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Worst {
    /// `max |ours − facility| / norm`.
    pub value: f64,
    /// 1-based loop of the maximum.
    pub loop_number: usize,
    /// 1-based point of the maximum.
    pub point: usize,
}

/// Agreement with the facility per quantity, normalised as in the data README: A and B by
/// the facility's |A + iB|, C by |C|, Re P, Im P and |P| by the facility's |P|.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Agreement {
    /// Sets compared.
    pub compared: usize,
    /// A.
    pub a: Worst,
    /// B.
    pub b: Worst,
    /// C.
    pub c: Worst,
    /// Re P.
    pub preal: Worst,
    /// Im P.
    pub pimag: Worst,
    /// |P|.
    pub pmag: Worst,
}

impl Agreement {
    /// The largest of the six.
    pub fn max(&self) -> f64 {
        [self.a, self.b, self.c, self.preal, self.pimag, self.pmag]
            .iter()
            .map(|w| w.value)
            .fold(0.0, f64::max)
    }
}

/// Why a comparison with the facility's values failed.
#[derive(Clone, Debug, PartialEq)]
pub enum CompareError {
    /// A loop or point of the reduction has no facility value.
    Missing {
        /// 1-based loop.
        loop_number: usize,
        /// 1-based point.
        point: usize,
    },
    /// The facility holds values for sets the reduction does not have.
    Extra(usize),
}

impl std::fmt::Display for CompareError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CompareError::Missing { loop_number, point } => write!(
                f,
                "the facility's results have no value for loop {loop_number}, point {point}"
            ),
            CompareError::Extra(n) => write!(
                f,
                "the facility's results hold {n} sets the raw readings do not have"
            ),
        }
    }
}

impl std::error::Error for CompareError {}

/// Compare every loop and point with the facility's values (`facility[loop][point]`).
pub fn compare(
    reduction: &Reduction,
    facility: &[Vec<FacilityValues>],
) -> Result<Agreement, CompareError> {
    let zero = Worst {
        value: 0.0,
        loop_number: 0,
        point: 0,
    };
    let mut g = Agreement {
        compared: 0,
        a: zero,
        b: zero,
        c: zero,
        preal: zero,
        pimag: zero,
        pmag: zero,
    };
    let norm = |x: f64| {
        if x != 0.0 && x.is_finite() {
            x.abs()
        } else {
            1.0
        }
    };
    for s in &reduction.sets {
        let f = facility
            .get(s.loop_number - 1)
            .and_then(|l| l.get(s.point - 1))
            .ok_or(CompareError::Missing {
                loop_number: s.loop_number,
                point: s.point,
            })?;
        let e = &s.estimate;
        let ab = norm(f.a.hypot(f.b));
        let pm = norm(f.pmag);
        let pairs = [
            (&mut g.a, (e.a - f.a) / ab),
            (&mut g.b, (e.b - f.b) / ab),
            (&mut g.c, (e.c - f.c) / norm(f.c)),
            (&mut g.preal, (e.p_re - f.preal) / pm),
            (&mut g.pimag, (e.p_im - f.pimag) / pm),
            (&mut g.pmag, (e.p_mag - f.pmag) / pm),
        ];
        for (w, d) in pairs {
            // A NaN difference must not hide: it counts as infinitely bad.
            let d = if d.is_nan() { f64::INFINITY } else { d.abs() };
            if d > w.value || w.loop_number == 0 {
                *w = Worst {
                    value: d.max(w.value),
                    loop_number: s.loop_number,
                    point: s.point,
                };
            }
        }
        g.compared += 1;
    }
    let total: usize = facility.iter().map(|l| l.len()).sum();
    if total > g.compared {
        return Err(CompareError::Extra(total - g.compared));
    }
    Ok(g)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic measurement whose readings follow the model exactly.
    fn synthetic(tilt_deg: f64, psu: &str, loops: usize, points: usize, n: usize) -> DyMeasurement {
        let beam = BeamCalibration {
            omega0_rad_per_a: 2064.7,
            sigma_a: 0.043,
        };
        let wratio = 1326.14;
        let (wp, sp) = (beam.omega0_rad_per_a / wratio, beam.sigma_a * wratio);
        let poly = vec![0.005, -0.008, -0.003, 1.779];
        let ibase: Vec<f64> = (0..points).map(|j| -0.6 + 0.01 * j as f64).collect();
        let tilt = (tilt_deg * core::f64::consts::PI / 180.0).cos();
        let currents = echolock_analysis::four_point::evenly_spaced_currents(0.1, wp, n);
        let mut facility = Vec::new();
        let loops: Vec<DyLoop> = (0..loops)
            .map(|k| {
                let bkg = 6e-13 * (1.0 + 0.1 * k as f64);
                let mut fl = Vec::new();
                let sets = (0..points)
                    .map(|j| {
                        let i0 = polyval(&poly, ibase[j] * tilt);
                        let (a, b, c) = (5.4e-11 + 1e-13 * j as f64, -3e-13 * k as f64, 1.75e-10);
                        let readings = currents
                            .iter()
                            .map(|&i| {
                                let x = i - i0;
                                let w = (-x * x / (2.0 * sp * sp)).exp();
                                w * (a * (wp * x).cos() + b * (wp * x).sin()) + c
                            })
                            .collect();
                        let cp = c - bkg;
                        fl.push(FacilityValues {
                            a,
                            b,
                            c,
                            preal: a / cp,
                            pimag: b / cp,
                            pmag: (a / cp).hypot(b / cp),
                        });
                        RawSet {
                            currents_a: currents.clone(),
                            readings_a: readings,
                        }
                    })
                    .collect();
                facility.push(fl);
                DyLoop {
                    background_a: bkg,
                    sets,
                }
            })
            .collect();
        DyMeasurement {
            name: "synthetic".into(),
            psu: psu.into(),
            tilt_deg,
            ibase_a: ibase,
            loops,
            beam,
            wratio,
            sepoint_poly_coeff: poly,
            facility: Some(facility),
        }
    }

    #[test]
    fn recovers_exact_synthetic_values_for_any_psu_tilt_loops_points() {
        for (tilt, psu, loops, points, n) in [
            (315.0, "deltafine", 4, 9, 4),
            (127.0, "norm", 1, 5, 4),
            (315.0, "deltacoarse", 3, 7, 6),
            (0.0, "other", 2, 3, 3),
        ] {
            let m = synthetic(tilt, psu, loops, points, n);
            let noise = if n > 3 {
                NoiseChoice::Given(1e-13)
            } else {
                NoiseChoice::Given(2e-13)
            };
            let r = reduce(&m, noise).unwrap();
            assert_eq!(r.sets.len(), loops * points);
            let g = compare(&r, m.facility.as_ref().unwrap()).unwrap();
            assert_eq!(g.compared, loops * points);
            assert!(g.max() < 1e-12, "{psu}: {g:?}");
            assert_eq!(r.means.len(), points);
            assert_eq!(r.means[0].loops, loops);
            assert_eq!(r.means[0].scatter_err.is_some(), loops >= 2);
        }
    }

    #[test]
    fn wrong_choices_show_up() {
        let m = synthetic(315.0, "deltafine", 2, 5, 4);
        // I0 at ibase instead of ibase·cos(tilt): a clearly different answer.
        let wrong = DyMeasurement {
            tilt_deg: 0.0,
            ..m.clone()
        };
        let r = reduce(&wrong, NoiseChoice::Given(1e-13)).unwrap();
        let g = compare(&r, m.facility.as_ref().unwrap()).unwrap();
        assert!(g.max() > 1e-4, "{g:?}");
    }

    /// A facility table that lacks a set, or holds sets the readings do not, is refused,
    /// with the set (1-based loop and point) or the count named.
    #[test]
    fn facility_tables_of_another_shape_are_refused() {
        let m = synthetic(315.0, "deltafine", 2, 5, 4);
        let r = reduce(&m, NoiseChoice::Given(1e-13)).unwrap();
        let mut short = m.facility.clone().unwrap();
        short[1].truncate(3);
        let e = compare(&r, &short).unwrap_err();
        assert_eq!(
            e,
            CompareError::Missing {
                loop_number: 2,
                point: 4
            }
        );
        assert_eq!(
            e.to_string(),
            "the facility's results have no value for loop 2, point 4"
        );
        let mut long = m.facility.clone().unwrap();
        long.push(long[0][..2].to_vec());
        let e = compare(&r, &long).unwrap_err();
        assert_eq!(e, CompareError::Extra(2));
        assert_eq!(
            e.to_string(),
            "the facility's results hold 2 sets the raw readings do not have"
        );
    }

    #[test]
    fn truncated_last_loop_and_bad_inputs() {
        let mut m = synthetic(315.0, "deltafine", 3, 6, 4);
        m.loops[2].sets.truncate(4);
        if let Some(f) = m.facility.as_mut() {
            f[2].truncate(4);
        }
        let r = reduce(&m, NoiseChoice::Given(1e-13)).unwrap();
        assert_eq!(r.sets.len(), 16);
        assert_eq!(r.means[3].loops, 3);
        assert_eq!(r.means[5].loops, 2);
        assert!(compare(&r, m.facility.as_ref().unwrap()).unwrap().max() < 1e-12);

        // Three-point sets leave no residual: no pooled noise estimate.
        let three = synthetic(315.0, "deltafine", 2, 3, 3);
        assert_eq!(
            reduce(&three, NoiseChoice::Pooled).unwrap_err(),
            ReductionError::NoNoiseEstimate
        );

        let mut bad = m.clone();
        bad.loops[1].sets[2].currents_a = vec![0.5; 4];
        let e = reduce(&bad, NoiseChoice::Given(1e-13)).unwrap_err();
        assert!(
            matches!(
                &e,
                ReductionError::Set {
                    loop_number: 2,
                    point: 3,
                    error: FitError::Singular { .. }
                }
            ),
            "{e}"
        );
        assert!(e.to_string().starts_with("loop 2, point 3: "));
        let mut bad = m.clone();
        bad.beam.sigma_a = -1.0;
        assert!(
            reduce(&bad, NoiseChoice::Pooled)
                .unwrap_err()
                .to_string()
                .contains("beam.sigma")
        );
        let mut bad = m.clone();
        bad.wratio = f64::NAN;
        assert!(
            reduce(&bad, NoiseChoice::Pooled)
                .unwrap_err()
                .to_string()
                .contains("phasecoil.wratio")
        );
        let mut bad = m.clone();
        bad.loops[0].sets[0].readings_a[1] = f64::NAN;
        assert!(matches!(
            reduce(&bad, NoiseChoice::Given(1e-13)).unwrap_err(),
            ReductionError::Set {
                loop_number: 1,
                point: 1,
                error: FitError::NonFinite { .. }
            }
        ));
        assert!(reduce(&m, NoiseChoice::Given(-1.0)).is_err());
        for s in [0.0, f64::INFINITY, f64::NAN] {
            assert!(
                matches!(
                    reduce(&m, NoiseChoice::Given(s)),
                    Err(ReductionError::Calibration { field: "noise", .. })
                ),
                "noise {s}"
            );
        }
    }

    /// The counting-noise model: κ pooled from the residuals of every set, each set's
    /// uncertainty from it; sets that leave no residual give no κ.
    #[test]
    fn pooled_shot_noise() {
        let mut m = synthetic(315.0, "deltafine", 2, 4, 4);
        for (k, l) in m.loops.iter_mut().enumerate() {
            for (j, set) in l.sets.iter_mut().enumerate() {
                for (i, y) in set.readings_a.iter_mut().enumerate() {
                    *y += 1e-13 * ((17 * k + 5 * j + 3 * i) as f64).sin();
                }
            }
        }
        let r = reduce(&m, NoiseChoice::PooledShot).unwrap();
        assert_eq!(r.sets.len(), 8);
        assert!(r.noise_a > 0.0 && r.noise_a.is_finite(), "{}", r.noise_a);
        let white = reduce(&m, NoiseChoice::Pooled).unwrap();
        for (shot, white) in r.sets.iter().zip(&white.sets) {
            assert_eq!(shot.fit, white.fit);
            assert!(shot.estimate.p_mag_err > 0.0, "{:?}", shot.estimate);
        }
        let three = synthetic(315.0, "deltafine", 2, 3, 3);
        assert_eq!(
            reduce(&three, NoiseChoice::PooledShot).unwrap_err(),
            ReductionError::NoNoiseEstimate
        );
    }

    #[test]
    fn polyval_is_horner() {
        assert_eq!(polyval(&[2.0, -3.0, 1.0], 2.0), 3.0);
        assert_eq!(polyval(&[], 2.0), 0.0);
    }
}
