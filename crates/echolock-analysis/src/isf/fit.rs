//! The fit of an ISF model to one scan P(t), with bounds, fixed parameters and starts per
//! parameter, unweighted or weighted by the uncertainties of P.
//!
//! Least squares `min Σ_i w_i (model(t_i) − P_i)²` over the box, `w_i = 1` (the published
//! convention) or `1/σ_i²`, by the bounded Levenberg–Marquardt method of
//! [`super::bounded`], converged to a KKT point to rounding (the published MATLAB fits stop
//! early; this one reaches the minimum).
//!
//! Uncertainties follow MATLAB's `confint(fit, level)` (and `curve_fit` with
//! `absolute_sigma = False`): with `p_f` free parameters (those neither fixed nor held on a
//! bound) and `ν = n − p_f`,
//!
//! `cov = (J_fᵀ W J_f)⁻¹ · χ²/ν`,   half-width_k = `t_{(1+level)/2}(ν) · √cov_kk`,
//!
//! the Student-t quantile of [`super::student_t`]. A parameter that ends on a bound gets no
//! interval (`half_width = None`) and counts as fixed for ν.

use super::bounded::{self, BoundState, Residuals, Tolerances};
use super::model::IsfModel;
use super::student_t::t_quantile;

/// How the points are weighted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Weighting {
    /// All points alike (the published analysis).
    None,
    /// By `1/σ²`, σ the uncertainty of P given with the data.
    Sigma,
}

/// What the user set for one parameter (everything optional; the model's defaults apply).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ParameterSetting {
    /// Lower bound.
    pub lower: Option<f64>,
    /// Upper bound.
    pub upper: Option<f64>,
    /// Start.
    pub start: Option<f64>,
    /// Held at this value.
    pub fixed: Option<f64>,
}

/// Which of a parameter's settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SettingKind {
    /// `--lower`.
    Lower,
    /// `--upper`.
    Upper,
    /// `--start`.
    Start,
    /// `--fix`.
    Fixed,
}

/// Options of an ISF fit.
#[derive(Clone, Debug, PartialEq)]
pub struct IsfFitOptions {
    /// The model.
    pub model: IsfModel,
    /// One setting per parameter of the model, in its order.
    pub settings: Vec<ParameterSetting>,
    /// Weighting.
    pub weighting: Weighting,
    /// Confidence level of the reported half-widths (0.68).
    pub level: f64,
}

/// Why an ISF could not be fitted.
#[derive(Clone, Debug, PartialEq)]
pub enum IsfError {
    /// A parameter name the model does not have.
    UnknownParameter {
        /// The model.
        model: IsfModel,
        /// The name given.
        name: String,
    },
    /// A setting that cannot be used (bounds crossed, start outside them, not finite).
    BadSetting {
        /// Parameter name.
        name: &'static str,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// Times, polarisations and uncertainties differ in number.
    LengthMismatch {
        /// Times.
        times: usize,
        /// Polarisations.
        values: usize,
        /// Uncertainties.
        sigmas: Option<usize>,
    },
    /// A time, polarisation or uncertainty is NaN or infinite (or σ ≤ 0).
    NonFinite {
        /// `P`, `t` or `sigma`.
        what: &'static str,
        /// 1-based point (in the file).
        point: usize,
        /// Spin-echo time (ps).
        time_ps: f64,
        /// The value.
        value: f64,
    },
    /// Fewer points than free parameters plus one.
    TooFewPoints {
        /// Points fitted.
        points: usize,
        /// Free parameters.
        free: usize,
    },
    /// Weighting by σ asked for data without uncertainties.
    NoUncertainties,
    /// The data do not determine a parameter (singular covariance).
    Undetermined {
        /// Parameter name.
        name: &'static str,
        /// Parameters on a bound at the optimum, with their values (often the cause: α on
        /// 0 makes a and c interchangeable).
        at_bound: Vec<(&'static str, f64)>,
    },
    /// The minimisation failed.
    Fit(bounded::BoundedError),
}

impl std::fmt::Display for IsfError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IsfError::UnknownParameter { model, name } => {
                let names: Vec<&str> = model.parameters().iter().map(|p| p.name).collect();
                write!(
                    f,
                    "parameter {name:?}: the {} model has {}",
                    model.name(),
                    names.join(", ")
                )
            }
            IsfError::BadSetting { name, message } => write!(f, "parameter `{name}`: {message}"),
            IsfError::LengthMismatch {
                times,
                values,
                sigmas,
            } => match sigmas {
                Some(s) => write!(
                    f,
                    "{times} spin-echo times, {values} polarisations and {s} uncertainties: must be as many"
                ),
                None => write!(
                    f,
                    "{times} spin-echo times and {values} polarisations: must be as many"
                ),
            },
            IsfError::NonFinite {
                what,
                point,
                time_ps,
                value,
            } => {
                if *what == "sigma" {
                    write!(
                        f,
                        "point {point} (t = {time_ps} ps): uncertainty of P = {value}: must be finite and > 0"
                    )
                } else {
                    write!(
                        f,
                        "point {point} (t = {time_ps} ps): {what} = {value}: must be finite"
                    )
                }
            }
            IsfError::TooFewPoints { points, free } => write!(
                f,
                "{points} points fitted: {free} free parameters need at least {} (one degree of freedom for the uncertainties)",
                free + 1
            ),
            IsfError::NoUncertainties => write!(
                f,
                "no uncertainties of P in this file: weighting by σ needs them (use --weights none)"
            ),
            IsfError::Undetermined { name, at_bound } => {
                let on: Vec<String> = at_bound.iter().map(|(n, v)| format!("{n} = {v}")).collect();
                write!(
                    f,
                    "the data do not determine `{name}` (singular covariance{}): fix it or change its bounds",
                    if on.is_empty() {
                        String::new()
                    } else {
                        format!("; on a bound: {}", on.join(", "))
                    }
                )
            }
            IsfError::Fit(e) => write!(f, "the fit failed: {e}"),
        }
    }
}

