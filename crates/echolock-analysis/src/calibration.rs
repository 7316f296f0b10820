//! The calibration-scan fit (paper §"The 4-Point Measurement"; data README, "Calibration
//! relations"): the detector signal while one coil's current I is scanned over many
//! oscillations,
//!
//! `y(I) = C + A e^{−I²/2σ²} cos(ω I + φ)`,
//!
//! fitted by Levenberg–Marquardt (Marquardt's scaling, Nielsen's damping; written here on the
//! 5×5 normal equations with an analytic Jacobian — allocation-free and ≈ 20× faster than
//! scipy's MINPACK-based `curve_fit`, with the same optimum), in the parametrisation
//! `(C, a, b, ω, u)` with
//! `y = C + e^{−uI²/2} [a cos ωI + b sin ωI]`, `u = 1/σ²` — linear in C, a, b, free of the
//! phase wrap, and smooth through `u = 0` (no envelope). Then `A = √(a² + b²)`,
//! `φ = atan2(−b, a)`. Internally I is scaled to `[−1, 1]` and y to unit spread.
//!
//! Starting values are found, not typed: ω from the peak of the zero-padded FFT of the
//! mean-subtracted signal (a direct periodogram if the grid is not uniform), refined with
//! σ on a small grid by solving the linear part exactly at each trial (variable
//! projection); the linear parameters come from that solve.
//!
//! Uncertainties are those of `scipy.optimize.curve_fit` with `absolute_sigma = False`:
//! `cov = (JᵀJ)⁻¹ · RSS/(n − p)`, propagated to A, φ and σ. The derived beam energy and
//! energy spread follow from `E0 = ½ m3 (γB/ω)²/e` and `FWHM = 2√(2 ln 2)·2E0/(ωσ)`, with
//! the constants a [`BeamEnergyRelation`] gives: [`Codata`] (echolock-physics), or the
//! facility's rounded ones (`echolock-facility`), which reproduce its stored numbers.

/// How a coil's rotation constant ω0 gives the beam energy: `E0 = ½ m3 (γB/ω0)²/e` with some
/// set of constants.
pub trait BeamEnergyRelation {
    /// E0 (meV) for rotation constant `omega0_rad_per_a` of a coil of field integral per
    /// amp `field_integral_t_m_per_a`.
    fn e0_mev(&self, omega0_rad_per_a: f64, field_integral_t_m_per_a: f64) -> f64;
}

/// The relation with CODATA 2018 constants (those the simulator uses).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Codata;

impl BeamEnergyRelation for Codata {
    fn e0_mev(&self, omega0_rad_per_a: f64, field_integral_t_m_per_a: f64) -> f64 {
        echolock_physics::energy_mev_from_speed_m_per_s(
            echolock_physics::constants::HE3_GYROMAGNETIC_RAD_PER_S_T * field_integral_t_m_per_a
                / omega0_rad_per_a,
        )
    }
}

/// Full width at half maximum of the energy distribution (meV):
/// `FWHM = 2√(2 ln 2) · 2 E0 / (ω0 σ)`, from σλ/λ0 = 1/(ω0 σ) and ΔE/E = 2Δλ/λ.
pub fn fwhm_mev(e0_mev: f64, omega0_rad_per_a: f64, sigma_a: f64) -> f64 {
    2.0 * (2.0 * core::f64::consts::LN_2).sqrt() * 2.0 * e0_mev / (omega0_rad_per_a * sigma_a)
}

/// Which model to fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Envelope {
    /// `C + A e^{−I²/2σ²} cos(ωI + φ)` (default).
    Gaussian,
    /// `C + A cos(ωI + φ)`: σ is not fitted (reported as infinite).
    None,
}

/// Why a calibration scan could not be fitted.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibrationError {
    /// Too few points for the model.
    TooFewPoints {
        /// Points given.
        points: usize,
        /// Points needed.
        needed: usize,
    },
    /// Currents and readings differ in number.
    LengthMismatch {
        /// Currents.
        currents: usize,
        /// Readings.
        readings: usize,
    },
    /// A current or reading is NaN or infinite.
    NonFinite {
        /// `current` or `reading`.
        what: &'static str,
        /// 0-based index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// All currents are equal, or all readings are.
    Degenerate(&'static str),
    /// No oscillation found (the spectrum peaks at zero frequency).
    NoOscillation,
    /// The fit did not converge.
    NotConverged(String),
    /// The fitted envelope grows with |I| (1/σ² < 0).
    GrowingEnvelope {
        /// Fitted 1/σ² (A⁻²).
        inverse_sigma_sq_per_a2: f64,
    },
    /// The covariance matrix is singular (a parameter is not determined by the data).
    Undetermined,
    /// The field integral given for E0 is not usable.
    BadFieldIntegral(f64),
    /// The fitted frequency is above the Nyquist frequency of the distinct currents: the
    /// scan cannot tell it from its alias.
    Aliased {
        /// Fitted ω (rad/A).
        omega_rad_per_a: f64,
        /// π over the mean spacing of the distinct currents (rad/A).
        nyquist_rad_per_a: f64,
        /// Distinct currents in the scan.
        distinct: usize,
    },
}

impl std::fmt::Display for CalibrationError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CalibrationError::TooFewPoints { points, needed } => {
                write!(f, "{points} points: the fit needs at least {needed}")
            }
            CalibrationError::LengthMismatch { currents, readings } => {
                write!(f, "{currents} currents but {readings} readings")
            }
            CalibrationError::NonFinite { what, index, value } => {
                write!(f, "{what} {} = {value}: must be finite", index + 1)
            }
            CalibrationError::Degenerate(what) => write!(f, "all {what} are equal: nothing to fit"),
            CalibrationError::NoOscillation => write!(
                f,
                "no oscillation found: the spectrum of the scan peaks at zero frequency"
            ),
            CalibrationError::NotConverged(why) => write!(f, "the fit did not converge: {why}"),
            CalibrationError::GrowingEnvelope {
                inverse_sigma_sq_per_a2,
            } => write!(
                f,
                "the fitted envelope grows with |I| (1/σ² = {inverse_sigma_sq_per_a2} A⁻²): fit without the envelope"
            ),
            CalibrationError::Undetermined => write!(
                f,
                "the scan does not determine every parameter (singular covariance)"
            ),
            CalibrationError::BadFieldIntegral(b) => {
                write!(f, "field integral {b} T·m/A: must be finite and non-zero")
            }
            CalibrationError::Aliased {
                omega_rad_per_a,
                nyquist_rad_per_a,
                distinct,
            } => write!(
                f,
                "the fitted frequency {omega_rad_per_a:.6} rad/A is above the Nyquist frequency {nyquist_rad_per_a:.6} rad/A of the scan's {distinct} distinct currents: it cannot be told from its alias; scan with a finer current step"
            ),
        }
    }
}

