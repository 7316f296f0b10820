//! Fits of `H(f) = G e^{−2πifτ} / ((1 + if/f1)(1 + if/f2))` (paper eq. `transferfunction`,
//! `gainphase`) to the measured Bode data.
//!
//! * **Paper** ([`FitMethod::Paper`], the paper's way): first the gain
//!   `|H| = |G| / √((1 + (f/f1)²)(1 + (f/f2)²))` for |G|, f1, f2, weighted by the gain
//!   uncertainties; then, with f1 and f2 fixed, τ from the phase
//!   `arg H = arg G − 2πfτ − atan(f/f1) − atan(f/f2)`, which is linear in τ (weighted least
//!   squares, closed form, with the measured phases unwrapped against the model). The sign of
//!   G is the one whose phase fits better. The uncertainty of τ includes what it inherits
//!   from f1 and f2 (`σ_τ² = 1/Σwω² + gᵀ C_f g`, `g = ∂τ̂/∂(f1, f2)`).
//! * **Joint** ([`FitMethod::Joint`]): all four parameters at once on the complex ratio,
//!   residuals whitened by each harmonic's 2×2 covariance — the maximum-likelihood fit for
//!   Gaussian noise, and the default.
//!
//! Both are Levenberg–Marquardt (MINPACK's, crate `levenberg-marquardt`) with analytic
//! Jacobians, in the parameters `(G, ln f1, ln f2, τ)` so that the poles stay positive.
//! Parameter uncertainties are `(JᵀJ)⁻¹` of the whitened problem (the weights are the measured
//! uncertainties, so the covariance is not rescaled by χ²/dof; χ²/dof and its p-value are
//! reported as the goodness of fit). The poles are reported with `f1 ≤ f2`.
//!
//! **Starting values come from the data** ([`starting_values`]): `1/|H|²` is the quadratic
//! `(1 + f²/f1²)(1 + f²/f2²)/G²` in `f²`, so a weighted linear least-squares fit of
//! `1/g² = a + b f² + c f⁴` gives `G² = 1/a` and `1/f1², 1/f2²` as the roots of
//! `z² − (b/a) z + c/a`; the phase less the poles' part, unwrapped along the harmonics, is a
//! straight line `−arg G + 2πfτ`, whose slope is τ and whose intercept (0 or π) the sign of G.
//!
//! **Ambiguity.** On odd harmonics of f, a delay of half a period is a sign change
//! (`e^{−iπk} = −1`), so (G, τ) and (−G, τ ± 1/2f) fit exactly equally well. The fits report
//! the minimal-delay branch, `−1/(4f) < τ ≤ 1/(4f)`: choose the square-wave period longer
//! than 4τ (at 10 Hz, τ < 25 ms).

use super::bode::{BodeData, BodePoint};
use super::chi2::chi2_survival;
use super::error::ResponseError;
use echolock_physics::{ApparatusResponse, Complex64};
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::storage::Owned;
use nalgebra::{DMatrix, DVector, Dyn, OMatrix, OVector, U3, U4};

const TAU: f64 = core::f64::consts::TAU;
const PI: f64 = core::f64::consts::PI;

/// Which fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FitMethod {
    /// Complex ratio, all four parameters at once (default).
    Joint,
    /// The paper's: gain for G, f1, f2, then the phase for τ.
    Paper,
}

impl FitMethod {
    /// `joint` or `paper`.
    pub fn name(&self) -> &'static str {
        match self {
            FitMethod::Joint => "joint",
            FitMethod::Paper => "paper",
        }
    }

    /// From `joint` or `paper`.
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "joint" => Some(FitMethod::Joint),
            "paper" => Some(FitMethod::Paper),
            _ => None,
        }
    }
}

/// A fitted apparatus response with its uncertainties and goodness of fit.
#[derive(Clone, Debug, PartialEq)]
pub struct ResponseFit {
    /// The fit used.
    pub method: FitMethod,
    /// Best-fit parameters (`f1_hz ≤ f2_hz`).
    pub response: ApparatusResponse,
    /// Standard deviation of G (detector unit per A).
    pub dc_gain_err: f64,
    /// Standard deviation of f1 (Hz).
    pub f1_hz_err: f64,
    /// Standard deviation of f2 (Hz).
    pub f2_hz_err: f64,
    /// Standard deviation of τ (s).
    pub tau_s_err: f64,
    /// Covariance of (G, f1, f2, τ).
    pub covariance: [[f64; 4]; 4],
    /// χ² at the optimum.
    pub chi2: f64,
    /// Degrees of freedom, `2K − 4` for K harmonics.
    pub dof: usize,
    /// `P(χ²_dof ≥ chi2)`.
    pub p_value: f64,
    /// Harmonics fitted.
    pub harmonics: usize,
    /// The starting values found from the data.
    pub start: ApparatusResponse,
}