impl std::error::Error for IsfError {}

/// A fitted parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FittedParameter {
    /// Name (`alpha`).
    pub name: &'static str,
    /// Name with unit (`alpha_per_ps`).
    pub key: &'static str,
    /// Value.
    pub value: f64,
    /// Standard error (free parameters only).
    pub standard_error: Option<f64>,
    /// Half-width of the confidence interval at the fit's level (free parameters only).
    pub half_width: Option<f64>,
    /// Free, fixed, or held on a bound.
    pub state: BoundState,
}

/// The result of an ISF fit.
#[derive(Clone, Debug, PartialEq)]
pub struct IsfFit {
    /// The model.
    pub model: IsfModel,
    /// The parameters, in the model's order.
    pub parameters: Vec<FittedParameter>,
    /// Points fitted.
    pub points: usize,
    /// Parameters neither fixed nor on a bound.
    pub free_parameters: usize,
    /// Degrees of freedom, points − free parameters.
    pub dof: usize,
    /// Weighting used.
    pub weighting: Weighting,
    /// Unweighted residual sum of squares.
    pub rss: f64,
    /// Weighted residual sum of squares (= `rss` unweighted).
    pub chi2: f64,
    /// Coefficient of determination, `1 − SSE/SST` (weighted sums when weighted, as MATLAB).
    pub r_squared: f64,
    /// Confidence level of the half-widths.
    pub level: f64,
    /// The Student-t quantile `t_{(1+level)/2}(dof)`.
    pub t_quantile: f64,
    /// Largest gradient cosine of a free parameter at the optimum (KKT check).
    pub gradient_cosine: f64,
    /// Gradient of ½χ² at the optimum, per parameter.
    pub gradient: Vec<f64>,
    /// Iterations of the minimisation.
    pub iterations: usize,
}

impl IsfFit {
    /// The parameter called `name`.
    pub fn get(&self, name: &str) -> Option<&FittedParameter> {
        self.parameters.iter().find(|p| p.name == name)
    }

    /// The decay rate used by the jump and Arrhenius steps (`alpha`, or `alpha1`).
    pub fn rate(&self) -> &FittedParameter {
        &self.parameters[self.model.rate_index()]
    }

    /// Names of the parameters that ended on a bound.
    pub fn at_bound(&self) -> Vec<&'static str> {
        self.parameters
            .iter()
            .filter(|p| matches!(p.state, BoundState::AtLower | BoundState::AtUpper))
            .map(|p| p.name)
            .collect()
    }

    /// The fitted model at t (ps).
    pub fn value_at(&self, t_ps: f64) -> f64 {
        let x: Vec<f64> = self.parameters.iter().map(|p| p.value).collect();
        self.model.value(&x, t_ps)
    }
}

impl IsfFitOptions {
    /// The model's defaults, unweighted, level 0.68.
    pub fn new(model: IsfModel) -> Self {
        IsfFitOptions {
            model,
            settings: vec![ParameterSetting::default(); model.parameters().len()],
            weighting: Weighting::None,
            level: 0.68,
        }
    }