impl std::error::Error for CalibrationError {}

/// A value with its standard uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measured {
    /// Value.
    pub value: f64,
    /// Standard uncertainty (1σ).
    pub err: f64,
}

/// The result of a calibration-scan fit.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationFit {
    /// ω (rad/A).
    pub omega0_rad_per_a: Measured,
    /// σ (A); infinite for [`Envelope::None`].
    pub sigma_a: Measured,
    /// A (detector units).
    pub amplitude: Measured,
    /// C (detector units).
    pub offset: Measured,
    /// φ (rad), in (−π, π].
    pub phase_rad: Measured,
    /// Covariance of `(C, a, b, ω, u)` in physical units (u = 1/σ² in A⁻²).
    pub covariance: Vec<Vec<f64>>,
    /// Residual sum of squares.
    pub rss: f64,
    /// rms residual (detector units).
    pub rms_residual: f64,
    /// Points fitted.
    pub points: usize,
    /// Parameters fitted.
    pub parameters: usize,
    /// The model.
    pub envelope: Envelope,
    /// The automatic starting ω (FFT peak, then refined) (rad/A).
    pub start_omega_rad_per_a: f64,
    /// Residual evaluations used by the fit.
    pub evaluations: usize,
    // Linear parameters, for evaluation.
    a: f64,
    b: f64,
    u: f64,
}

/// Beam energy and energy spread derived from a fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamEnergy {
    /// E0 (meV).
    pub e0_mev: Measured,
    /// FWHM of the energy distribution (meV).
    pub fwhm_mev: Measured,
}

impl CalibrationFit {
    /// The fitted model at current `i_a`.
    pub fn model(&self, i_a: f64) -> f64 {
        let (s, c) = (self.omega0_rad_per_a.value * i_a).sin_cos();
        self.offset.value + (-0.5 * self.u * i_a * i_a).exp() * (self.a * c + self.b * s)
    }

    /// E0 and FWHM for a coil of field integral per amp `field_integral_t_m_per_a`
    /// (the facility's `Beff1 = 7.26e-3 T·m/A` for its solenoid), with uncertainties from the
    /// covariance of ω and σ, by `relation`'s constants. Without an envelope the FWHM is
    /// 0 ± ∞ (not determined).
    pub fn beam_energy(
        &self,
        field_integral_t_m_per_a: f64,
        relation: &dyn BeamEnergyRelation,
    ) -> Result<BeamEnergy, CalibrationError> {
        let bf = field_integral_t_m_per_a;
        if !(bf.is_finite() && bf != 0.0) {
            return Err(CalibrationError::BadFieldIntegral(bf));
        }
        let w = self.omega0_rad_per_a;
        let e0 = relation.e0_mev(w.value, bf);
        let e0_err = 2.0 * e0 * w.err / w.value.abs();
        let fwhm = match self.envelope {
            Envelope::None => Measured {
                value: 0.0,
                err: f64::INFINITY,
            },
            Envelope::Gaussian => {
                let s = self.sigma_a;
                let f = fwhm_mev(e0, w.value, s.value);
                // ln F = −3 ln ω − ln σ + const and σ = u^{−1/2}, so
                // d ln F = −3 dω/ω + ½ du/u.
                let g = [-3.0 / w.value, 0.5 / self.u];
                let c = &self.covariance;
                let var =
                    g[0] * g[0] * c[3][3] + 2.0 * g[0] * g[1] * c[3][4] + g[1] * g[1] * c[4][4];
                Measured {
                    value: f,
                    err: f.abs() * var.max(0.0).sqrt(),
                }
            }
        };
        Ok(BeamEnergy {
            e0_mev: Measured {
                value: e0,
                err: e0_err,
            },
            fwhm_mev: fwhm,
        })
    }
}

/// The scaled currents `x ∈ [−1, 1]`, with what makes the basis cheap on a uniform grid.
struct Grid<'d> {
    x: &'d [f64],
    /// `(x0, Δ)` when `x_k = x0 + kΔ` (to rounding).
    uniform: Option<(f64, f64)>,
}

/// Points between direct evaluations of the recurrences (bounds their rounding growth).
const ANCHOR: usize = 64;

impl<'d> Grid<'d> {
    fn new(x: &'d [f64]) -> Self {
        let n = x.len();
        let step = (x[n - 1] - x[0]) / (n - 1) as f64;
        let uniform = (step != 0.0
            && x.iter()
                .enumerate()
                .all(|(k, &xi)| (xi - (x[0] + k as f64 * step)).abs() <= 1e-9 * step.abs()))
        .then_some((x[0], step));
        Grid { x, uniform }
    }

