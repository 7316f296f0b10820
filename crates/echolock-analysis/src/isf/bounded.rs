//! Bounded nonlinear least squares: a projected Levenberg–Marquardt method with an active
//! set (Kanzow, Yamashita & Fukushima, *J. Comput. Appl. Math.* 172, 375 (2004); the
//! damping of Madsen, Nielsen & Tingleff, *Methods for non-linear least squares problems*,
//! 2004, §3.2), written on the p × p normal equations for the few parameters of an ISF or
//! jump-model fit (p ≤ [`MAX_PARAMETERS`]; no allocation in the iteration).
//!
//! Minimises `f(x) = ½ Σ_i r_i(x)²` over the box `l ≤ x ≤ u`, some parameters held fixed.
//! Each iteration:
//!
//! 1. the *active set* holds the fixed parameters and those on a bound whose gradient
//!    `g = Jᵀr` points out of the box (`x_k = l_k, g_k > 0` or `x_k = u_k, g_k < 0`);
//! 2. the free parameters take the damped Gauss–Newton step
//!    `(J_FᵀJ_F + μ diag(J_FᵀJ_F)) h_F = −g_F`, and the trial point is projected onto the box
//!    (`clamp`): a parameter that would leave the box lands exactly on its bound;
//! 3. the step is accepted when the gain ratio of actual to predicted decrease (for the
//!    projected step s, `−gᵀs − ½ sᵀJᵀJ s`) is positive; μ follows Nielsen's rule.
//!
//! It stops at a first-order (KKT) point to rounding: every free parameter's gradient
//! cosine `|g_k| / √(2f · (JᵀJ)_kk)` (the angle between the residual and the column of J)
//! is ≤ [`Tolerances::gradient_cosine`], or no step can lower f any more. After that the
//! active set is checked once more from the gradient and a last undamped Gauss–Newton
//! polish on the free parameters is taken if it lowers f inside the box. The outcome
//! reports the gradient and the final active set, so that callers (and tests) can check the
//! KKT conditions: `g_k ≈ 0` for free parameters, `g_k ≥ 0` at a lower and `≤ 0` at an
//! upper bound.

/// Most parameters a problem may have.
pub const MAX_PARAMETERS: usize = 6;

/// A least-squares problem: residuals and their Jacobian at a point.
pub trait Residuals {
    /// Number of residuals.
    fn len(&self) -> usize;
    /// Whether there are no residuals.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Residual `i` and its gradient (the row of J) at `x`, written into `row[..x.len()]`.
    fn residual(&self, x: &[f64], i: usize, row: &mut [f64]) -> f64;
    /// Residual `i` only.
    fn value(&self, x: &[f64], i: usize) -> f64 {
        let mut row = [0.0; MAX_PARAMETERS];
        self.residual(x, i, &mut row)
    }
}

/// Stopping rules.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerances {
    /// Largest gradient cosine of a free parameter at convergence.
    pub gradient_cosine: f64,
    /// Relative decrease of f below which an accepted step counts as no progress.
    pub relative_decrease: f64,
    /// Most iterations.
    pub max_iterations: usize,
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            gradient_cosine: 1e-12,
            relative_decrease: 1e-16,
            max_iterations: 2000,
        }
    }
}

/// Where a parameter ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoundState {
    /// Inside the box (or on a bound with the gradient pointing inwards, i.e. not held).
    Free,
    /// Held fixed by the caller.
    Fixed,
    /// On its lower bound, held there by the gradient.
    AtLower,
    /// On its upper bound, held there by the gradient.
    AtUpper,
}

/// The result of a bounded fit.
#[derive(Clone, Debug, PartialEq)]
pub struct BoundedOutcome {
    /// The optimum.
    pub x: Vec<f64>,
    /// `½ Σ r²` there.
    pub half_chi2: f64,
    /// The gradient `Jᵀr` there.
    pub gradient: Vec<f64>,
    /// `JᵀJ` there (row-major, p × p).
    pub normal_matrix: Vec<f64>,
    /// Per parameter: free, fixed or held on a bound.
    pub state: Vec<BoundState>,
    /// Largest gradient cosine among the free parameters.
    pub gradient_cosine: f64,
    /// Iterations taken.
    pub iterations: usize,
    /// Residual evaluations (each also gives the Jacobian).
    pub evaluations: usize,
}

/// Why a bounded fit failed.
#[derive(Clone, Debug, PartialEq)]
pub enum BoundedError {
    /// Too many parameters, or the start, bounds and fixed mask differ in length.
    Shape(String),
    /// A residual is not finite at the start.
    NonFiniteStart,
    /// No convergence within the iteration limit.
    NotConverged {
        /// Iterations taken.
        iterations: usize,
        /// The gradient cosine reached.
        gradient_cosine: f64,
    },
}

