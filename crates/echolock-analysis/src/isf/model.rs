//! The ISF models: `P(t)` against spin-echo time t (ps), rates in ps⁻¹.
//!
//! * [`IsfModel::Exp`]: `a·e^{−αt} + c` (the published analysis; α the decay rate);
//! * [`IsfModel::TwoExp`]: `a1·e^{−α1 t} + a2·e^{−α2 t} + c` (two processes; the default
//!   starts make component 1 the fast one);
//! * [`IsfModel::Gaussian`]: `a·e^{−(αt)²/2} + c`, the ballistic (free-particle) form, whose
//!   rate is `α = ΔK·√(k_B T/m)`.
//!
//! Parameter names (for `--fix NAME=VALUE` and the results): `a`, `alpha`, `c`; for
//! `two-exp` `a1`, `alpha1`, `a2`, `alpha2`, `c`.

/// An ISF model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IsfModel {
    /// `a·e^{−αt} + c`.
    Exp,
    /// `a1·e^{−α1 t} + a2·e^{−α2 t} + c`.
    TwoExp,
    /// `a·e^{−(αt)²/2} + c`.
    Gaussian,
}

/// A parameter of a model: its name, unit and default bounds and start.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParameterInfo {
    /// Name (`alpha`).
    pub name: &'static str,
    /// Name with the unit, as in results (`alpha_per_ps`).
    pub key: &'static str,
    /// Unit in words (`ps⁻¹`, or empty for a polarisation).
    pub unit: &'static str,
    /// Default lower bound.
    pub lower: f64,
    /// Default upper bound.
    pub upper: f64,
    /// Default start; `None`: the smallest P fitted (the offset c).
    pub start: Option<f64>,
}

const fn info(
    name: &'static str,
    key: &'static str,
    unit: &'static str,
    lower: f64,
    upper: f64,
    start: Option<f64>,
) -> ParameterInfo {
    ParameterInfo {
        name,
        key,
        unit,
        lower,
        upper,
        start,
    }
}

const EXP: [ParameterInfo; 3] = [
    info("a", "a", "", 0.0, 1.0, Some(0.4)),
    info("alpha", "alpha_per_ps", "ps⁻¹", 0.0, 0.5, Some(0.01)),
    info("c", "c", "", 0.0, 0.6, None),
];

const TWO_EXP: [ParameterInfo; 5] = [
    info("a1", "a1", "", 0.0, 1.0, Some(0.2)),
    info("alpha1", "alpha1_per_ps", "ps⁻¹", 0.0, 0.5, Some(0.05)),
    info("a2", "a2", "", 0.0, 1.0, Some(0.2)),
    info("alpha2", "alpha2_per_ps", "ps⁻¹", 0.0, 0.5, Some(0.002)),
    info("c", "c", "", 0.0, 0.6, None),
];

impl IsfModel {
    /// Every model.
    pub const ALL: [IsfModel; 3] = [IsfModel::Exp, IsfModel::TwoExp, IsfModel::Gaussian];

    /// The model's name on the command line: `exp`, `two-exp`, `gaussian`.
    pub fn name(self) -> &'static str {
        match self {
            IsfModel::Exp => "exp",
            IsfModel::TwoExp => "two-exp",
            IsfModel::Gaussian => "gaussian",
        }
    }

    /// The model from its name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The formula, for messages and files.
    pub fn formula(self) -> &'static str {
        match self {
            IsfModel::Exp => "a exp(-alpha t) + c",
            IsfModel::TwoExp => "a1 exp(-alpha1 t) + a2 exp(-alpha2 t) + c",
            IsfModel::Gaussian => "a exp(-(alpha t)^2/2) + c",
        }
    }

    /// The parameters, in order (defaults: the published bounds a ∈ [0, 1], α ∈ [0, 0.5]
    /// ps⁻¹, c ∈ [0, 0.6], start a 0.4, α 0.01 ps⁻¹, c the smallest P).
    pub fn parameters(self) -> &'static [ParameterInfo] {
        match self {
            IsfModel::Exp | IsfModel::Gaussian => &EXP,
            IsfModel::TwoExp => &TWO_EXP,
        }
    }

    /// Index of the parameter called `name`.
    pub fn index_of(self, name: &str) -> Option<usize> {
        self.parameters().iter().position(|p| p.name == name)
    }

    /// Index of the decay rate the jump and Arrhenius steps use: `alpha` (`alpha1`, the
    /// first component, for `two-exp`).
    pub fn rate_index(self) -> usize {
        1
    }

    /// The model at t (ps) for parameters x, and its gradient with respect to x in `grad`.
    #[inline]
    pub fn eval(self, x: &[f64], t_ps: f64, grad: &mut [f64]) -> f64 {
        match self {
            IsfModel::Exp => {
                let e = (-x[1] * t_ps).exp();
                grad[0] = e;
                grad[1] = -x[0] * t_ps * e;
                grad[2] = 1.0;
                x[0] * e + x[2]
            }
            IsfModel::TwoExp => {
                let e1 = (-x[1] * t_ps).exp();
                let e2 = (-x[3] * t_ps).exp();
                grad[0] = e1;
                grad[1] = -x[0] * t_ps * e1;
                grad[2] = e2;
                grad[3] = -x[2] * t_ps * e2;
                grad[4] = 1.0;
                x[0] * e1 + x[2] * e2 + x[4]
            }
            IsfModel::Gaussian => {
                let u = x[1] * t_ps;
                let e = (-0.5 * u * u).exp();
                grad[0] = e;
                grad[1] = -x[0] * u * t_ps * e;
                grad[2] = 1.0;
                x[0] * e + x[2]
            }
        }
    }

    /// The model at t (ps).
    pub fn value(self, x: &[f64], t_ps: f64) -> f64 {
        let mut g = [0.0; 5];
        self.eval(x, t_ps, &mut g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradients_match_finite_differences() {
        let points: [(IsfModel, &[f64]); 3] = [
            (IsfModel::Exp, &[0.3, 0.01, 0.2]),
            (IsfModel::TwoExp, &[0.2, 0.05, 0.1, 0.003, 0.2]),
            (IsfModel::Gaussian, &[0.3, 0.02, 0.1]),
        ];
        for (m, x) in points {
            for t in [0.5, 10.0, 80.0, 400.0] {
                let mut g = [0.0; 5];
                m.eval(x, t, &mut g);
                for k in 0..x.len() {
                    let h = 1e-6 * x[k].abs().max(1e-3);
                    let mut xp = x.to_vec();
                    let mut xm = x.to_vec();
                    xp[k] += h;
                    xm[k] -= h;
                    let fd = (m.value(&xp, t) - m.value(&xm, t)) / (2.0 * h);
                    assert!(
                        (fd - g[k]).abs() <= 1e-7 * (1.0 + g[k].abs()),
                        "{m:?} {k} {t}"
                    );
                }
            }
            assert_eq!(IsfModel::from_name(m.name()), Some(m));
        }
    }
}