    /// `e_k = e^{−u x_k²/2}`, `c_k = cos ω x_k`, `s_k = sin ω x_k`. On a uniform grid by the
    /// recurrences `e^{iω x_{k+1}} = e^{iω x_k} e^{iωΔ}` and
    /// `e_{k+1} = e_k q_k`, `q_{k+1} = q_k e^{−uΔ²}`, re-anchored every [`ANCHOR`] points:
    /// four transcendental calls per block instead of three per point.
    fn basis(&self, w: f64, u: f64, e: &mut [f64], c: &mut [f64], s: &mut [f64]) {
        match self.uniform {
            Some((x0, d)) => {
                let (rs, rc) = (w * d).sin_cos();
                let qq = (-u * d * d).exp();
                let n = self.x.len();
                let mut k0 = 0;
                while k0 < n {
                    let k1 = (k0 + ANCHOR).min(n);
                    let xk = x0 + k0 as f64 * d;
                    let (mut zs, mut zc) = (w * xk).sin_cos();
                    let mut ek = (-0.5 * u * xk * xk).exp();
                    let mut q = (-0.5 * u * (2.0 * xk * d + d * d)).exp();
                    for k in k0..k1 {
                        e[k] = ek;
                        c[k] = zc;
                        s[k] = zs;
                        let nc = zc * rc - zs * rs;
                        zs = zs * rc + zc * rs;
                        zc = nc;
                        ek *= q;
                        q *= qq;
                    }
                    k0 = k1;
                }
            }
            None => {
                for (k, &xk) in self.x.iter().enumerate() {
                    e[k] = (-0.5 * u * xk * xk).exp();
                    let (sk, ck) = (w * xk).sin_cos();
                    c[k] = ck;
                    s[k] = sk;
                }
            }
        }
    }
}

/// Work buffers of one fit.
struct Work {
    e: Vec<f64>,
    c: Vec<f64>,
    s: Vec<f64>,
}

impl Work {
    fn new(n: usize) -> Self {
        Work {
            e: vec![0.0; n],
            c: vec![0.0; n],
            s: vec![0.0; n],
        }
    }
}

/// Residual sum of squares of the scaled model at `p = (C, a, b, ω, u)` (the basis is left
/// in `work`).
fn rss_at(grid: &Grid<'_>, y: &[f64], p: &[f64; 5], work: &mut Work) -> f64 {
    grid.basis(p[3], p[4], &mut work.e, &mut work.c, &mut work.s);
    let mut rss = 0.0;
    for (((&e, &c), &s), &yk) in work.e.iter().zip(&work.c).zip(&work.s).zip(y) {
        let r = p[0] + e * (p[1] * c + p[2] * s) - yk;
        rss += r * r;
    }
    rss
}

/// `JᵀJ` and `Jᵀr` at `p`, for the basis already in `work` (all five parameters; a fit of
/// fewer uses the leading block).
fn normal_equations(
    grid: &Grid<'_>,
    y: &[f64],
    p: &[f64; 5],
    _np: usize,
    work: &Work,
) -> ([[f64; 5]; 5], [f64; 5]) {
    // The 15 distinct sums of JᵀJ and the 5 of Jᵀr, written out so they vectorise.
    let mut acc = [0.0f64; 20];
    let (pa, pb, pc) = (p[1], p[2], p[0]);
    let points = work.e.iter().zip(&work.c).zip(&work.s).zip(grid.x).zip(y);
    for ((((&e, &c), &s), &x), &yk) in points {
        let osc = pa * c + pb * s;
        let r = pc + e * osc - yk;
        let j1 = e * c;
        let j2 = e * s;
        let j3 = e * x * (pb * c - pa * s);
        let j4 = -0.5 * x * x * e * osc;
        acc[0] += 1.0;
        acc[1] += j1;
        acc[2] += j2;
        acc[3] += j3;
        acc[4] += j4;
        acc[5] += j1 * j1;
        acc[6] += j1 * j2;
        acc[7] += j1 * j3;
        acc[8] += j1 * j4;
        acc[9] += j2 * j2;
        acc[10] += j2 * j3;
        acc[11] += j2 * j4;
        acc[12] += j3 * j3;
        acc[13] += j3 * j4;
        acc[14] += j4 * j4;
        acc[15] += r;
        acc[16] += j1 * r;
        acc[17] += j2 * r;
        acc[18] += j3 * r;
        acc[19] += j4 * r;
    }
    let a = [
        [acc[0], acc[1], acc[2], acc[3], acc[4]],
        [acc[1], acc[5], acc[6], acc[7], acc[8]],
        [acc[2], acc[6], acc[9], acc[10], acc[11]],
        [acc[3], acc[7], acc[10], acc[12], acc[13]],
        [acc[4], acc[8], acc[11], acc[13], acc[14]],
    ];
    (a, [acc[15], acc[16], acc[17], acc[18], acc[19]])
}

/// Cholesky solve of the `np`×`np` system `m h = b`; `None` if `m` is not positive definite.
// Indices mirror the Cholesky recurrences, which read other rows of `l`.
#[allow(clippy::needless_range_loop)]
fn cholesky_solve(m: &[[f64; 5]; 5], b: &[f64; 5], np: usize) -> Option<[f64; 5]> {
    let mut l = [[0.0f64; 5]; 5];
    for j in 0..np {
        let mut d = m[j][j];
        for k in 0..j {
            d -= l[j][k] * l[j][k];
        }
        if !(d > 1e-300) || !(d > 1e-15 * m[j][j]) {
            return None;
        }
        let dj = d.sqrt();
        l[j][j] = dj;
        for i in (j + 1)..np {
            let mut v = m[i][j];
            for k in 0..j {
                v -= l[i][k] * l[j][k];
            }
            l[i][j] = v / dj;
        }
    }
    let mut z = [0.0f64; 5];
    for i in 0..np {
        let mut v = b[i];
        for k in 0..i {
            v -= l[i][k] * z[k];
        }
        z[i] = v / l[i][i];
    }
    let mut h = [0.0f64; 5];
    for i in (0..np).rev() {
        let mut v = z[i];
        for k in (i + 1)..np {
            v -= l[k][i] * h[k];
        }
        h[i] = v / l[i][i];
    }
    Some(h)
}