impl std::fmt::Display for BoundedError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BoundedError::Shape(s) => write!(f, "{s}"),
            BoundedError::NonFiniteStart => write!(f, "the model is not finite at the start"),
            BoundedError::NotConverged {
                iterations,
                gradient_cosine,
            } => write!(
                f,
                "no convergence in {iterations} iterations (gradient cosine {gradient_cosine:.1e})"
            ),
        }
    }
}

impl std::error::Error for BoundedError {}

type Matrix = [[f64; MAX_PARAMETERS]; MAX_PARAMETERS];

/// f, g = Jᵀr and JᵀJ at x.
#[allow(clippy::needless_range_loop)] // index loops mirror the formulas
fn evaluate<R: Residuals + ?Sized>(problem: &R, x: &[f64]) -> (f64, [f64; MAX_PARAMETERS], Matrix) {
    let p = x.len();
    let mut g = [0.0; MAX_PARAMETERS];
    let mut a = [[0.0; MAX_PARAMETERS]; MAX_PARAMETERS];
    let mut f = 0.0;
    let mut row = [0.0; MAX_PARAMETERS];
    for i in 0..problem.len() {
        let r = problem.residual(x, i, &mut row);
        f += r * r;
        for j in 0..p {
            g[j] += row[j] * r;
            for k in j..p {
                a[j][k] += row[j] * row[k];
            }
        }
    }
    for j in 0..p {
        for k in 0..j {
            a[j][k] = a[k][j];
        }
    }
    (0.5 * f, g, a)
}

fn half_chi2<R: Residuals + ?Sized>(problem: &R, x: &[f64]) -> f64 {
    let mut f = 0.0;
    for i in 0..problem.len() {
        let r = problem.value(x, i);
        f += r * r;
    }
    0.5 * f
}

/// Cholesky solve of `m h = b` on the indices `free`; `None` if not positive definite.
#[allow(clippy::needless_range_loop)] // the recurrences read other rows of `l`
fn solve(m: &Matrix, b: &[f64; MAX_PARAMETERS], free: &[usize]) -> Option<[f64; MAX_PARAMETERS]> {
    let n = free.len();
    let mut l = [[0.0f64; MAX_PARAMETERS]; MAX_PARAMETERS];
    for j in 0..n {
        let mut d = m[free[j]][free[j]];
        for k in 0..j {
            d -= l[j][k] * l[j][k];
        }
        if !(d > 0.0) || !(d > 1e-14 * m[free[j]][free[j]]) {
            return None;
        }
        let dj = d.sqrt();
        l[j][j] = dj;
        for i in (j + 1)..n {
            let mut v = m[free[i]][free[j]];
            for k in 0..j {
                v -= l[i][k] * l[j][k];
            }
            l[i][j] = v / dj;
        }
    }
    let mut z = [0.0f64; MAX_PARAMETERS];
    for i in 0..n {
        let mut v = b[free[i]];
        for k in 0..i {
            v -= l[i][k] * z[k];
        }
        z[i] = v / l[i][i];
    }
    let mut h = [0.0f64; MAX_PARAMETERS];
    for i in (0..n).rev() {
        let mut v = z[i];
        for k in (i + 1)..n {
            v -= l[k][i] * h[free[k]];
        }
        h[free[i]] = v / l[i][i];
    }
    Some(h)
}

/// The active set at x for gradient g: fixed, or on a bound with g pointing outwards.
fn states(x: &[f64], g: &[f64], lower: &[f64], upper: &[f64], fixed: &[bool]) -> Vec<BoundState> {
    (0..x.len())
        .map(|k| {
            if fixed[k] {
                BoundState::Fixed
            } else if x[k] <= lower[k] && g[k] > 0.0 {
                BoundState::AtLower
            } else if x[k] >= upper[k] && g[k] < 0.0 {
                BoundState::AtUpper
            } else {
                BoundState::Free
            }
        })
        .collect()
}

fn free_of(states: &[BoundState]) -> Vec<usize> {
    (0..states.len())
        .filter(|&k| states[k] == BoundState::Free)
        .collect()
}

fn gradient_cosine(f: f64, g: &[f64], a: &Matrix, free: &[usize]) -> f64 {
    free.iter()
        .map(|&k| {
            let d = (2.0 * f * a[k][k]).sqrt();
            if d > 0.0 { g[k].abs() / d } else { 0.0 }
        })
        .fold(0.0, f64::max)
}