impl ResponseFit {
    /// χ²/dof.
    pub fn chi2_per_dof(&self) -> f64 {
        self.chi2 / self.dof as f64
    }
}

/// `x` wrapped into (−π, π].
pub fn wrap_rad(x: f64) -> f64 {
    let y = x.rem_euclid(TAU);
    if y > PI { y - TAU } else { y }
}

/// `H` and its derivatives with respect to `(G, ln f1, ln f2, τ)` at `f_hz`.
fn model(f_hz: f64, p: &[f64; 4]) -> (Complex64, [Complex64; 4]) {
    let (g, f1, f2, tau) = (p[0], p[1].exp(), p[2].exp(), p[3]);
    let w = TAU * f_hz;
    let i = Complex64::new(0.0, 1.0);
    let p1 = Complex64::new(1.0, f_hz / f1);
    let p2 = Complex64::new(1.0, f_hz / f2);
    let base = Complex64::from_polar(1.0, -w * tau) / (p1 * p2);
    let h = g * base;
    (
        h,
        [
            base,
            h * i * (f_hz / f1) / p1,
            h * i * (f_hz / f2) / p2,
            -i * w * h,
        ],
    )
}

/// `L⁻¹` of the Cholesky factor of a 2×2 covariance `[[a, b], [b, c]]`: `(w11, w21, w22)`,
/// so that `(w11 e1, w21 e1 + w22 e2)` is white; circular if the matrix is singular.
fn whitening(a: f64, b: f64, c: f64) -> (f64, f64, f64) {
    if a > 0.0 {
        let l11 = a.sqrt();
        let l21 = b / l11;
        let s = c - l21 * l21;
        if s > 1e-12 * c && s > 0.0 {
            let l22 = s.sqrt();
            return (1.0 / l11, -l21 / (l11 * l22), 1.0 / l22);
        }
    }
    let s = (0.5 * (a + c)).sqrt();
    (1.0 / s, 0.0, 1.0 / s)
}

struct Joint {
    f: Vec<f64>,
    r: Vec<Complex64>,
    w: Vec<(f64, f64, f64)>,
    p: OVector<f64, U4>,
}

impl LeastSquaresProblem<f64, Dyn, U4> for Joint {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, U4>;
    type ParameterStorage = Owned<f64, U4>;

    fn set_params(&mut self, x: &OVector<f64, U4>) {
        self.p.copy_from(x);
    }

    fn params(&self) -> OVector<f64, U4> {
        self.p
    }

    fn residuals(&self) -> Option<OVector<f64, Dyn>> {
        let p = [self.p[0], self.p[1], self.p[2], self.p[3]];
        let mut out = DVector::zeros(2 * self.f.len());
        for (k, (&f, (&r, &(w11, w21, w22)))) in
            self.f.iter().zip(self.r.iter().zip(&self.w)).enumerate()
        {
            let e = r - model(f, &p).0;
            out[2 * k] = w11 * e.re;
            out[2 * k + 1] = w21 * e.re + w22 * e.im;
        }
        Some(out)
    }

    fn jacobian(&self) -> Option<OMatrix<f64, Dyn, U4>> {
        let p = [self.p[0], self.p[1], self.p[2], self.p[3]];
        let mut j = OMatrix::<f64, Dyn, U4>::zeros(2 * self.f.len());
        for (k, (&f, &(w11, w21, w22))) in self.f.iter().zip(&self.w).enumerate() {
            let (_, d) = model(f, &p);
            for (c, dc) in d.iter().enumerate() {
                j[(2 * k, c)] = -w11 * dc.re;
                j[(2 * k + 1, c)] = -(w21 * dc.re + w22 * dc.im);
            }
        }
        Some(j)
    }
}

struct Gain {
    f: Vec<f64>,
    g: Vec<f64>,
    inv_sigma: Vec<f64>,
    p: OVector<f64, U3>,
}