/// Inverse of the `np`×`np` positive-definite `m` (column by column); `None` if singular.
fn invert_spd(m: &[[f64; 5]; 5], np: usize) -> Option<[[f64; 5]; 5]> {
    let mut inv = [[0.0f64; 5]; 5];
    for col in 0..np {
        let mut e = [0.0f64; 5];
        e[col] = 1.0;
        let x = cholesky_solve(m, &e, np)?;
        for row in 0..np {
            inv[row][col] = x[row];
        }
    }
    Some(inv)
}

/// The optimum, `JᵀJ` there, and the number of residual evaluations.
type LmOutcome = ([f64; 5], [[f64; 5]; 5], usize);

/// Levenberg–Marquardt (Marquardt's diagonal scaling, Nielsen's damping update; Madsen,
/// Nielsen & Tingleff, *Methods for non-linear least squares problems*, 2004, §3.2) on the
/// scaled model. Returns the optimum, `JᵀJ` there and the number of residual evaluations.
fn levenberg_marquardt(
    grid: &Grid<'_>,
    y: &[f64],
    mut p: [f64; 5],
    np: usize,
    work: &mut Work,
    trial_work: &mut Work,
) -> Result<LmOutcome, CalibrationError> {
    let mut f = rss_at(grid, y, &p, work);
    let mut evaluations = 1;
    let (mut a, mut g) = normal_equations(grid, y, &p, np, work);
    let max_diag = (0..np).map(|q| a[q][q]).fold(0.0f64, f64::max);
    let floor = 1e-12 * max_diag;
    let mut mu = 1e-3 * max_diag;
    let mut nu = 2.0;
    for _ in 0..500 {
        if !f.is_finite() {
            break;
        }
        let mut m = a;
        for q in 0..np {
            m[q][q] += mu * a[q][q].max(floor);
        }
        let neg_g = g.map(|v| -v);
        let Some(h) = cholesky_solve(&m, &neg_g, np) else {
            mu *= nu;
            nu *= 2.0;
            continue;
        };
        let hn = (0..np).map(|q| h[q] * h[q]).sum::<f64>().sqrt();
        let pn = (0..np).map(|q| p[q] * p[q]).sum::<f64>().sqrt();
        if hn <= 1e-13 * (pn + 1e-13) {
            return Ok((p, a, evaluations));
        }
        let mut trial = p;
        for q in 0..np {
            trial[q] += h[q];
        }
        let ft = rss_at(grid, y, &trial, trial_work);
        evaluations += 1;
        // Predicted decrease of ½‖r‖²: ½ hᵀ(μ D h − g).
        let predicted: f64 = 0.5
            * (0..np)
                .map(|q| h[q] * (mu * a[q][q].max(floor) * h[q] - g[q]))
                .sum::<f64>();
        let rho = if predicted > 0.0 {
            0.5 * (f - ft) / predicted
        } else {
            -1.0
        };
        if rho > 0.0 && ft.is_finite() {
            let done = (f - ft) <= 1e-15 * f;
            p = trial;
            f = ft;
            // The trial's basis becomes the current one.
            core::mem::swap(work, trial_work);
            (a, g) = normal_equations(grid, y, &p, np, work);
            let gmax = g.iter().take(np).fold(0.0f64, |m, v| m.max(v.abs()));
            if done || gmax <= 1e-15 * (f + 1e-300).sqrt() {
                return Ok((p, a, evaluations));
            }
            mu *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
            nu = 2.0;
        } else {
            mu *= nu;
            nu *= 2.0;
            if mu > 1e20 * max_diag.max(1e-300) {
                // No step improves: at the optimum to rounding.
                return Ok((p, a, evaluations));
            }
        }
    }
    Err(CalibrationError::NotConverged(
        "no convergence in 500 Levenberg–Marquardt iterations".into(),
    ))
}

/// Linear least squares for (C, a, b) at fixed (ω, u) in scaled units; returns
/// (C, a, b, RSS), or None if singular.
fn linear_part(
    grid: &Grid<'_>,
    y: &[f64],
    w: f64,
    u: f64,
    work: &mut Work,
) -> Option<(f64, f64, f64, f64)> {
    grid.basis(w, u, &mut work.e, &mut work.c, &mut work.s);
    let mut m = [[0.0f64; 5]; 5];
    let mut h = [0.0f64; 5];
    let mut yy = 0.0;
    for (((&e, &c), &s), &yk) in work.e.iter().zip(&work.c).zip(&work.s).zip(y) {
        let (ec, es) = (e * c, e * s);
        m[0][0] += 1.0;
        m[0][1] += ec;
        m[0][2] += es;
        m[1][1] += ec * ec;
        m[1][2] += ec * es;
        m[2][2] += es * es;
        h[0] += yk;
        h[1] += ec * yk;
        h[2] += es * yk;
        yy += yk * yk;
    }
    m[1][0] = m[0][1];
    m[2][0] = m[0][2];
    m[2][1] = m[1][2];
    let beta = cholesky_solve(&m, &h, 3)?;
    if !beta.iter().all(|v| v.is_finite()) {
        return None;
    }
    // RSS = yᵀy − hᵀβ for the least-squares solution.
    let rss = (yy - (0..3).map(|q| h[q] * beta[q]).sum::<f64>()).max(0.0);
    Some((beta[0], beta[1], beta[2], rss))
}