    /// Set one setting of parameter `name`.
    pub fn set(&mut self, kind: SettingKind, name: &str, value: f64) -> Result<(), IsfError> {
        let k = self
            .model
            .index_of(name)
            .ok_or_else(|| IsfError::UnknownParameter {
                model: self.model,
                name: name.to_string(),
            })?;
        let info = self.model.parameters()[k];
        let ok = match kind {
            SettingKind::Lower | SettingKind::Upper => !value.is_nan(),
            SettingKind::Start | SettingKind::Fixed => value.is_finite(),
        };
        if !ok {
            return Err(IsfError::BadSetting {
                name: info.name,
                message: format!("{value}: must be a number (bounds may be ±inf)"),
            });
        }
        let s = &mut self.settings[k];
        match kind {
            SettingKind::Lower => s.lower = Some(value),
            SettingKind::Upper => s.upper = Some(value),
            SettingKind::Start => s.start = Some(value),
            SettingKind::Fixed => s.fixed = Some(value),
        }
        Ok(())
    }

    /// Check the settings that do not depend on the data (bounds in order, starts inside
    /// them), so that a caller can refuse them before reading any file.
    pub fn check(&self) -> Result<(), IsfError> {
        self.resolve(0.0).map(|_| ())
    }

    /// Bounds, starts and fixed flags for data whose smallest fitted P is `p_min`.
    #[allow(clippy::type_complexity)]
    fn resolve(&self, p_min: f64) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>, Vec<bool>), IsfError> {
        let params = self.model.parameters();
        let mut lower = Vec::with_capacity(params.len());
        let mut upper = Vec::with_capacity(params.len());
        let mut start = Vec::with_capacity(params.len());
        let mut fixed = Vec::with_capacity(params.len());
        for (info, s) in params.iter().zip(&self.settings) {
            let lo = s.lower.unwrap_or(info.lower);
            let hi = s.upper.unwrap_or(info.upper);
            if !(lo < hi) {
                return Err(IsfError::BadSetting {
                    name: info.name,
                    message: format!("lower bound {lo} is not below the upper bound {hi}"),
                });
            }
            let x0 = match (s.fixed, s.start, info.start) {
                (Some(v), _, _) => v,
                (None, Some(v), _) => {
                    if !(lo..=hi).contains(&v) {
                        return Err(IsfError::BadSetting {
                            name: info.name,
                            message: format!("start {v} is outside its bounds [{lo}, {hi}]"),
                        });
                    }
                    v
                }
                // A default start is moved into bounds the user changed.
                (None, None, Some(v)) => v.clamp(lo, hi),
                (None, None, None) => p_min.clamp(lo, hi),
            };
            lower.push(lo);
            upper.push(hi);
            start.push(x0);
            fixed.push(s.fixed.is_some());
        }
        Ok((lower, upper, start, fixed))
    }
}

struct Problem<'a> {
    model: IsfModel,
    t: &'a [f64],
    y: &'a [f64],
    /// 1/σ per point, or empty for unweighted.
    inv_sigma: &'a [f64],
}

impl Residuals for Problem<'_> {
    fn len(&self) -> usize {
        self.t.len()
    }

    #[inline]
    fn residual(&self, x: &[f64], i: usize, row: &mut [f64]) -> f64 {
        let m = self.model.eval(x, self.t[i], row);
        let r = m - self.y[i];
        match self.inv_sigma.get(i) {
            Some(&w) => {
                for v in row.iter_mut().take(x.len()) {
                    *v *= w;
                }
                w * r
            }
            None => r,
        }
    }
}

/// Invert the symmetric positive-definite matrix `m` (n × n, row-major) by Gauss–Jordan
/// elimination without pivoting (positive definite: the pivots are positive); `None` if a
/// pivot is not.
fn invert_spd(m: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut a = m.to_vec();
    let mut inv = vec![0.0; n * n];
    for k in 0..n {
        inv[k * n + k] = 1.0;
    }
    for k in 0..n {
        let pivot = a[k * n + k];
        if !(pivot > 1e-14 * m[k * n + k].abs()) || !(pivot > 0.0) {
            return None;
        }
        for j in 0..n {
            a[k * n + j] /= pivot;
            inv[k * n + j] /= pivot;
        }
        for i in 0..n {
            if i != k {
                let f = a[i * n + k];
                for j in 0..n {
                    a[i * n + j] -= f * a[k * n + j];
                    inv[i * n + j] -= f * inv[k * n + j];
                }
            }
        }
    }
    Some(inv)
}