fn gain_model(f_hz: f64, p: &OVector<f64, U3>) -> (f64, [f64; 3]) {
    let r1 = f_hz / p[1].exp();
    let r2 = f_hz / p[2].exp();
    let m = p[0] / ((1.0 + r1 * r1) * (1.0 + r2 * r2)).sqrt();
    (
        m,
        [
            m / p[0],
            m * r1 * r1 / (1.0 + r1 * r1),
            m * r2 * r2 / (1.0 + r2 * r2),
        ],
    )
}

impl LeastSquaresProblem<f64, Dyn, U3> for Gain {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, U3>;
    type ParameterStorage = Owned<f64, U3>;

    fn set_params(&mut self, x: &OVector<f64, U3>) {
        self.p.copy_from(x);
    }

    fn params(&self) -> OVector<f64, U3> {
        self.p
    }

    fn residuals(&self) -> Option<OVector<f64, Dyn>> {
        Some(DVector::from_iterator(
            self.f.len(),
            self.f
                .iter()
                .zip(self.g.iter().zip(&self.inv_sigma))
                .map(|(&f, (&g, &w))| w * (g - gain_model(f, &self.p).0)),
        ))
    }

    fn jacobian(&self) -> Option<OMatrix<f64, Dyn, U3>> {
        let mut j = OMatrix::<f64, Dyn, U3>::zeros(self.f.len());
        for (k, (&f, &w)) in self.f.iter().zip(&self.inv_sigma).enumerate() {
            let (_, d) = gain_model(f, &self.p);
            for c in 0..3 {
                j[(k, c)] = -w * d[c];
            }
        }
        Some(j)
    }
}

/// `(JᵀJ)⁻¹` with column scaling (NaN where singular).
fn covariance_of(j: &DMatrix<f64>) -> DMatrix<f64> {
    let n = j.ncols();
    let scale: Vec<f64> = (0..n)
        .map(|c| {
            let s = j.column(c).norm();
            if s > 0.0 { 1.0 / s } else { 1.0 }
        })
        .collect();
    let mut js = j.clone();
    for (c, s) in scale.iter().enumerate() {
        js.column_mut(c).scale_mut(*s);
    }
    let a = js.transpose() * &js;
    let inv = match a.clone().cholesky() {
        Some(ch) => ch.inverse(),
        None => a
            .try_inverse()
            .unwrap_or_else(|| DMatrix::from_element(n, n, f64::NAN)),
    };
    DMatrix::from_fn(n, n, |r, c| {
        0.5 * (inv[(r, c)] + inv[(c, r)]) * scale[r] * scale[c]
    })
}

/// `(G, τ)` on the branch with `−1/(4f) < τ ≤ 1/(4f)`: on odd harmonics of `f`, a delay of
/// half a period `1/(2f)` is a change of sign. Returns the number of half periods moved.
fn minimal_delay_branch(g: &mut f64, tau: &mut f64, frequency_hz: f64) -> i64 {
    let half = 0.5 / frequency_hz;
    let shift = (*tau / half).round() as i64;
    *tau -= shift as f64 * half;
    if shift % 2 != 0 {
        *g = -*g;
    }
    shift
}

/// Assemble a fit from parameters `(G, ln f1, ln f2, τ)` and their covariance; moves
/// `(G, τ)` to the minimal-delay branch and sorts the poles.
fn assemble(
    method: FitMethod,
    mut p: [f64; 4],
    cov_log: &DMatrix<f64>,
    chi2: f64,
    harmonics: usize,
    start: ApparatusResponse,
    frequency_hz: f64,
) -> ResponseFit {
    let (mut g, mut tau) = (p[0], p[3]);
    let flipped = minimal_delay_branch(&mut g, &mut tau, frequency_hz) % 2 != 0;
    p[0] = g;
    p[3] = tau;
    let mut cov_log = cov_log.clone();
    if flipped {
        for i in 0..4 {
            if i != 0 {
                cov_log[(0, i)] = -cov_log[(0, i)];
                cov_log[(i, 0)] = -cov_log[(i, 0)];
            }
        }
    }
    let f = [1.0, p[1].exp(), p[2].exp(), 1.0];
    let mut order = [0usize, 1, 2, 3];
    if f[1] > f[2] {
        order = [0, 2, 1, 3];
    }
    let mut cov = [[0.0; 4]; 4];
    for (r, &or) in order.iter().enumerate() {
        for (c, &oc) in order.iter().enumerate() {
            cov[r][c] = cov_log[(or, oc)] * f[or] * f[oc];
        }
    }
    let value = |i: usize| if i == 1 || i == 2 { f[i] } else { p[i] };
    let dof = 2 * harmonics - 4;
    ResponseFit {
        method,
        response: ApparatusResponse {
            dc_gain: value(order[0]),
            f1_hz: value(order[1]),
            f2_hz: value(order[2]),
            tau_s: value(order[3]),
        },
        dc_gain_err: cov[0][0].sqrt(),
        f1_hz_err: cov[1][1].sqrt(),
        f2_hz_err: cov[2][2].sqrt(),
        tau_s_err: cov[3][3].sqrt(),
        covariance: cov,
        chi2,
        dof,
        p_value: chi2_survival(chi2, dof),
        harmonics,
        start,
    }
}