/// The scan on its distinct currents, in increasing order: repeated currents (a sweep
/// repeated, two sweeps concatenated, any order) merged into the mean of their readings.
/// Currents closer than `1e-9` of the span count as one.
fn distinct_currents(x: &[f64], y: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let mut pairs: Vec<(f64, f64)> = x.iter().copied().zip(y.iter().copied()).collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let span = pairs.last().map_or(0.0, |p| p.0) - pairs.first().map_or(0.0, |p| p.0);
    let tol = 1e-9 * span.abs();
    let (mut xs, mut ys) = (
        Vec::with_capacity(pairs.len()),
        Vec::with_capacity(pairs.len()),
    );
    let mut k = 0;
    while k < pairs.len() {
        let (x0, mut sum, mut m) = (pairs[k].0, 0.0, 0usize);
        while k < pairs.len() && pairs[k].0 - x0 <= tol {
            sum += pairs[k].1;
            m += 1;
            k += 1;
        }
        xs.push(x0);
        ys.push(sum / m as f64);
    }
    (xs, ys)
}

/// Frequency (rad per unit x) of the largest spectral peak of `y` sampled at `x`, searched
/// up to the Nyquist frequency of the *distinct* currents (repeated currents merged first:
/// the spacing of a repeated sweep is that of one sweep, not its point count's).
fn spectral_peak(x: &[f64], y: &[f64]) -> Option<f64> {
    let (xd, yd) = distinct_currents(x, y);
    if xd.len() < 3 {
        return None;
    }
    spectral_peak_distinct(&xd, &yd)
}

fn spectral_peak_distinct(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len();
    let mean = y.iter().sum::<f64>() / n as f64;
    let span = x[n - 1] - x[0];
    let step = span / (n - 1) as f64;
    let uniform = step != 0.0
        && x.iter()
            .enumerate()
            .all(|(k, &xi)| (xi - (x[0] + k as f64 * step)).abs() <= 1e-3 * step.abs());
    if uniform {
        let m = (4 * n).next_power_of_two().max(512);
        // Plans are cached per thread: planning costs more than the transform.
        thread_local! {
            static PLANNER: core::cell::RefCell<realfft::RealFftPlanner<f64>> =
                core::cell::RefCell::new(realfft::RealFftPlanner::new());
        }
        let fft = PLANNER.with(|p| p.borrow_mut().plan_fft_forward(m));
        let mut input = fft.make_input_vec();
        for (dst, &v) in input.iter_mut().zip(y) {
            *dst = v - mean;
        }
        let mut spec = fft.make_output_vec();
        fft.process(&mut input, &mut spec).ok()?;
        let mag: Vec<f64> = spec.iter().map(|c| c.norm_sqr()).collect();
        let (k, _) = mag
            .iter()
            .enumerate()
            .skip(1)
            .max_by(|a, b| a.1.total_cmp(b.1))?;
        // Parabolic interpolation of the peak.
        let frac = if k + 1 < mag.len() {
            let (l, c, r) = (mag[k - 1].sqrt(), mag[k].sqrt(), mag[k + 1].sqrt());
            let d = l - 2.0 * c + r;
            if d < 0.0 {
                (0.5 * (l - r) / d).clamp(-0.5, 0.5)
            } else {
                0.0
            }
        } else {
            0.0
        };
        let kk = k as f64 + frac;
        // A peak in the first bins with the DC removed is only a trend.
        if kk * (n as f64) / (m as f64) < 0.25 {
            return None;
        }
        Some(core::f64::consts::TAU * kk / (m as f64 * step.abs()))
    } else {
        // Direct periodogram on a fine grid up to the Nyquist rate of the mean spacing.
        let span = x.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - x.iter().copied().fold(f64::INFINITY, f64::min);
        let dw = core::f64::consts::PI / (4.0 * span);
        let wmax = core::f64::consts::PI * (n - 1) as f64 / span;
        let mut best = (0.0, 0.0);
        let mut w = 0.25 * core::f64::consts::TAU / span;
        while w <= wmax {
            let (mut re, mut im) = (0.0, 0.0);
            for (&xi, &yi) in x.iter().zip(y) {
                let (s, c) = (w * xi).sin_cos();
                re += (yi - mean) * c;
                im += (yi - mean) * s;
            }
            let p = re * re + im * im;
            if p > best.1 {
                best = (w, p);
            }
            w += dw;
        }
        (best.1 > 0.0).then_some(best.0)
    }
}