fn project(x: &mut [f64], lower: &[f64], upper: &[f64]) {
    for k in 0..x.len() {
        x[k] = x[k].clamp(lower[k], upper[k]);
    }
}

/// Minimise `½‖r(x)‖²` over `lower ≤ x ≤ upper` from `start` (projected into the box),
/// holding the parameters with `fixed[k]` at their start values.
pub fn minimise<R: Residuals + ?Sized>(
    problem: &R,
    start: &[f64],
    lower: &[f64],
    upper: &[f64],
    fixed: &[bool],
    tol: Tolerances,
) -> Result<BoundedOutcome, BoundedError> {
    let p = start.len();
    if p > MAX_PARAMETERS || lower.len() != p || upper.len() != p || fixed.len() != p {
        return Err(BoundedError::Shape(format!(
            "{p} parameters with {} lower, {} upper bounds and {} fixed flags (at most {MAX_PARAMETERS})",
            lower.len(),
            upper.len(),
            fixed.len()
        )));
    }
    let mut x = start.to_vec();
    for k in 0..p {
        if !fixed[k] {
            x[k] = x[k].clamp(lower[k], upper[k]);
        }
    }
    // Fixed parameters stay where they are, even outside the (then irrelevant) bounds.
    let (lo, hi): (Vec<f64>, Vec<f64>) = (0..p)
        .map(|k| {
            if fixed[k] {
                (x[k], x[k])
            } else {
                (lower[k], upper[k])
            }
        })
        .unzip();
    let (mut f, mut g, mut a) = evaluate(problem, &x);
    if !f.is_finite() {
        return Err(BoundedError::NonFiniteStart);
    }
    let mut evaluations = 1;
    let max_diag = (0..p).map(|k| a[k][k]).fold(0.0f64, f64::max);
    let floor = 1e-15 * max_diag.max(1e-300);
    let mut mu = 1e-3;
    let mut nu = 2.0;
    let mut iterations = 0;
    let mut trial = vec![0.0; p];
    let mut converged = false;
    while iterations < tol.max_iterations {
        iterations += 1;
        let st = states(&x, &g[..p], &lo, &hi, fixed);
        let free = free_of(&st);
        if free.is_empty() || gradient_cosine(f, &g, &a, &free) <= tol.gradient_cosine {
            converged = true;
            break;
        }
        let mut m = a;
        for &k in &free {
            m[k][k] += mu * a[k][k].max(floor);
        }
        let neg_g = g.map(|v| -v);
        let Some(h) = solve(&m, &neg_g, &free) else {
            mu *= nu;
            nu *= 2.0;
            if mu > 1e30 {
                break;
            }
            continue;
        };
        trial.copy_from_slice(&x);
        for &k in &free {
            trial[k] += h[k];
        }
        project(&mut trial, &lo, &hi);
        let s: Vec<f64> = (0..p).map(|k| trial[k] - x[k]).collect();
        if s.iter()
            .zip(&x)
            .all(|(sk, xk)| sk.abs() <= 1e-16 * xk.abs())
        {
            // The step no longer moves x: at the optimum to rounding.
            converged = true;
            break;
        }
        // Predicted decrease of f for the projected step: −gᵀs − ½ sᵀ JᵀJ s.
        let mut predicted = 0.0;
        for j in 0..p {
            predicted -= g[j] * s[j];
            for k in 0..p {
                predicted -= 0.5 * s[j] * a[j][k] * s[k];
            }
        }
        let ft = half_chi2(problem, &trial);
        evaluations += 1;
        let rho = if predicted > 0.0 {
            (f - ft) / predicted
        } else {
            -1.0
        };
        // Below f's rounding (the last steps to the minimum), f cannot rank the trial:
        // it is taken if f did not grow beyond rounding and the gradient shrank.
        let resolved = predicted > 1e-13 * f;
        let accept_by_gradient = !resolved && ft.is_finite() && ft <= f * (1.0 + 1e-13) && {
            let (ft2, gt, at) = evaluate(problem, &trial);
            evaluations += 1;
            let cur = gradient_cosine(f, &g, &a, &free);
            let st_t = states(&trial, &gt[..p], &lo, &hi, fixed);
            gradient_cosine(ft2, &gt, &at, &free_of(&st_t)) < cur
        };
        if accept_by_gradient {
            x.copy_from_slice(&trial);
            (f, g, a) = evaluate(problem, &x);
            evaluations += 1;
            continue;
        }
        if ft.is_finite() && ft < f && rho > 0.0 {
            let small = f - ft <= tol.relative_decrease * f;
            x.copy_from_slice(&trial);
            (f, g, a) = evaluate(problem, &x);
            evaluations += 1;
            mu *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
            nu = 2.0;
            if small {
                let st = states(&x, &g[..p], &lo, &hi, fixed);
                if gradient_cosine(f, &g, &a, &free_of(&st)) <= 1e3 * tol.gradient_cosine {
                    converged = true;
                    break;
                }
            }
        } else {
            mu *= nu;
            nu *= 2.0;
            if mu > 1e30 {
                // No step lowers f: a minimum to rounding.
                converged = true;
                break;
            }
        }
    }
    // A last undamped Gauss–Newton step on the free parameters, if it helps.
    let st = states(&x, &g[..p], &lo, &hi, fixed);
    let free = free_of(&st);
    if !free.is_empty() {
        if let Some(h) = solve(&a, &g.map(|v| -v), &free) {
            trial.copy_from_slice(&x);
            for &k in &free {
                trial[k] += h[k];
            }
            let inside = (0..p).all(|k| trial[k] >= lo[k] && trial[k] <= hi[k]);
            if inside {
                let (ft, gt, at) = evaluate(problem, &trial);
                evaluations += 1;
                let st_t = states(&trial, &gt[..p], &lo, &hi, fixed);
                let better = gradient_cosine(ft, &gt, &at, &free_of(&st_t))
                    < gradient_cosine(f, &g, &a, &free);
                if ft < f || (ft <= f * (1.0 + 1e-13) && better) {
                    x.copy_from_slice(&trial);
                    (f, g, a) = evaluate(problem, &x);
                    evaluations += 1;
                }
            }
        }
    }
    let st = states(&x, &g[..p], &lo, &hi, fixed);
    let cosine = gradient_cosine(f, &g, &a, &free_of(&st));
    if !converged && cosine > 1e3 * tol.gradient_cosine {
        return Err(BoundedError::NotConverged {
            iterations,
            gradient_cosine: cosine,
        });
    }
    let mut normal = vec![0.0; p * p];
    for j in 0..p {
        for k in 0..p {
            normal[j * p + k] = a[j][k];
        }
    }
    Ok(BoundedOutcome {
        x,
        half_chi2: f,
        gradient: g[..p].to_vec(),
        normal_matrix: normal,
        state: st,
        gradient_cosine: cosine,
        iterations,
        evaluations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// r_i = x0 + x1 t_i − y_i: a line, whose bounded optimum is known in closed form.
    struct Line<'a> {
        t: &'a [f64],
        y: &'a [f64],
    }

    impl Residuals for Line<'_> {
        fn len(&self) -> usize {
            self.t.len()
        }
        fn residual(&self, x: &[f64], i: usize, row: &mut [f64]) -> f64 {
            row[0] = 1.0;
            row[1] = self.t[i];
            x[0] + x[1] * self.t[i] - self.y[i]
        }
    }

    #[test]
    fn a_line_with_and_without_an_active_bound() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let y = [1.0, 3.1, 4.9, 7.0];
        let line = Line { t: &t, y: &y };
        let free = minimise(
            &line,
            &[0.0, 0.0],
            &[-10.0, -10.0],
            &[10.0, 10.0],
            &[false, false],
            Tolerances::default(),
        )
        .unwrap();
        // Unbounded least squares: slope 1.98, intercept 1.03.
        assert!((free.x[1] - 1.98).abs() < 1e-13 && (free.x[0] - 1.03).abs() < 1e-13);
        // Intercept capped at 0.5: slope = Σ t (y − 0.5)/Σ t².
        let capped = minimise(
            &line,
            &[0.0, 0.0],
            &[-10.0, -10.0],
            &[0.5, 10.0],
            &[false, false],
            Tolerances::default(),
        )
        .unwrap();
        let slope = (3.1 - 0.5 + 2.0 * (4.9 - 0.5) + 3.0 * (7.0 - 0.5)) / 14.0;
        assert_eq!(capped.x[0], 0.5);
        assert_eq!(capped.state[0], BoundState::AtUpper);
        assert!((capped.x[1] - slope).abs() < 1e-13);
        assert!(capped.gradient[0] < 0.0);
        // Fixed slope.
        let fixed = minimise(
            &line,
            &[0.0, 2.0],
            &[-10.0, -10.0],
            &[10.0, 10.0],
            &[false, true],
            Tolerances::default(),
        )
        .unwrap();
        assert_eq!(fixed.x[1], 2.0);
        assert!((fixed.x[0] - 1.0).abs() < 1e-13);
        assert!(
            minimise(
                &line,
                &[0.0],
                &[0.0],
                &[1.0, 2.0],
                &[false],
                Tolerances::default()
            )
            .is_err()
        );
    }
}