fn used(bode: &BodeData) -> Vec<&BodePoint> {
    bode.used().collect()
}

/// Solve the 3×3 system `m x = r` (Gaussian elimination with partial pivoting).
fn solve3(mut m: [[f64; 3]; 3], mut r: [f64; 3]) -> Option<[f64; 3]> {
    for col in 0..3 {
        let piv = (col..3).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        if !(m[piv][col].abs() > 1e-300) {
            return None;
        }
        m.swap(col, piv);
        r.swap(col, piv);
        let pivot = m[col];
        for row in col + 1..3 {
            let k = m[row][col] / pivot[col];
            for (x, p) in m[row].iter_mut().zip(pivot.iter()).skip(col) {
                *x -= k * p;
            }
            r[row] -= k * r[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..3).rev() {
        let mut s = r[row];
        for c in row + 1..3 {
            s -= m[row][c] * x[c];
        }
        x[row] = s / m[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Starting values from the data (see the module documentation): linear least squares on
/// `1/|H|²` for G, f1, f2; a straight line through the unwrapped phase for the sign of G
/// and τ.
pub fn starting_values(bode: &BodeData) -> ApparatusResponse {
    let pts = used(bode);
    let f_max = pts.last().map(|p| p.frequency_hz).unwrap_or(1.0);
    let f_min = pts.first().map(|p| p.frequency_hz).unwrap_or(1.0);
    let mut m = [[0.0; 3]; 3];
    let mut r = [0.0; 3];
    for p in &pts {
        let y = 1.0 / (p.gain * p.gain);
        let sy = 2.0 * p.gain_err / p.gain.powi(3);
        let w = 1.0 / (sy * sy).max(1e-300 * y * y);
        let v = (p.frequency_hz / f_max).powi(2);
        let basis = [1.0, v, v * v];
        for i in 0..3 {
            r[i] += w * basis[i] * y;
            for j in 0..3 {
                m[i][j] += w * basis[i] * basis[j];
            }
        }
    }
    let g1 = pts.first().map(|p| p.gain).unwrap_or(1.0);
    let (mut g, mut f1, mut f2) = (g1, 3.0 * f_max, 10.0 * f_max);
    if let Some([c0, c1, c2]) = solve3(m, r) {
        if c0 > 0.0 {
            g = 1.0 / c0.sqrt();
            let s = c1 / c0 / (f_max * f_max);
            let pr = c2 / c0 / f_max.powi(4);
            if s > 0.0 && pr > 0.0 {
                let disc = s * s - 4.0 * pr;
                if disc > 0.0 {
                    let z1 = 0.5 * (s + disc.sqrt());
                    let z2 = pr / z1;
                    f1 = 1.0 / z1.sqrt();
                    f2 = 1.0 / z2.sqrt();
                } else {
                    let z = 0.5 * s;
                    f1 = 0.9 / z.sqrt();
                    f2 = 1.1 / z.sqrt();
                }
            } else if s > 0.0 {
                f1 = 1.0 / s.sqrt();
            }
        }
    }
    let clamp = |x: f64| x.clamp(0.01 * f_min, 100.0 * f_max);
    let (f1, f2) = (clamp(f1), clamp(f2));

    // Phase less the poles' part, unwrapped along the harmonics: ψ = −arg G + ωτ.
    let mut psi: Vec<f64> = Vec::with_capacity(pts.len());
    for p in &pts {
        let a = (p.frequency_hz / f1).atan() + (p.frequency_hz / f2).atan();
        let mut v = wrap_rad(-(p.phase_rad + a));
        if let Some(&prev) = psi.last() {
            v += TAU * ((prev - v) / TAU).round();
        }
        psi.push(v);
    }
    let ws: Vec<f64> = pts
        .iter()
        .map(|p| 1.0 / p.phase_err_rad.powi(2).max(1e-300))
        .collect();
    let omega: Vec<f64> = pts.iter().map(|p| TAU * p.frequency_hz).collect();
    let sw: f64 = ws.iter().sum();
    let mw = ws.iter().zip(&omega).map(|(w, o)| w * o).sum::<f64>() / sw;
    let mp = ws.iter().zip(&psi).map(|(w, y)| w * y).sum::<f64>() / sw;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for ((w, o), y) in ws.iter().zip(&omega).zip(&psi) {
        sxy += w * (o - mw) * (y - mp);
        sxx += w * (o - mw) * (o - mw);
    }
    let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let intercept = mp - slope * mw;
    let sign = if intercept.cos() >= 0.0 { 1.0 } else { -1.0 };
    // Through the snapped intercept (a multiple of π).
    let c0 = PI * (intercept / PI).round();
    let mut tau = ws
        .iter()
        .zip(&omega)
        .zip(&psi)
        .map(|((w, o), y)| w * o * (y - c0))
        .sum::<f64>()
        / ws.iter().zip(&omega).map(|(w, o)| w * o * o).sum::<f64>();
    let mut g = sign * g;
    if !tau.is_finite() {
        tau = 0.0;
    }
    minimal_delay_branch(&mut g, &mut tau, bode.frequency_hz);
    ApparatusResponse {
        dc_gain: g,
        f1_hz: f1,
        f2_hz: f2,
        tau_s: tau,
    }
}

fn lm_failed(what: &str, r: &levenberg_marquardt::MinimizationReport<f64>) -> ResponseError {
    ResponseError::FitFailed {
        detail: format!(
            "{what}: Levenberg–Marquardt stopped ({:?}) after {} evaluations",
            r.termination, r.number_of_evaluations
        ),
    }
}

/// The paper's way: the gain for |G|, f1, f2, then τ (and the sign of G) from the phase.
pub fn fit_paper(bode: &BodeData) -> Result<ResponseFit, ResponseError> {
    let start = starting_values(bode);
    let pts = used(bode);
    let k = pts.len();
    let problem = Gain {
        f: pts.iter().map(|p| p.frequency_hz).collect(),
        g: pts.iter().map(|p| p.gain).collect(),
        inv_sigma: pts.iter().map(|p| 1.0 / p.gain_err).collect(),
        p: OVector::<f64, U3>::new(start.dc_gain.abs(), start.f1_hz.ln(), start.f2_hz.ln()),
    };
    let (problem, report) = LevenbergMarquardt::new().minimize(problem);
    if !report.termination.was_successful() {
        return Err(lm_failed("paper fit (gain)", &report));
    }
    let gp = problem.p;
    let jg = problem
        .jacobian()
        .unwrap_or_else(|| OMatrix::<f64, Dyn, U3>::zeros(k));
    let jg = DMatrix::from_fn(k, 3, |r, c| jg[(r, c)]);
    let cov3 = covariance_of(&jg);
    let chi2_gain = 2.0 * report.objective_function;

    // τ from the phase, f1 and f2 fixed; both signs of G tried.
    let f1 = gp[1].exp();
    let f2 = gp[2].exp();
    let omega: Vec<f64> = pts.iter().map(|p| TAU * p.frequency_hz).collect();
    let w: Vec<f64> = pts.iter().map(|p| 1.0 / p.phase_err_rad.powi(2)).collect();
    let a: Vec<f64> = pts
        .iter()
        .map(|p| (p.frequency_hz / f1).atan() + (p.frequency_hz / f2).atan())
        .collect();
    let sww: f64 = w.iter().zip(&omega).map(|(w, o)| w * o * o).sum();
    let fit_tau = |arg_g: f64| {
        let mut tau = start.tau_s;
        for _ in 0..20 {
            let mut s = 0.0;
            for i in 0..k {
                let psi =
                    omega[i] * tau + wrap_rad(arg_g - a[i] - pts[i].phase_rad - omega[i] * tau);
                s += w[i] * omega[i] * psi;
            }
            let next = s / sww;
            let done = (next - tau).abs() <= 1e-15 * next.abs().max(1e-12);
            tau = next;
            if done {
                break;
            }
        }
        let chi2: f64 = (0..k)
            .map(|i| {
                let r = wrap_rad(pts[i].phase_rad - (arg_g - omega[i] * tau - a[i]));
                w[i] * r * r
            })
            .sum();
        (tau, chi2)
    };
    let (tau_pos, chi_pos) = fit_tau(0.0);
    let (tau_neg, chi_neg) = fit_tau(PI);
    let (sign, tau, chi2_phase) = if chi_pos <= chi_neg {
        (1.0, tau_pos, chi_pos)
    } else {
        (-1.0, tau_neg, chi_neg)
    };
    // ∂τ̂/∂(|G|, ln f1, ln f2): ∂ψ/∂ln f_i = r_i/(1 + r_i²).
    let mut g = [0.0; 3];
    for i in 0..k {
        let r1 = pts[i].frequency_hz / f1;
        let r2 = pts[i].frequency_hz / f2;
        g[1] += w[i] * omega[i] * r1 / (1.0 + r1 * r1) / sww;
        g[2] += w[i] * omega[i] * r2 / (1.0 + r2 * r2) / sww;
    }
    let mut cov = DMatrix::<f64>::zeros(4, 4);
    for r in 0..3 {
        for c in 0..3 {
            let s = if (r == 0) != (c == 0) { sign } else { 1.0 };
            cov[(r, c)] = s * cov3[(r, c)];
        }
    }
    let mut var_tau = 1.0 / sww;
    for r in 0..3 {
        let mut cross = 0.0;
        for c in 0..3 {
            cross += g[c] * cov3[(c, r)];
            var_tau += g[r] * cov3[(r, c)] * g[c];
        }
        let s = if r == 0 { sign } else { 1.0 };
        cov[(3, r)] = s * cross;
        cov[(r, 3)] = s * cross;
    }
    cov[(3, 3)] = var_tau;
    Ok(assemble(
        FitMethod::Paper,
        [sign * gp[0], gp[1], gp[2], tau],
        &cov,
        chi2_gain + chi2_phase,
        k,
        start,
        bode.frequency_hz,
    ))
}

/// The joint weighted fit on the complex ratio, started from the paper-way fit (itself
/// started from the data), or from [`starting_values`] if that fails.
pub fn fit_joint(bode: &BodeData) -> Result<ResponseFit, ResponseError> {
    let start = starting_values(bode);
    let from = match fit_paper(bode) {
        Ok(p) => p.response,
        Err(_) => start,
    };
    let pts = used(bode);
    let k = pts.len();
    let problem = Joint {
        f: pts.iter().map(|p| p.frequency_hz).collect(),
        r: pts.iter().map(|p| p.ratio.mean).collect(),
        w: pts
            .iter()
            .map(|p| whitening(p.ratio.var_re, p.ratio.cov_re_im, p.ratio.var_im))
            .collect(),
        p: OVector::<f64, U4>::new(from.dc_gain, from.f1_hz.ln(), from.f2_hz.ln(), from.tau_s),
    };
    let (problem, report) = LevenbergMarquardt::new().minimize(problem);
    if !report.termination.was_successful() {
        return Err(lm_failed("joint fit", &report));
    }
    let j = problem
        .jacobian()
        .unwrap_or_else(|| OMatrix::<f64, Dyn, U4>::zeros(2 * k));
    let j = DMatrix::from_fn(2 * k, 4, |r, c| j[(r, c)]);
    let cov = covariance_of(&j);
    let p = problem.p;
    Ok(assemble(
        FitMethod::Joint,
        [p[0], p[1], p[2], p[3]],
        &cov,
        2.0 * report.objective_function,
        k,
        start,
        bode.frequency_hz,
    ))
}

/// Fit with `method`.
pub fn fit(bode: &BodeData, method: FitMethod) -> Result<ResponseFit, ResponseError> {
    match method {
        FitMethod::Joint => fit_joint(bode),
        FitMethod::Paper => fit_paper(bode),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::response::bode::{ComplexMean, Linearity};

    /// The whitening of a point's 2×2 covariance: W Σ Wᵀ = I for a regular one; a singular
    /// (or not positive) one falls back to circular noise of the mean variance (a + c)/2.
    #[test]
    fn whitening_whitens_and_falls_back_to_circular() {
        let (a, b, c) = (4.0, 1.2, 2.5);
        let (w11, w21, w22) = whitening(a, b, c);
        // W = [[w11, 0], [w21, w22]]
        let wsw = [
            w11 * w11 * a,
            w11 * (w21 * a + w22 * b),
            w21 * w21 * a + 2.0 * w21 * w22 * b + w22 * w22 * c,
        ];
        for (got, want) in wsw.iter().zip([1.0, 0.0, 1.0]) {
            assert!((got - want).abs() < 1e-14, "{wsw:?}");
        }
        for (a, b, c) in [(4.0f64, 2.0, 1.0), (0.0, 0.0, 2.0), (-1.0, 0.0, 3.0)] {
            let s = (0.5 * (a + c)).sqrt();
            assert_eq!(whitening(a, b, c), (1.0 / s, 0.0, 1.0 / s), "{a} {b} {c}");
        }
    }

    fn bode_from(h: &ApparatusResponse, f: f64, k_max: u32, rel_sigma: f64) -> BodeData {
        let points = (1..=k_max)
            .step_by(2)
            .map(|k| {
                let fk = k as f64 * f;
                let r = h.eval(fk);
                let s2 = (rel_sigma * r.norm()).powi(2);
                BodePoint {
                    harmonic: k,
                    frequency_hz: fk,
                    ratio: ComplexMean {
                        mean: r,
                        var_re: 0.5 * s2,
                        cov_re_im: 0.0,
                        var_im: 0.5 * s2,
                    },
                    gain: r.norm(),
                    gain_err: (0.5 * s2).sqrt(),
                    phase_rad: r.arg(),
                    phase_err_rad: (0.5 * s2).sqrt() / r.norm(),
                    snr: 1.0 / rel_sigma,
                    coil_amplitude_a: 0.0,
                    detector_amplitude: 0.0,
                    rising: r,
                    falling: r,
                    rising_minus_falling: ComplexMean::default(),
                    used: true,
                }
            })
            .collect();
        BodeData {
            points,
            frequency_hz: f,
            edge_frequency_hz: f,
            sample_interval_s: 1e-4,
            samples_per_cycle: 1e4 / f,
            cycles_per_segment: 1,
            segments: 10,
            max_frequency_hz: k_max as f64 * f,
            min_snr: 5.0,
            operating_point_a: 0.0,
            coil_step_a: 0.1,
            duty_cycle: 0.5,
            segment_correlation: 0.0,
            linearity: Linearity {
                t2: 0.0,
                chi2: 0.0,
                dof: 0,
                p_value: 1.0,
                max_gain_difference_rel: 0.0,
                max_phase_difference_rad: 0.0,
                consistent: true,
            },
        }
    }

    #[test]
    fn jacobians_agree_with_finite_differences() {
        let p = [-3.0, 20f64.ln(), 90f64.ln(), 4e-3];
        for &f in &[3.0, 40.0, 170.0] {
            let (_, d) = model(f, &p);
            for c in 0..4 {
                let h = if c == 3 { 1e-8 } else { 1e-6 };
                let mut a = p;
                let mut b = p;
                a[c] += h;
                b[c] -= h;
                let num = (model(f, &a).0 - model(f, &b).0) / (2.0 * h);
                assert!((num - d[c]).norm() < 1e-6 * (1.0 + d[c].norm()), "{f} {c}");
            }
        }
        let q = OVector::<f64, U3>::new(3.0, 20f64.ln(), 90f64.ln());
        for &f in &[3.0, 40.0, 170.0] {
            let (_, d) = gain_model(f, &q);
            for c in 0..3 {
                let mut a = q;
                let mut b = q;
                a[c] += 1e-6;
                b[c] -= 1e-6;
                let num = (gain_model(f, &a).0 - gain_model(f, &b).0) / 2e-6;
                assert!((num - d[c]).abs() < 1e-6 * (1.0 + d[c].abs()));
            }
        }
    }

    /// What both fits report as a covariance is one: symmetric, and its correlation matrix
    /// positive definite (so every correlation within ±1), the paper fit's τ row (τ from the
    /// phases at the gain fit's f1, f2) included.
    #[test]
    fn reported_covariances_are_covariances() {
        for h in [
            ApparatusResponse {
                dc_gain: -11.66,
                f1_hz: 14.61,
                f2_hz: 84.6,
                tau_s: 6.328e-3,
            },
            ApparatusResponse {
                dc_gain: 0.37,
                f1_hz: 45.0,
                f2_hz: 260.0,
                tau_s: 1.9e-3,
            },
        ] {
            let b = bode_from(&h, 10.0, 39, 1e-3);
            for m in [FitMethod::Paper, FitMethod::Joint] {
                let c = fit(&b, m).unwrap().covariance;
                let rho = nalgebra::Matrix4::from_fn(|r, k| c[r][k] / (c[r][r] * c[k][k]).sqrt());
                for r in 0..4 {
                    assert!(c[r][r] > 0.0, "{m:?}: {c:?}");
                    for k in 0..4 {
                        let scale = (c[r][r] * c[k][k]).sqrt();
                        assert!((c[r][k] - c[k][r]).abs() <= 1e-12 * scale, "{m:?}: {c:?}");
                    }
                }
                assert!(rho.cholesky().is_some(), "{m:?}: correlations {rho}");
            }
        }
    }

    #[test]
    fn both_fits_recover_exact_data_and_start_near_it() {
        for h in [
            ApparatusResponse {
                dc_gain: -11.66,
                f1_hz: 14.61,
                f2_hz: 84.6,
                tau_s: 6.328e-3,
            },
            ApparatusResponse {
                dc_gain: 0.37,
                f1_hz: 45.0,
                f2_hz: 260.0,
                tau_s: 1.9e-3,
            },
        ] {
            let b = bode_from(&h, 10.0, 39, 1e-3);
            let s = starting_values(&b);
            assert_eq!(s.dc_gain.signum(), h.dc_gain.signum());
            assert!((s.f1_hz / h.f1_hz - 1.0).abs() < 1e-6, "{s:?}");
            assert!((s.tau_s / h.tau_s - 1.0).abs() < 1e-6, "{s:?}");
            for m in [FitMethod::Paper, FitMethod::Joint] {
                let f = fit(&b, m).unwrap();
                let r = f.response;
                assert!((r.dc_gain / h.dc_gain - 1.0).abs() < 1e-9, "{m:?} {r:?}");
                assert!((r.f1_hz / h.f1_hz - 1.0).abs() < 1e-9, "{m:?} {r:?}");
                assert!((r.f2_hz / h.f2_hz - 1.0).abs() < 1e-9, "{m:?} {r:?}");
                assert!((r.tau_s / h.tau_s - 1.0).abs() < 1e-9, "{m:?} {r:?}");
                assert!(f.chi2 < 1e-12 && f.dof == 36);
                assert!(f.f2_hz_err > 0.0 && f.tau_s_err > 0.0);
                let (a, b) = (f.covariance[1][2], f.covariance[2][1]);
                assert!((a - b).abs() <= 1e-12 * a.abs(), "{a} {b}");
            }
        }
    }

    /// The uncertainties are those of linear error propagation: perturb the data by a known
    /// amount along one direction and compare with the fit's covariance (a property of
    /// `(JᵀJ)⁻¹`, independent of any simulation).
    #[test]
    fn covariance_matches_a_numerical_propagation() {
        let h = ApparatusResponse {
            dc_gain: 2.0,
            f1_hz: 20.0,
            f2_hz: 120.0,
            tau_s: 3e-3,
        };
        let b = bode_from(&h, 5.0, 41, 1e-2);
        let base = fit_joint(&b).unwrap();
        // d param / d Re(R_k) for each k, numerically; Σ (∂p/∂y)² σ² = var p.
        let mut var = [0.0; 4];
        for i in 0..b.points.len() {
            for part in 0..2 {
                let mut bb = b.clone();
                let sigma = bb.points[i].ratio.var_re.sqrt();
                let eps = 1e-3 * sigma;
                let d = if part == 0 {
                    Complex64::new(eps, 0.0)
                } else {
                    Complex64::new(0.0, eps)
                };
                bb.points[i].ratio.mean += d;
                let f = fit_joint(&bb).unwrap().response;
                let dp = [
                    f.dc_gain - base.response.dc_gain,
                    f.f1_hz - base.response.f1_hz,
                    f.f2_hz - base.response.f2_hz,
                    f.tau_s - base.response.tau_s,
                ];
                for c in 0..4 {
                    var[c] += (dp[c] / eps * sigma).powi(2);
                }
            }
        }
        let errs = [
            base.dc_gain_err,
            base.f1_hz_err,
            base.f2_hz_err,
            base.tau_s_err,
        ];
        for c in 0..4 {
            assert!((var[c].sqrt() / errs[c] - 1.0).abs() < 1e-3, "{c}");
        }
    }
}