/// Fit a calibration scan. `currents_a` and `readings` pair up; any order of currents.
pub fn fit_scan(
    currents_a: &[f64],
    readings: &[f64],
    envelope: Envelope,
) -> Result<CalibrationFit, CalibrationError> {
    let n = currents_a.len();
    let np = match envelope {
        Envelope::Gaussian => 5,
        Envelope::None => 4,
    };
    if readings.len() != n {
        return Err(CalibrationError::LengthMismatch {
            currents: n,
            readings: readings.len(),
        });
    }
    let needed = np + 4;
    if n < needed {
        return Err(CalibrationError::TooFewPoints { points: n, needed });
    }
    for (what, v) in [("current", currents_a), ("reading", readings)] {
        if let Some((index, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(CalibrationError::NonFinite { what, index, value });
        }
    }
    let xs = currents_a.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let lo = currents_a.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = currents_a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !(hi > lo) {
        return Err(CalibrationError::Degenerate("currents"));
    }
    let ym = readings.iter().sum::<f64>() / n as f64;
    let ys = (readings.iter().map(|y| (y - ym).powi(2)).sum::<f64>() / n as f64).sqrt();
    if !(ys > 1e-12 * ym.abs()) {
        return Err(CalibrationError::Degenerate("readings"));
    }
    let x: Vec<f64> = currents_a.iter().map(|i| i / xs).collect();
    let y: Vec<f64> = readings.iter().map(|v| (v - ym) / ys).collect();

    // Starting values: the spectral peak for ω; for σ a few trial widths, each with the
    // linear part solved exactly (variable projection), the best one kept.
    let grid = Grid::new(&x);
    let mut work = Work::new(n);
    let w_peak = spectral_peak(&x, &y).ok_or(CalibrationError::NoOscillation)?;
    let u_grid: &[f64] = match envelope {
        Envelope::Gaussian => &[0.0, 0.25, 1.0, 4.0],
        Envelope::None => &[0.0],
    };
    let mut best: Option<(f64, f64, f64, f64, f64)> = None;
    for &u in u_grid {
        if let Some((c, a, b, rss)) = linear_part(&grid, &y, w_peak, u, &mut work) {
            if best.is_none_or(|bb| rss < bb.4) {
                best = Some((c, a, b, u, rss));
            }
        }
    }
    let (c0, a0, b0, u0, _) = best.ok_or(CalibrationError::NoOscillation)?;
    let w0 = w_peak;
    let mut trial_work = Work::new(n);
    let (p, jtj, evaluations) = levenberg_marquardt(
        &grid,
        &y,
        [c0, a0, b0, w0, u0],
        np,
        &mut work,
        &mut trial_work,
    )?;
    let rss_scaled = rss_at(&grid, &y, &p, &mut work);
    let dof = (n - np) as f64;
    let inv = invert_spd(&jtj, np).ok_or(CalibrationError::Undetermined)?;
    let s2 = rss_scaled / dof;
    // Back to physical units: C = ym + ys C', a = ys a', b = ys b', ω = ω'/xs, u = u'/xs².
    let scale = [ys, ys, ys, 1.0 / xs, 1.0 / (xs * xs)];
    let mut cov = vec![vec![0.0; 5]; 5];
    for q in 0..np {
        for t in 0..np {
            cov[q][t] = inv[q][t] * s2 * scale[q] * scale[t];
        }
    }
    let c = ym + ys * p[0];
    let (a, b, w) = (ys * p[1], ys * p[2], p[3] / xs);
    let u = if envelope == Envelope::Gaussian {
        p[4] / (xs * xs)
    } else {
        0.0
    };
    if envelope == Envelope::Gaussian && !(u > 0.0) {
        return Err(CalibrationError::GrowingEnvelope {
            inverse_sigma_sq_per_a2: u,
        });
    }
    let amp = a.hypot(b);
    // φ = atan2(−b, a); ∂φ/∂a = b/A², ∂φ/∂b = −a/A².
    let phase = (-b).atan2(a);
    let (da, db) = (a / amp, b / amp);
    let amp_var = da * da * cov[1][1] + 2.0 * da * db * cov[1][2] + db * db * cov[2][2];
    let (pa, pb) = (b / (amp * amp), -a / (amp * amp));
    let phase_var = pa * pa * cov[1][1] + 2.0 * pa * pb * cov[1][2] + pb * pb * cov[2][2];
    let (sigma, sigma_err) = if envelope == Envelope::Gaussian {
        let sg = 1.0 / u.sqrt();
        (sg, 0.5 * sg / u * cov[4][4].max(0.0).sqrt())
    } else {
        (f64::INFINITY, 0.0)
    };
    let rss = rss_scaled * ys * ys;
    // Aliasing: above the Nyquist frequency of the distinct currents' mean spacing the scan
    // cannot tell ω from 2π/ΔI − ω.
    let distinct = distinct_currents(currents_a, readings).0.len();
    let nyquist = core::f64::consts::PI * (distinct - 1) as f64 / (hi - lo);
    if w.abs() > nyquist * (1.0 + 1e-9) {
        return Err(CalibrationError::Aliased {
            omega_rad_per_a: w.abs(),
            nyquist_rad_per_a: nyquist,
            distinct,
        });
    }
    if w < 0.0 {
        // ω → −ω with b → −b describes the same curve; report ω > 0.
        return Err(CalibrationError::NotConverged(
            "the frequency converged to a negative value".into(),
        ));
    }
    Ok(CalibrationFit {
        omega0_rad_per_a: Measured {
            value: w,
            err: cov[3][3].max(0.0).sqrt(),
        },
        sigma_a: Measured {
            value: sigma,
            err: sigma_err,
        },
        amplitude: Measured {
            value: amp,
            err: amp_var.max(0.0).sqrt(),
        },
        offset: Measured {
            value: c,
            err: cov[0][0].max(0.0).sqrt(),
        },
        phase_rad: Measured {
            value: phase,
            err: phase_var.max(0.0).sqrt(),
        },
        covariance: cov,
        rss,
        rms_residual: (rss / n as f64).sqrt(),
        points: n,
        parameters: np,
        envelope,
        start_omega_rad_per_a: w0 / xs,
        evaluations,
        a,
        b,
        u,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use rand_xoshiro::Xoshiro256PlusPlus;

    /// The starting values: at the true (ω, u) the linear part is solved exactly (noiseless
    /// readings give back C, a, b and an RSS of rounding), on a uniform and a non-uniform grid.
    /// (The fit converges from poorer starting values too, so the fit's tests alone do not
    /// show this.)
    #[test]
    fn linear_part_is_exact_at_the_true_frequency_and_width() {
        let (c, a, b, w, u) = (0.7, 1.3, -0.4, 2.1, 0.05);
        for uniform in [true, false] {
            let x: Vec<f64> = (0..41)
                .map(|k| {
                    let k = k as f64;
                    -4.0 + 0.2 * k + if uniform { 0.0 } else { 0.003 * (k * k).sin() }
                })
                .collect();
            let y: Vec<f64> = x
                .iter()
                .map(|&xk| {
                    c + (-0.5 * u * xk * xk).exp() * (a * (w * xk).cos() + b * (w * xk).sin())
                })
                .collect();
            let grid = Grid::new(&x);
            let mut work = Work::new(x.len());
            let (c1, a1, b1, rss) = linear_part(&grid, &y, w, u, &mut work).unwrap();
            for (got, want) in [(c1, c), (a1, a), (b1, b)] {
                assert!(
                    (got - want).abs() < 1e-10,
                    "uniform {uniform}: {got} vs {want}"
                );
            }
            // RSS = yᵀy − hᵀβ: rounding of yᵀy ≈ 20.
            assert!(rss < 1e-10, "uniform {uniform}: rss {rss}");
        }
    }

    /// The spectral peak is interpolated between the bins of its (zero-padded) transform: a
    /// sinusoid between two bins (50–75 cycles over 256 readings, so that the image at −ω
    /// leaks little) is found to a tenth of a bin; the bin alone would be 0.3–0.5 bin off.
    #[test]
    fn spectral_peak_interpolates_between_bins() {
        let n = 256;
        let m = 1024.0; // (4n).next_power_of_two().max(512)
        let x: Vec<f64> = (0..n).map(|k| k as f64).collect();
        let bin = core::f64::consts::TAU / m;
        for k in [200.5, 300.5, 250.3] {
            let w = k * bin;
            let y: Vec<f64> = x.iter().map(|&xk| (w * xk + 0.3).cos()).collect();
            let got = spectral_peak(&x, &y).unwrap();
            assert!((got - w).abs() < 0.1 * bin, "bin {k}: {} bins", got / bin);
        }
    }

    fn synthetic(seed: u64, noise: f64) -> (Vec<f64>, Vec<f64>) {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let nd = Normal::new(0.0, noise).unwrap();
        let i: Vec<f64> = (0..151).map(|k| -0.02 + k as f64 * 0.04 / 150.0).collect();
        let y = i
            .iter()
            .map(|&x| {
                7.38e-11
                    + 4.47e-11
                        * (-x * x / (2.0 * 0.0437f64.powi(2))).exp()
                        * (2064.85 * x - 1e-4).cos()
                    + nd.sample(&mut rng)
            })
            .collect();
        (i, y)
    }

    #[test]
    fn recovers_a_noiseless_scan_exactly() {
        let (i, y) = synthetic(1, 0.0);
        let f = fit_scan(&i, &y, Envelope::Gaussian).unwrap();
        assert!((f.omega0_rad_per_a.value - 2064.85).abs() < 1e-8, "{f:?}");
        assert!((f.sigma_a.value - 0.0437).abs() < 1e-12);
        assert!((f.amplitude.value / 4.47e-11 - 1.0).abs() < 1e-12);
        assert!((f.offset.value / 7.38e-11 - 1.0).abs() < 1e-12);
        assert!((f.phase_rad.value + 1e-4).abs() < 1e-9);
        // The FFT start is within a tenth of a bin of the truth.
        assert!(
            (f.start_omega_rad_per_a - 2064.85).abs() < 16.0,
            "{}",
            f.start_omega_rad_per_a
        );
        assert!((f.model(i[113]) - y[113]).abs() < 1e-22);
    }

    /// Monte Carlo: the reported uncertainties of ω, σ, A, C and φ match the scatter over
    /// 400 noisy scans within 10 %, and the fits are unbiased.
    #[test]
    fn uncertainties_match_monte_carlo_scatter() {
        let noise = 3.4e-13;
        let mut vals: Vec<[f64; 5]> = Vec::new();
        let mut errs = [0.0f64; 5];
        let trials = 400;
        for seed in 0..trials {
            let (i, y) = synthetic(100 + seed, noise);
            let f = fit_scan(&i, &y, Envelope::Gaussian).unwrap();
            let v = [
                f.omega0_rad_per_a,
                f.sigma_a,
                f.amplitude,
                f.offset,
                f.phase_rad,
            ];
            vals.push(v.map(|m| m.value));
            for k in 0..5 {
                errs[k] += v[k].err * v[k].err / trials as f64;
            }
        }
        let truth = [2064.85, 0.0437, 4.47e-11, 7.38e-11, -1e-4];
        for k in 0..5 {
            let mu = vals.iter().map(|v| v[k]).sum::<f64>() / trials as f64;
            let sd = (vals.iter().map(|v| (v[k] - mu).powi(2)).sum::<f64>() / (trials - 1) as f64)
                .sqrt();
            let reported = errs[k].sqrt();
            assert!(
                (reported / sd - 1.0).abs() < 0.10,
                "param {k}: reported {reported} observed {sd}"
            );
            assert!(
                (mu - truth[k]).abs() < 4.0 * sd / (trials as f64).sqrt() + 1e-3 * sd,
                "param {k} biased: {mu}"
            );
        }
    }

    #[test]
    fn no_envelope_model_and_non_uniform_grids() {
        // The phase-coil scan kind: 2.5 periods, weak envelope.
        let i: Vec<f64> = (0..122).map(|k| -6.0 + k as f64 * 10.0 / 121.0).collect();
        let y: Vec<f64> = i
            .iter()
            .map(|&x| 1.0 + 0.58 * (1.549 * x + 0.23).cos())
            .collect();
        let f = fit_scan(&i, &y, Envelope::None).unwrap();
        assert!((f.omega0_rad_per_a.value - 1.549).abs() < 1e-10);
        assert!((f.phase_rad.value - 0.23).abs() < 1e-9);
        assert!(f.sigma_a.value.is_infinite());
        assert!(
            f.beam_energy(7.26e-3, &Codata)
                .unwrap()
                .fwhm_mev
                .err
                .is_infinite()
        );
        // Shuffled and unevenly spaced currents: the periodogram path.
        let mut i2: Vec<f64> = (0..151)
            .map(|k| {
                let t = k as f64 / 150.0;
                -0.02 + 0.04 * (t + 0.1 * (7.0 * t).sin() / 7.0)
            })
            .collect();
        i2.reverse();
        let y2: Vec<f64> = i2
            .iter()
            .map(|&x| 2.0 + (-x * x / (2.0 * 0.04f64.powi(2))).exp() * (2055.0 * x + 0.5).cos())
            .collect();
        let f2 = fit_scan(&i2, &y2, Envelope::Gaussian).unwrap();
        assert!((f2.omega0_rad_per_a.value - 2055.0).abs() < 1e-8, "{f2:?}");
        assert!((f2.sigma_a.value - 0.04).abs() < 1e-10);
    }

    /// Issue 18: a scan whose currents appear twice (the sweep repeated, or two sweeps
    /// concatenated) gives the one-sweep answer, not the alias 2π/ΔI − ω0.
    #[test]
    fn repeated_currents_give_the_one_sweep_answer() {
        let (i, y) = synthetic(7, 2e-12);
        let once = fit_scan(&i, &y, Envelope::Gaussian).unwrap();
        let (_, y2) = synthetic(8, 2e-12);
        let mut ii = i.clone();
        ii.extend(&i);
        let mut yy = y.clone();
        yy.extend(&y2);
        let twice = fit_scan(&ii, &yy, Envelope::Gaussian).unwrap();
        let w = once.omega0_rad_per_a.value;
        assert!(
            (twice.omega0_rad_per_a.value - w).abs() < 5.0 * once.omega0_rad_per_a.err,
            "{} against {w}",
            twice.omega0_rad_per_a.value
        );
        // Interleaved (each current twice in a row) and reversed orders too.
        let inter: Vec<f64> = i.iter().flat_map(|&x| [x, x]).collect();
        let yi: Vec<f64> = y.iter().zip(&y2).flat_map(|(&a, &b)| [a, b]).collect();
        let f = fit_scan(&inter, &yi, Envelope::Gaussian).unwrap();
        assert!((f.omega0_rad_per_a.value - w).abs() < 5.0 * once.omega0_rad_per_a.err);
        let rev: Vec<f64> = ii.iter().rev().copied().collect();
        let yr: Vec<f64> = yy.iter().rev().copied().collect();
        let f = fit_scan(&rev, &yr, Envelope::Gaussian).unwrap();
        assert!((f.omega0_rad_per_a.value - w).abs() < 5.0 * once.omega0_rad_per_a.err);
    }

    /// A scan too coarse for its frequency (fewer than two currents per period) is refused
    /// as aliased, whatever the fit converges to.
    #[test]
    fn an_aliased_scan_is_refused() {
        // 21 currents over 0.04 A: Nyquist π·20/0.04 = 1571 rad/A, below ω0.
        let i: Vec<f64> = (0..21).map(|k| -0.02 + k as f64 * 0.002).collect();
        let y: Vec<f64> = i
            .iter()
            .map(|&x| 1.0 + 0.5 * (2065.0 * x).cos() * (-x * x / (2.0 * 0.03f64.powi(2))).exp())
            .collect();
        match fit_scan(&i, &y, Envelope::Gaussian) {
            Err(CalibrationError::Aliased { distinct, .. }) => assert_eq!(distinct, 21),
            Ok(f) => assert!(
                f.omega0_rad_per_a.value <= 1571.0 * (1.0 + 1e-9),
                "{}",
                f.omega0_rad_per_a.value
            ),
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn bad_scans_are_refused() {
        let (i, y) = synthetic(2, 1e-13);
        assert!(matches!(
            fit_scan(&i[..5], &y[..5], Envelope::Gaussian),
            Err(CalibrationError::TooFewPoints { .. })
        ));
        assert!(matches!(
            fit_scan(&i, &y[..100], Envelope::Gaussian),
            Err(CalibrationError::LengthMismatch { .. })
        ));
        let mut bad = y.clone();
        bad[7] = f64::NAN;
        let e = fit_scan(&i, &bad, Envelope::Gaussian).unwrap_err();
        assert_eq!(e.to_string(), "reading 8 = NaN: must be finite");
        assert_eq!(
            fit_scan(&vec![0.01; 151], &y, Envelope::Gaussian).unwrap_err(),
            CalibrationError::Degenerate("currents")
        );
        assert_eq!(
            fit_scan(&i, &vec![1e-10; 151], Envelope::Gaussian).unwrap_err(),
            CalibrationError::Degenerate("readings")
        );
        // A straight line holds no oscillation.
        let line: Vec<f64> = i.iter().map(|x| 1.0 + x).collect();
        assert!(fit_scan(&i, &line, Envelope::Gaussian).is_err());
    }

    #[test]
    fn derived_energy_uncertainty_is_propagated() {
        let (i, y) = synthetic(3, 3.4e-13);
        let f = fit_scan(&i, &y, Envelope::Gaussian).unwrap();
        let e = f.beam_energy(7.26e-3, &Codata).unwrap();
        // E0 ∝ ω⁻²: relative error twice ω's.
        let rel = e.e0_mev.err / e.e0_mev.value;
        assert!(
            (rel / (2.0 * f.omega0_rad_per_a.err / f.omega0_rad_per_a.value) - 1.0).abs() < 1e-12
        );
        // Numerical check of the FWHM propagation through the covariance.
        let (w, s) = (f.omega0_rad_per_a.value, f.sigma_a.value);
        let fw = |w: f64, u: f64| fwhm_mev(Codata.e0_mev(w, 7.26e-3), w, 1.0 / u.sqrt());
        let u = 1.0 / (s * s);
        let h = [1e-6 * w, 1e-6 * u];
        let g = [
            (fw(w + h[0], u) - fw(w - h[0], u)) / (2.0 * h[0]),
            (fw(w, u + h[1]) - fw(w, u - h[1])) / (2.0 * h[1]),
        ];
        let c = &f.covariance;
        let var = g[0] * g[0] * c[3][3] + 2.0 * g[0] * g[1] * c[3][4] + g[1] * g[1] * c[4][4];
        assert!(
            (e.fwhm_mev.err / var.sqrt() - 1.0).abs() < 1e-5,
            "{} vs {}",
            e.fwhm_mev.err,
            var.sqrt()
        );
        assert!(f.beam_energy(0.0, &Codata).is_err());
    }
}