/// Fit `options.model` to the points `(times_ps[i], p[i])`, weighted by `sigma` when
/// `options.weighting` is [`Weighting::Sigma`]. `point_numbers[i]` (1-based, in the file)
/// name the points in messages; pass `None` to number them 1…n.
pub fn fit_isf(
    times_ps: &[f64],
    p: &[f64],
    sigma: Option<&[f64]>,
    point_numbers: Option<&[usize]>,
    options: &IsfFitOptions,
) -> Result<IsfFit, IsfError> {
    let n = times_ps.len();
    let sigma = match options.weighting {
        Weighting::None => None,
        Weighting::Sigma => Some(sigma.ok_or(IsfError::NoUncertainties)?),
    };
    if p.len() != n || sigma.is_some_and(|s| s.len() != n) {
        return Err(IsfError::LengthMismatch {
            times: n,
            values: p.len(),
            sigmas: sigma.map(<[f64]>::len),
        });
    }
    let number = |i: usize| {
        point_numbers
            .and_then(|v| v.get(i).copied())
            .unwrap_or(i + 1)
    };
    for i in 0..n {
        for (what, value, ok) in [
            ("t", times_ps[i], times_ps[i].is_finite()),
            ("P", p[i], p[i].is_finite()),
        ] {
            if !ok {
                return Err(IsfError::NonFinite {
                    what,
                    point: number(i),
                    time_ps: times_ps[i],
                    value,
                });
            }
        }
        if let Some(s) = sigma {
            if !(s[i].is_finite() && s[i] > 0.0) {
                return Err(IsfError::NonFinite {
                    what: "sigma",
                    point: number(i),
                    time_ps: times_ps[i],
                    value: s[i],
                });
            }
        }
    }
    let (lower, upper, start, fixed) =
        options.resolve(p.iter().copied().fold(f64::INFINITY, f64::min))?;
    let np = start.len();
    let free_at_most = fixed.iter().filter(|f| !**f).count();
    if n < free_at_most + 1 {
        return Err(IsfError::TooFewPoints {
            points: n,
            free: free_at_most,
        });
    }
    let inv_sigma: Vec<f64> = sigma
        .map(|s| s.iter().map(|v| 1.0 / v).collect())
        .unwrap_or_default();
    let problem = Problem {
        model: options.model,
        t: times_ps,
        y: p,
        inv_sigma: &inv_sigma,
    };
    let out = bounded::minimise(
        &problem,
        &start,
        &lower,
        &upper,
        &fixed,
        Tolerances::default(),
    )
    .map_err(IsfError::Fit)?;
    let free: Vec<usize> = (0..np)
        .filter(|&k| out.state[k] == BoundState::Free)
        .collect();
    let dof = n - free.len();
    let chi2 = 2.0 * out.half_chi2;
    let q = t_quantile(0.5 + 0.5 * options.level, dof as f64);
    let mut sub = vec![0.0; free.len() * free.len()];
    for (a, &j) in free.iter().enumerate() {
        for (b, &k) in free.iter().enumerate() {
            sub[a * free.len() + b] = out.normal_matrix[j * np + k];
        }
    }
    let cov = if free.is_empty() {
        Vec::new()
    } else {
        match invert_spd(&sub, free.len()) {
            Some(c) => c,
            None => {
                // Name the parameter with the smallest diagonal (the undetermined one).
                let k = free
                    .iter()
                    .copied()
                    .min_by(|&a, &b| {
                        out.normal_matrix[a * np + a].total_cmp(&out.normal_matrix[b * np + b])
                    })
                    .unwrap_or(0);
                let at_bound = (0..np)
                    .filter(|&j| matches!(out.state[j], BoundState::AtLower | BoundState::AtUpper))
                    .map(|j| (options.model.parameters()[j].name, out.x[j]))
                    .collect();
                return Err(IsfError::Undetermined {
                    name: options.model.parameters()[k].name,
                    at_bound,
                });
            }
        }
    };
    let scale = chi2 / dof as f64;
    let infos = options.model.parameters();
    let parameters = (0..np)
        .map(|k| {
            let se = free.iter().position(|&j| j == k).map(|a| {
                let v = cov[a * free.len() + a] * scale;
                v.max(0.0).sqrt()
            });
            FittedParameter {
                name: infos[k].name,
                key: infos[k].key,
                value: out.x[k],
                standard_error: se,
                half_width: se.map(|s| q * s),
                state: out.state[k],
            }
        })
        .collect();
    // Goodness of fit: sums with the weights used (MATLAB's rsquare), and the plain RSS.
    let w = |i: usize| inv_sigma.get(i).map_or(1.0, |v| v * v);
    let (sw, swy) = (0..n).fold((0.0, 0.0), |(a, b), i| (a + w(i), b + w(i) * p[i]));
    let mean = swy / sw;
    let sst: f64 = (0..n).map(|i| w(i) * (p[i] - mean).powi(2)).sum();
    let mut rss = 0.0;
    for i in 0..n {
        let r = options.model.value(&out.x, times_ps[i]) - p[i];
        rss += r * r;
    }
    Ok(IsfFit {
        model: options.model,
        parameters,
        points: n,
        free_parameters: free.len(),
        dof,
        weighting: options.weighting,
        rss,
        chi2,
        r_squared: if sst > 0.0 {
            1.0 - chi2 / sst
        } else {
            f64::NAN
        },
        level: options.level,
        t_quantile: q,
        gradient_cosine: out.gradient_cosine,
        gradient: out.gradient,
        iterations: out.iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic(a: f64, alpha: f64, c: f64) -> (Vec<f64>, Vec<f64>) {
        let t: Vec<f64> = (1..62).map(|k| 2.85 * 1.09f64.powi(k)).collect();
        // Deterministic ±0.004 wiggle as noise.
        let y = t
            .iter()
            .enumerate()
            .map(|(k, &t)| {
                a * (-alpha * t).exp() + c + 0.004 * ((k * 7919 % 13) as f64 / 6.0 - 1.0)
            })
            .collect();
        (t, y)
    }

    #[test]
    fn recovers_a_decay_and_meets_kkt() {
        let (t, y) = synthetic(0.3, 0.02, 0.25);
        let f = fit_isf(&t, &y, None, None, &IsfFitOptions::new(IsfModel::Exp)).unwrap();
        assert!((f.rate().value - 0.02).abs() < 2e-3, "{f:?}");
        assert!(f.at_bound().is_empty() && f.dof == 58);
        assert!(f.gradient_cosine < 1e-9, "{}", f.gradient_cosine);
        assert!(f.rate().half_width.unwrap() > 0.0);
    }

    #[test]
    fn an_offset_below_its_bound_is_held_there_with_kkt() {
        // True c = −0.05 below the bound 0: c ends on 0 with the gradient pushing down.
        let (t, y) = synthetic(0.5, 0.01, -0.05);
        let f = fit_isf(&t, &y, None, None, &IsfFitOptions::new(IsfModel::Exp)).unwrap();
        let c = f.get("c").unwrap();
        assert_eq!(c.value, 0.0);
        assert_eq!(c.state, BoundState::AtLower);
        assert!(c.half_width.is_none());
        assert_eq!(f.at_bound(), vec!["c"]);
        assert_eq!(f.dof, f.points - 2);
        assert!(f.gradient[2] > 0.0);
        assert!(f.gradient_cosine < 1e-9);
        // The free optimum with c held at 0 is the unconstrained optimum of (a, α).
        let mut o = IsfFitOptions::new(IsfModel::Exp);
        o.set(SettingKind::Fixed, "c", 0.0).unwrap();
        let g = fit_isf(&t, &y, None, None, &o).unwrap();
        assert!((g.rate().value - f.rate().value).abs() <= 1e-12 * f.rate().value);
        assert_eq!(g.get("c").unwrap().state, BoundState::Fixed);
    }

    #[test]
    fn bad_inputs_are_refused() {
        let (t, mut y) = synthetic(0.3, 0.02, 0.25);
        let o = IsfFitOptions::new(IsfModel::Exp);
        let e = fit_isf(&t[..3], &y[..3], None, None, &o).unwrap_err();
        assert!(
            matches!(e, IsfError::TooFewPoints { points: 3, free: 3 }),
            "{e}"
        );
        y[5] = f64::NAN;
        let e = fit_isf(&t, &y, None, None, &o).unwrap_err();
        assert!(e.to_string().starts_with("point 6 (t = "), "{e}");
        let mut o = IsfFitOptions::new(IsfModel::Exp);
        assert!(o.set(SettingKind::Fixed, "beta", 1.0).is_err());
        o.set(SettingKind::Start, "alpha", 0.9).unwrap();
        assert!(
            fit_isf(&t, &t, None, None, &o)
                .unwrap_err()
                .to_string()
                .contains("outside")
        );
        let mut o = IsfFitOptions::new(IsfModel::Exp);
        o.weighting = Weighting::Sigma;
        assert_eq!(
            fit_isf(&t, &t, None, None, &o).unwrap_err(),
            IsfError::NoUncertainties
        );
    }
}
