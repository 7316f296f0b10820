//! The N-point reduction (N = 4 by default): linear least squares for `(A, B, C)` in
//!
//! `n(I) = e^{−x²/2σ²} [A cos(Ω x) + B sin(Ω x)] + C`,  `x = I − I0`
//!
//! (paper eq. `phasecoil`, PHYSICS.md §3–4), from the detector readings `n_m` at N phase-coil
//! currents `I_m`, with the rotation constant Ω, the envelope width σ and the phase
//! reference I0 known. Then `P = (A + iB)/(C − background)` and `δ = atan2(B, A)`.
//!
//! The design matrix `X` (rows `[w_m cos Ωx_m, w_m sin Ωx_m, 1]`, `w_m = e^{−x_m²/2σ²}`)
//! depends only on the currents, so it is factorised once ([`NPointDesign`], a QR
//! factorisation by twice-iterated Gram–Schmidt, stable for any N ≥ 3) and applied to many
//! sets of readings. The parameter covariance is `σ_n² (XᵀX)⁻¹ = σ_n² R⁻¹R⁻ᵀ`, with the
//! noise level σ_n per reading either given or estimated from the residuals,
//! `σ_n² = RSS/(N − 3)`. Uncertainties of `Re P`, `Im P`, `|P|` and `δ` follow by first-order
//! propagation through the full covariance (the background is taken as exact).
//!
//! A design whose columns are (numerically) dependent — for example four equal currents,
//! which make `cos Ωx` a multiple of the constant column — is refused, never solved.
//!
//! ```
//! use echolock_analysis::four_point::{NPointDesign, NPointModel};
//! let model = NPointModel { omega_rad_per_a: 1.5, envelope_width_a: f64::INFINITY, reference_a: 0.0 };
//! let step = core::f64::consts::FRAC_PI_2 / 1.5;
//! let currents: Vec<f64> = (0..4).map(|k| 0.1 + k as f64 * step).collect();
//! let design = NPointDesign::new(&model, &currents).unwrap();
//! // n = 0.3 cos(Ωx) − 0.1 sin(Ωx) + 2
//! let n: Vec<f64> = currents.iter().map(|&i| 0.3 * (1.5 * i).cos() - 0.1 * (1.5 * i).sin() + 2.0).collect();
//! let fit = design.fit(&n).unwrap();
//! assert!((fit.a - 0.3).abs() < 1e-12 && (fit.b + 0.1).abs() < 1e-12 && (fit.c - 2.0).abs() < 1e-12);
//! ```

/// The known part of the signal model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NPointModel {
    /// Rotation constant Ω of the phase coil (rad/A).
    pub omega_rad_per_a: f64,
    /// Envelope width σ (A); `f64::INFINITY` for no envelope.
    pub envelope_width_a: f64,
    /// Phase reference I0 (A): the current about which the envelope is centred and from
    /// which the phase is counted.
    pub reference_a: f64,
}

/// Why a reduction was refused.
#[derive(Clone, Debug, PartialEq)]
pub enum FitError {
    /// A model parameter is out of range.
    Model {
        /// Parameter name (`omega_rad_per_a`, `envelope_width_a`, `reference_a`).
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
    /// Fewer than three currents.
    TooFewPoints(usize),
    /// The numbers of currents and readings differ.
    LengthMismatch {
        /// Currents.
        currents: usize,
        /// Readings.
        readings: usize,
    },
    /// A current or a reading is NaN or infinite.
    NonFinite {
        /// `current` or `reading`.
        what: &'static str,
        /// 0-based index in the set.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The currents do not determine A, B and C (e.g. all equal, or spaced by whole periods).
    Singular {
        /// The smallest relative pivot of the factorisation.
        relative_pivot: f64,
    },
    /// The currents' phases Ω(I − I0) nearly coincide (currents whole periods apart, or
    /// nearly): A and B are not determined, although rounding may keep the fit from being
    /// exactly singular.
    PhasesNotSpread {
        /// Smallest eigenvalue of the covariance of `(w cos Ωx, w sin Ωx)` over the set (0.5
        /// for phases spread evenly around the circle).
        spread: f64,
    },
    /// A noise estimate was asked from the residuals of a set with no residual degree of
    /// freedom (N = 3).
    NoResidualDof,
    /// A given noise level is not finite and > 0.
    BadNoise(f64),
    /// A noise estimate was asked from the residuals of a set that fits exactly.
    ExactFit,
    /// `C − background` is zero or the result is not finite.
    NoPolarisation {
        /// `C − background` (A).
        c_prime: f64,
    },
}

impl std::fmt::Display for FitError {
    #[inline]
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FitError::Model {
                field,
                value,
                allowed,
            } => write!(f, "`{field}` = {value}: {allowed}"),
            FitError::TooFewPoints(n) => {
                write!(f, "{n} currents: the N-point fit needs at least 3")
            }
            FitError::LengthMismatch { currents, readings } => write!(
                f,
                "{currents} currents but {readings} readings: need one reading per current"
            ),
            FitError::NonFinite { what, index, value } => {
                write!(f, "{what} {} = {value}: must be a finite number", index + 1)
            }
            FitError::Singular { relative_pivot } => write!(
                f,
                "the currents do not determine A, B and C (singular fit, relative pivot {relative_pivot:.1e}): they must cover different phases of the oscillation, not be equal or whole periods apart"
            ),
            FitError::PhasesNotSpread { spread } => write!(
                f,
                "the currents' phases Ω(I − I0) nearly coincide (spread {spread:.1e}; evenly spread phases give 0.5, at least {MIN_PHASE_SPREAD:.0e} is needed): the currents are (close to) whole periods apart and do not determine A and B; space them a fraction of a period apart (a quarter period for four points)"
            ),
            FitError::NoResidualDof => write!(
                f,
                "a noise estimate from the residuals needs at least 4 points (3 parameters are fitted)"
            ),
            FitError::BadNoise(s) => write!(f, "noise level {s} A: must be finite and > 0"),
            FitError::ExactFit => write!(
                f,
                "the set fits exactly (zero residual): it gives no noise estimate of its own; pool the noise over the file or give a level"
            ),
            FitError::NoPolarisation { c_prime } => write!(
                f,
                "C − background = {c_prime} A: the polarisation (A + iB)/(C − background) is undefined"
            ),
        }
    }
}

impl std::error::Error for FitError {}

/// Relative pivot below which a design is refused as singular.
pub const SINGULAR_PIVOT: f64 = 1e-9;

/// Smallest accepted spread of a set's phases: the smallest eigenvalue of the covariance of
/// `(w cos Ωx, w sin Ωx)` over its currents (0.5 for phases spread evenly around the
/// circle). Below it the variances of A and B are more than ~500 times those of an evenly
/// spread set of the same size: the set is (close to) whole periods apart.
pub const MIN_PHASE_SPREAD: f64 = 1e-3;

/// Smallest eigenvalue of the covariance of the rows' first two columns.
fn phase_spread(rows: &[[f64; 3]]) -> f64 {
    let n = rows.len() as f64;
    let (m0, m1) = rows
        .iter()
        .fold((0.0, 0.0), |(a, b), r| (a + r[0] / n, b + r[1] / n));
    let (mut s00, mut s01, mut s11) = (0.0, 0.0, 0.0);
    for r in rows {
        let (d0, d1) = (r[0] - m0, r[1] - m1);
        s00 += d0 * d0 / n;
        s01 += d0 * d1 / n;
        s11 += d1 * d1 / n;
    }
    let half_tr = 0.5 * (s00 + s11);
    let det = s00 * s11 - s01 * s01;
    half_tr - (half_tr * half_tr - det).max(0.0).sqrt()
}

/// The factorised design of one set of currents: applies to any readings at those currents.
#[derive(Clone, Debug, PartialEq)]
pub struct NPointDesign {
    /// N rows of X, `[w cos Ωx, w sin Ωx, 1]`, then N rows of the pseudo-inverse
    /// transposed (β = Σ_m pinv[m] · n_m): one allocation per design.
    data: Vec<[f64; 3]>,
    /// (XᵀX)⁻¹.
    unit_cov: [[f64; 3]; 3],
    model: NPointModel,
}

/// The least-squares solution for one set of readings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NPointFit {
    /// Cosine amplitude A (detector units).
    pub a: f64,
    /// Sine amplitude B (detector units).
    pub b: f64,
    /// Offset C (detector units).
    pub c: f64,
    /// Residual sum of squares (detector units²).
    pub rss: f64,
    /// Residual degrees of freedom, N − 3.
    pub dof: usize,
}

/// Polarisation with uncertainties from one N-point fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolarisationEstimate {
    /// A (detector units).
    pub a: f64,
    /// B (detector units).
    pub b: f64,
    /// C (detector units).
    pub c: f64,
    /// Covariance of (A, B, C).
    pub cov_abc: [[f64; 3]; 3],
    /// Standard uncertainty of A.
    pub a_err: f64,
    /// Standard uncertainty of B.
    pub b_err: f64,
    /// Standard uncertainty of C.
    pub c_err: f64,
    /// Re P = A/(C − background).
    pub p_re: f64,
    /// Im P = B/(C − background).
    pub p_im: f64,
    /// |P|.
    pub p_mag: f64,
    /// δ = atan2(B, A) (rad).
    pub phase_rad: f64,
    /// Covariance of (Re P, Im P).
    pub cov_p: [[f64; 2]; 2],
    /// Standard uncertainty of Re P.
    pub p_re_err: f64,
    /// Standard uncertainty of Im P.
    pub p_im_err: f64,
    /// Standard uncertainty of |P| (first order; at |P| = 0 the Rayleigh scale).
    pub p_mag_err: f64,
    /// Standard uncertainty of δ (rad), first order, capped at π (π when |A + iB| = 0).
    pub phase_err_rad: f64,
    /// The noise level per reading used (detector units).
    pub noise: f64,
}

impl NPointDesign {
    /// Factorise the design of `currents_a` under `model`. Refuses fewer than three
    /// currents, non-finite values and singular designs.
    #[inline]
    pub fn new(model: &NPointModel, currents_a: &[f64]) -> Result<Self, FitError> {
        Self::build(model, currents_a, None)
    }

    /// The same design, with `cos ΩI_m` and `sin ΩI_m` of the currents given
    /// (`phase_factors[m] = (cos ΩI_m, sin ΩI_m)`): the phases about I0 then follow by the
    /// angle-addition formulas, `cos Ω(I − I0) = cos ΩI cos ΩI0 + sin ΩI sin ΩI0`, …, with
    /// one sine and cosine per design instead of N — for many designs that share their
    /// currents and differ in I0 (a facility file: one I0 per point).
    #[inline]
    pub fn with_phase_factors(
        model: &NPointModel,
        currents_a: &[f64],
        phase_factors: &[(f64, f64)],
    ) -> Result<Self, FitError> {
        if phase_factors.len() != currents_a.len() {
            return Err(FitError::LengthMismatch {
                currents: currents_a.len(),
                readings: phase_factors.len(),
            });
        }
        Self::build(model, currents_a, Some(phase_factors))
    }

    /// `(cos ΩI_m, sin ΩI_m)` for [`Self::with_phase_factors`].
    #[inline]
    pub fn phase_factors(omega_rad_per_a: f64, currents_a: &[f64]) -> Vec<(f64, f64)> {
        currents_a
            .iter()
            .map(|&i| {
                let (s, c) = (omega_rad_per_a * i).sin_cos();
                (c, s)
            })
            .collect()
    }

    #[inline]
    fn build(
        model: &NPointModel,
        currents_a: &[f64],
        phase_factors: Option<&[(f64, f64)]>,
    ) -> Result<Self, FitError> {
        if !(model.omega_rad_per_a.is_finite() && model.omega_rad_per_a != 0.0) {
            return Err(FitError::Model {
                field: "omega_rad_per_a",
                value: model.omega_rad_per_a,
                allowed: "must be finite and non-zero (rad/A)",
            });
        }
        if !(model.envelope_width_a > 0.0) {
            return Err(FitError::Model {
                field: "envelope_width_a",
                value: model.envelope_width_a,
                allowed: "must be > 0 (A), or inf for no envelope",
            });
        }
        if !model.reference_a.is_finite() {
            return Err(FitError::Model {
                field: "reference_a",
                value: model.reference_a,
                allowed: "must be finite (A)",
            });
        }
        let n = currents_a.len();
        if n < 3 {
            return Err(FitError::TooFewPoints(n));
        }
        let inv_two_s2 = if model.envelope_width_a.is_infinite() {
            0.0
        } else {
            0.5 / (model.envelope_width_a * model.envelope_width_a)
        };
        let (s0, c0) = (model.omega_rad_per_a * model.reference_a).sin_cos();
        let mut data = vec![[0.0f64; 3]; 2 * n];
        for (index, &i) in currents_a.iter().enumerate() {
            if !i.is_finite() {
                return Err(FitError::NonFinite {
                    what: "current",
                    index,
                    value: i,
                });
            }
            let x = i - model.reference_a;
            let w = if inv_two_s2 > 0.0 {
                (-x * x * inv_two_s2).exp()
            } else {
                1.0
            };
            let (s, c) = match phase_factors {
                Some(f) => {
                    let (ci, si) = f[index];
                    (si * c0 - ci * s0, ci * c0 + si * s0)
                }
                None => (model.omega_rad_per_a * x).sin_cos(),
            };
            data[index] = [w * c, w * s, 1.0];
        }
        let (rows, q) = data.split_at_mut(n);
        let spread = phase_spread(rows);
        // Well-conditioned designs (every four-point set over one period) are solved by the
        // normal equations, (XᵀX)⁻¹ by cofactors: exact to a few ulps when cond(X) is small,
        // and cheap. Poorer ones go through a QR factorisation, which keeps full accuracy
        // down to the singularity threshold.
        let unit_cov = match normal_equations_inverse(rows) {
            Some(inv) => {
                for (qm, x) in q.iter_mut().zip(rows.iter()) {
                    *qm = [
                        inv[0][0] * x[0] + inv[0][1] * x[1] + inv[0][2] * x[2],
                        inv[1][0] * x[0] + inv[1][1] * x[1] + inv[1][2] * x[2],
                        inv[2][0] * x[0] + inv[2][1] * x[1] + inv[2][2] * x[2],
                    ];
                }
                inv
            }
            None => {
                q.copy_from_slice(rows);
                let (r, pivot) = qr3_in_place(rows, q);
                if !(pivot > SINGULAR_PIVOT) {
                    return Err(FitError::Singular {
                        relative_pivot: pivot,
                    });
                }
                let rinv = invert_upper(&r);
                // pinv = R⁻¹ Qᵀ: row m of its transpose is R⁻¹ q_m (computed in place).
                for qm in q.iter_mut() {
                    let v = *qm;
                    *qm = [
                        rinv[0][0] * v[0] + rinv[0][1] * v[1] + rinv[0][2] * v[2],
                        rinv[1][1] * v[1] + rinv[1][2] * v[2],
                        rinv[2][2] * v[2],
                    ];
                }
                // (XᵀX)⁻¹ = R⁻¹ R⁻ᵀ.
                let g = &rinv;
                let c00 = g[0][0] * g[0][0] + g[0][1] * g[0][1] + g[0][2] * g[0][2];
                let c01 = g[0][1] * g[1][1] + g[0][2] * g[1][2];
                let c02 = g[0][2] * g[2][2];
                let c11 = g[1][1] * g[1][1] + g[1][2] * g[1][2];
                let c12 = g[1][2] * g[2][2];
                let c22 = g[2][2] * g[2][2];
                [[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]
            }
        };
        if !(spread >= MIN_PHASE_SPREAD) {
            return Err(FitError::PhasesNotSpread { spread });
        }
        Ok(NPointDesign {
            data,
            unit_cov,
            model: *model,
        })
    }

    #[inline]
    fn rows(&self) -> &[[f64; 3]] {
        &self.data[..self.data.len() / 2]
    }

    #[inline]
    fn pinv(&self) -> &[[f64; 3]] {
        &self.data[self.data.len() / 2..]
    }

    /// Number of currents.
    #[inline]
    pub fn points(&self) -> usize {
        self.rows().len()
    }

    /// The model this design was made for.
    #[inline]
    pub fn model(&self) -> &NPointModel {
        &self.model
    }

    /// (XᵀX)⁻¹.
    #[inline]
    pub fn unit_covariance(&self) -> &[[f64; 3]; 3] {
        &self.unit_cov
    }

    /// Row m of the design matrix, `[w cos Ωx, w sin Ωx, 1]`.
    #[inline]
    pub fn row(&self, m: usize) -> Option<&[f64; 3]> {
        self.rows().get(m)
    }

    /// Least-squares `(A, B, C)` for the readings at this design's currents.
    #[inline]
    pub fn fit(&self, readings: &[f64]) -> Result<NPointFit, FitError> {
        if readings.len() != self.rows().len() {
            return Err(FitError::LengthMismatch {
                currents: self.rows().len(),
                readings: readings.len(),
            });
        }
        let mut beta = [0.0f64; 3];
        for (index, (p, &y)) in self.pinv().iter().zip(readings).enumerate() {
            if !y.is_finite() {
                return Err(FitError::NonFinite {
                    what: "reading",
                    index,
                    value: y,
                });
            }
            beta[0] += p[0] * y;
            beta[1] += p[1] * y;
            beta[2] += p[2] * y;
        }
        let rss = self
            .rows()
            .iter()
            .zip(readings)
            .map(|(x, &y)| {
                let r = y - (x[0] * beta[0] + x[1] * beta[1] + x[2] * beta[2]);
                r * r
            })
            .sum();
        Ok(NPointFit {
            a: beta[0],
            b: beta[1],
            c: beta[2],
            rss,
            dof: self.rows().len() - 3,
        })
    }

    /// The model's prediction at current m for `(A, B, C)`.
    #[inline]
    pub fn predict(&self, m: usize, a: f64, b: f64, c: f64) -> Option<f64> {
        self.rows().get(m).map(|x| x[0] * a + x[1] * b + x[2] * c)
    }
}

/// How the noise of the readings is modelled for the uncertainties.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NoiseModel {
    /// Every reading has the same standard deviation σ (detector units).
    White(f64),
    /// Counting (shot) noise: reading m has variance `κ·μ_m`, proportional to its mean
    /// (taken as the fitted value); κ in detector units. For Poisson counts scaled to a
    /// current, κ is the current per count rate (charge per count / dwell).
    Shot(f64),
}

impl NPointDesign {
    /// Leverages `h_mm = x_mᵀ (XᵀX)⁻¹ x_m` (the hat matrix's diagonal; they sum to 3).
    #[inline]
    pub fn leverages(&self) -> Vec<f64> {
        self.rows()
            .iter()
            .map(|x| {
                let mut h = 0.0;
                for j in 0..3 {
                    for k in 0..3 {
                        h += x[j] * self.unit_cov[j][k] * x[k];
                    }
                }
                h
            })
            .collect()
    }

    /// `Σ_m (1 − h_mm) μ̂_m`: under shot noise `E[RSS] = κ ×` this, so that κ is estimated,
    /// pooled over many sets, as `ΣRSS / Σ` this.
    #[inline]
    pub fn shot_rss_scale(&self, fit: &NPointFit) -> f64 {
        self.leverages()
            .iter()
            .zip(self.rows())
            .map(|(h, x)| (1.0 - h) * (x[0] * fit.a + x[1] * fit.b + x[2] * fit.c))
            .sum()
    }

    /// Uncertainties of `fit` under `noise`: `cov = X⁺ V X⁺ᵀ` with `V = diag(v_m)`.
    #[inline]
    pub fn estimate(
        &self,
        fit: &NPointFit,
        noise: NoiseModel,
        background: f64,
    ) -> Result<PolarisationEstimate, FitError> {
        match noise {
            NoiseModel::White(s) => {
                if !(s.is_finite() && s > 0.0) {
                    return Err(FitError::BadNoise(s));
                }
                let s2 = s * s;
                let cov = self.unit_cov.map(|row| row.map(|v| v * s2));
                polarisation(fit.a, fit.b, fit.c, cov, background, s)
            }
            NoiseModel::Shot(kappa) => {
                if !(kappa.is_finite() && kappa > 0.0) {
                    return Err(FitError::BadNoise(kappa));
                }
                let mut cov = [[0.0; 3]; 3];
                let mut sum_v = 0.0;
                for (p, x) in self.pinv().iter().zip(self.rows()) {
                    let mu = x[0] * fit.a + x[1] * fit.b + x[2] * fit.c;
                    if !(mu > 0.0) {
                        // Counting noise needs positive mean readings.
                        return Err(FitError::BadNoise(kappa * mu));
                    }
                    let v = kappa * mu;
                    sum_v += v;
                    for j in 0..3 {
                        for k in 0..3 {
                            cov[j][k] += p[j] * v * p[k];
                        }
                    }
                }
                let rms = (sum_v / self.rows().len() as f64).sqrt();
                polarisation(fit.a, fit.b, fit.c, cov, background, rms)
            }
        }
    }
}

impl NPointDesign {
    /// Uncertainties with the noise level estimated from the set's own residuals,
    /// `σ = √(RSS/(N − 3))` (one degree of freedom for N = 4: a very noisy estimate).
    #[inline]
    pub fn estimate_with_residual_noise(
        &self,
        fit: &NPointFit,
        background: f64,
    ) -> Result<PolarisationEstimate, FitError> {
        let s = fit.residual_sigma().ok_or(FitError::NoResidualDof)?;
        // A perfect fit (RSS = 0) leaves no noise estimate; report it as such.
        if !(s > 0.0) {
            return Err(FitError::ExactFit);
        }
        self.estimate(fit, NoiseModel::White(s), background)
    }
}

impl NPointFit {
    /// Noise level per reading estimated from the residuals, `√(RSS/(N − 3))`; `None` for
    /// N = 3.
    #[inline]
    pub fn residual_sigma(&self) -> Option<f64> {
        (self.dof > 0).then(|| (self.rss / self.dof as f64).sqrt())
    }
}

/// `P = (A + iB)/(C − background)` and `δ = atan2(B, A)` with first-order uncertainties from
/// the covariance of `(A, B, C)`.
#[inline]
pub fn polarisation(
    a: f64,
    b: f64,
    c: f64,
    cov_abc: [[f64; 3]; 3],
    background: f64,
    noise: f64,
) -> Result<PolarisationEstimate, FitError> {
    let cp = c - background;
    let p_re = a / cp;
    let p_im = b / cp;
    if !(cp != 0.0 && p_re.is_finite() && p_im.is_finite()) {
        return Err(FitError::NoPolarisation { c_prime: cp });
    }
    // Written without hypot (which is slow): |P| ≪ 1e150, so nothing overflows.
    let p_mag = match (p_re * p_re + p_im * p_im).sqrt() {
        m if m.is_finite() => m,
        _ => p_re.hypot(p_im),
    };
    // J = ∂(Re P, Im P)/∂(A, B, C) = (1/C′)[[1, 0, −Re P], [0, 1, −Im P]]; cov_p = J Σ Jᵀ.
    let i2 = 1.0 / (cp * cp);
    let s = &cov_abc;
    let c00 = i2 * (s[0][0] - 2.0 * p_re * s[0][2] + p_re * p_re * s[2][2]);
    let c11 = i2 * (s[1][1] - 2.0 * p_im * s[1][2] + p_im * p_im * s[2][2]);
    let c01 = i2 * (s[0][1] - p_im * s[0][2] - p_re * s[1][2] + p_re * p_im * s[2][2]);
    let cov_p = [[c00, c01], [c01, c11]];
    // var|P| = gᵀ cov_p g with g = P/|P|; var δ = hᵀ Σ h with h = (−B, A)/(A² + B²).
    let p2 = p_mag * p_mag;
    let p_mag_var = if p2 > 0.0 {
        (p_re * p_re * c00 + 2.0 * p_re * p_im * c01 + p_im * p_im * c11) / p2
    } else {
        0.5 * (cov_p[0][0] + cov_p[1][1])
    };
    let r2 = a * a + b * b;
    let phase_err_rad = if r2 > 0.0 {
        let v = (b * b * s[0][0] - 2.0 * a * b * s[0][1] + a * a * s[1][1]) / (r2 * r2);
        v.max(0.0).sqrt().min(core::f64::consts::PI)
    } else {
        core::f64::consts::PI
    };
    Ok(PolarisationEstimate {
        a,
        b,
        c,
        cov_abc,
        a_err: cov_abc[0][0].max(0.0).sqrt(),
        b_err: cov_abc[1][1].max(0.0).sqrt(),
        c_err: cov_abc[2][2].max(0.0).sqrt(),
        p_re,
        p_im,
        p_mag,
        phase_rad: b.atan2(a),
        cov_p,
        p_re_err: cov_p[0][0].max(0.0).sqrt(),
        p_im_err: cov_p[1][1].max(0.0).sqrt(),
        p_mag_err: p_mag_var.max(0.0).sqrt(),
        phase_err_rad,
        noise,
    })
}

/// The currents of an evenly spaced N-point set over one period of rotation constant
/// `omega_rad_per_a`, starting at `first_a`: `I_k = first + k·2π/(NΩ)` (PHYSICS.md §4).
pub fn evenly_spaced_currents(first_a: f64, omega_rad_per_a: f64, points: usize) -> Vec<f64> {
    let step = core::f64::consts::TAU / (points as f64 * omega_rad_per_a);
    (0..points).map(|k| first_a + k as f64 * step).collect()
}

/// `(XᵀX)⁻¹` by cofactors if X is well conditioned: the product of the squared relative
/// pivots, `det(XᵀX)/Π_k (XᵀX)_kk`, must exceed 1e-3 (cond(X) ≲ 10², so the normal
/// equations lose at most ~4 of the 16 digits); `None` otherwise.
fn normal_equations_inverse(rows: &[[f64; 3]]) -> Option<[[f64; 3]; 3]> {
    let mut g = [0.0f64; 6]; // 00 01 02 11 12 22
    for x in rows {
        g[0] += x[0] * x[0];
        g[1] += x[0] * x[1];
        g[2] += x[0] * x[2];
        g[3] += x[1] * x[1];
        g[4] += x[1] * x[2];
        g[5] += x[2] * x[2];
    }
    let [g00, g01, g02, g11, g12, g22] = g;
    let c00 = g11 * g22 - g12 * g12;
    let c01 = g02 * g12 - g01 * g22;
    let c02 = g01 * g12 - g02 * g11;
    let det = g00 * c00 + g01 * c01 + g02 * c02;
    let scale = g00 * g11 * g22;
    if !(det > 1e-3 * scale) || !det.is_finite() {
        return None;
    }
    let c11 = g00 * g22 - g02 * g02;
    let c12 = g01 * g02 - g00 * g12;
    let c22 = g00 * g11 - g01 * g01;
    let inv = 1.0 / det;
    Some([
        [c00 * inv, c01 * inv, c02 * inv],
        [c01 * inv, c11 * inv, c12 * inv],
        [c02 * inv, c12 * inv, c22 * inv],
    ])
}

/// QR of the N×3 matrix `rows` by modified Gram–Schmidt with selective
/// reorthogonalisation ("twice is enough": a column that lost more than half its norm is
/// orthogonalised a second time), Q written into `q` (a copy of `rows` on entry). Returns R
/// (3×3 upper triangular) and the smallest relative pivot `|R_kk| / ‖x_k‖`.
fn qr3_in_place(rows: &[[f64; 3]], q: &mut [[f64; 3]]) -> ([[f64; 3]; 3], f64) {
    let mut r = [[0.0f64; 3]; 3];
    let mut pivot = f64::INFINITY;
    for k in 0..3 {
        let norm0 = rows.iter().map(|x| x[k] * x[k]).sum::<f64>().sqrt();
        let mut norm = norm0;
        for pass in 0..2 {
            if k == 0 || (pass == 1 && !(norm < 0.5 * norm0)) {
                break;
            }
            for j in 0..k {
                let d: f64 = q.iter().map(|qm| qm[j] * qm[k]).sum();
                r[j][k] += d;
                for qm in q.iter_mut() {
                    qm[k] -= d * qm[j];
                }
            }
            norm = q.iter().map(|qm| qm[k] * qm[k]).sum::<f64>().sqrt();
        }
        let rel = if norm0 > 0.0 { norm / norm0 } else { 0.0 };
        pivot = pivot.min(rel);
        r[k][k] = norm;
        if norm > 0.0 {
            let inv = 1.0 / norm;
            for qm in q.iter_mut() {
                qm[k] *= inv;
            }
        }
    }
    (r, pivot)
}

/// Inverse of an upper-triangular 3×3 matrix with non-zero diagonal.
// Indices mirror the back-substitution formula; the loop reads other rows of `inv`.
#[allow(clippy::needless_range_loop)]
fn invert_upper(r: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut inv = [[0.0f64; 3]; 3];
    for j in (0..3).rev() {
        inv[j][j] = 1.0 / r[j][j];
        for k in (j + 1)..3 {
            let s: f64 = ((j + 1)..=k).map(|l| r[j][l] * inv[l][k]).sum();
            inv[j][k] = -s / r[j][j];
        }
    }
    inv
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The first-order uncertainties of P against a numerical Jacobian (central differences
    /// of Re P, Im P, |P| and δ in A, B, C) through a full, correlated covariance of (A, B, C):
    /// every term of the propagation, var(C) and its correlations included.
    #[test]
    fn polarisation_uncertainties_are_the_numerical_propagation() {
        let (a, b, c, bkg) = (0.21, -0.13, 1.07, 0.02);
        let cov = [
            [4.0e-6, 0.7e-6, 1.1e-6],
            [0.7e-6, 3.0e-6, -0.9e-6],
            [1.1e-6, -0.9e-6, 5.0e-6],
        ];
        let e = polarisation(a, b, c, cov, bkg, 1e-3).unwrap();
        let f = |x: [f64; 3]| {
            let cp = x[2] - bkg;
            let (re, im) = (x[0] / cp, x[1] / cp);
            [re, im, re.hypot(im), x[1].atan2(x[0])]
        };
        let h = 1e-6;
        let mut jac = [[0.0f64; 3]; 4];
        for k in 0..3 {
            let (mut up, mut dn) = ([a, b, c], [a, b, c]);
            up[k] += h;
            dn[k] -= h;
            let (fu, fd) = (f(up), f(dn));
            for q in 0..4 {
                jac[q][k] = (fu[q] - fd[q]) / (2.0 * h);
            }
        }
        let var = |q: usize, r: usize| {
            let mut v = 0.0;
            for j in 0..3 {
                for k in 0..3 {
                    v += jac[q][j] * cov[j][k] * jac[r][k];
                }
            }
            v
        };
        let close = |got: f64, want: f64, what: &str| {
            assert!((got / want - 1.0).abs() < 1e-7, "{what}: {got} vs {want}");
        };
        close(e.cov_p[0][0], var(0, 0), "var Re P");
        close(e.cov_p[1][1], var(1, 1), "var Im P");
        close(e.cov_p[0][1], var(0, 1), "cov(Re P, Im P)");
        close(e.p_mag_err, var(2, 2).sqrt(), "σ|P|");
        close(e.phase_err_rad, var(3, 3).sqrt(), "σδ");
    }
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn model() -> NPointModel {
        NPointModel {
            omega_rad_per_a: 1.557,
            envelope_width_a: 57.0,
            reference_a: 1.78,
        }
    }

    /// Slow, obvious reference: normal equations solved by Cramer's rule.
    fn normal_equations(rows: &[[f64; 3]], y: &[f64]) -> ([f64; 3], [[f64; 3]; 3]) {
        let mut g = [[0.0; 3]; 3];
        let mut h = [0.0; 3];
        for (x, &yy) in rows.iter().zip(y) {
            for j in 0..3 {
                h[j] += x[j] * yy;
                for k in 0..3 {
                    g[j][k] += x[j] * x[k];
                }
            }
        }
        let det = |m: &[[f64; 3]; 3]| {
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        };
        let d = det(&g);
        let mut beta = [0.0; 3];
        for (j, bj) in beta.iter_mut().enumerate() {
            let mut m = g;
            for k in 0..3 {
                m[k][j] = h[k];
            }
            *bj = det(&m) / d;
        }
        // Inverse by cofactors.
        let mut inv = [[0.0; 3]; 3];
        for (j, row) in inv.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                let (a0, a1) = ((k + 1) % 3, (k + 2) % 3);
                let (b0, b1) = ((j + 1) % 3, (j + 2) % 3);
                *v = (g[a0][b0] * g[a1][b1] - g[a0][b1] * g[a1][b0]) / d;
            }
        }
        (beta, inv)
    }

    #[test]
    fn matches_normal_equations_for_many_designs() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let u = rand_distr::Uniform::new(-3.0, 3.0).unwrap();
        for n in 3..9 {
            for _ in 0..20 {
                let currents: Vec<f64> = (0..n).map(|_| u.sample(&mut rng)).collect();
                let y: Vec<f64> = (0..n).map(|_| u.sample(&mut rng)).collect();
                // Random currents may bunch in phase: such sets are refused (issue 18).
                let d = match NPointDesign::new(&model(), &currents) {
                    Err(FitError::PhasesNotSpread { spread }) => {
                        assert!(spread < MIN_PHASE_SPREAD);
                        continue;
                    }
                    other => other.unwrap(),
                };
                let fit = d.fit(&y).unwrap();
                let (beta, inv) = normal_equations(d.rows(), &y);
                let scale = beta.iter().map(|b| b.abs()).fold(1.0, f64::max);
                assert!((fit.a - beta[0]).abs() < 1e-9 * scale, "{fit:?} {beta:?}");
                assert!((fit.b - beta[1]).abs() < 1e-9 * scale);
                assert!((fit.c - beta[2]).abs() < 1e-9 * scale);
                for j in 0..3 {
                    for k in 0..3 {
                        let s = inv[j][j].abs().max(inv[k][k].abs());
                        assert!((d.unit_covariance()[j][k] - inv[j][k]).abs() < 1e-8 * s);
                    }
                }
            }
        }
    }

    /// The phase spread, worked by hand: evenly spread phases give 0.5 (the covariance of
    /// (cos θ, sin θ) is I/2), for 3, 4 or 7 points; phases 0, π/2 and π give the covariance
    /// diag(2/3, 2/9) (means (0, 1/3)), whose smaller eigenvalue is 2/9; a tilted copy of the
    /// same three points (rotated by 0.3 rad) the same 2/9.
    #[test]
    fn phase_spread_known_answers() {
        let row = |th: f64| [th.cos(), th.sin(), 1.0];
        for n in [3usize, 4, 7] {
            let rows: Vec<_> = (0..n)
                .map(|k| row(0.2 + core::f64::consts::TAU * k as f64 / n as f64))
                .collect();
            assert!((phase_spread(&rows) - 0.5).abs() < 1e-15, "{n}");
        }
        let half_pi = core::f64::consts::FRAC_PI_2;
        for tilt in [0.0, 0.3] {
            let rows = [row(tilt), row(tilt + half_pi), row(tilt + 2.0 * half_pi)];
            assert!((phase_spread(&rows) - 2.0 / 9.0).abs() < 1e-15, "{tilt}");
        }
    }

    /// `with_phase_factors` (the phases about I0 by angle addition from `cos ΩI`, `sin ΩI`)
    /// gives the design `new` computes directly, and `phase_factors` are those cosines and
    /// sines.
    #[test]
    fn phase_factors_give_the_direct_design() {
        let m = model();
        let currents = [0.3, 1.1, 1.9, 2.2, 3.4];
        let f = NPointDesign::phase_factors(m.omega_rad_per_a, &currents);
        assert_eq!(f.len(), currents.len());
        for (&(c, s), &i) in f.iter().zip(&currents) {
            assert_eq!(
                (c, s),
                ((m.omega_rad_per_a * i).cos(), (m.omega_rad_per_a * i).sin())
            );
        }
        let direct = NPointDesign::new(&m, &currents).unwrap();
        let added = NPointDesign::with_phase_factors(&m, &currents, &f).unwrap();
        for k in 0..currents.len() {
            let (a, b) = (direct.row(k).unwrap(), added.row(k).unwrap());
            for j in 0..3 {
                assert!((a[j] - b[j]).abs() < 1e-14, "row {k}: {a:?} vs {b:?}");
            }
        }
        assert!(matches!(
            NPointDesign::with_phase_factors(&m, &currents, &f[..4]),
            Err(FitError::LengthMismatch { .. })
        ));
    }

    #[test]
    fn four_quarter_period_points_have_the_textbook_covariance() {
        // Without envelope, 4 points a quarter period apart: var(A) = var(B) = σ²/2,
        // var(C) = σ²/4, no correlations (data README, "Noise").
        let m = NPointModel {
            envelope_width_a: f64::INFINITY,
            ..model()
        };
        let currents = evenly_spaced_currents(0.1, m.omega_rad_per_a, 4);
        let d = NPointDesign::new(&m, &currents).unwrap();
        let c = d.unit_covariance();
        assert!((c[0][0] - 0.5).abs() < 1e-14 && (c[1][1] - 0.5).abs() < 1e-14);
        assert!((c[2][2] - 0.25).abs() < 1e-14);
        assert!(c[0][1].abs() < 1e-14 && c[0][2].abs() < 1e-14 && c[1][2].abs() < 1e-14);
    }

    #[test]
    fn singular_and_bad_input_is_refused() {
        let m = model();
        let e = NPointDesign::new(&m, &[0.5; 4]).unwrap_err();
        assert!(matches!(e, FitError::Singular { .. }), "{e}");
        assert!(e.to_string().contains("singular"));
        // Whole periods apart: cos and sin columns constant up to the (tiny) envelope change.
        let period = core::f64::consts::TAU / m.omega_rad_per_a;
        let e = NPointDesign::new(
            &NPointModel {
                envelope_width_a: f64::INFINITY,
                ..m
            },
            &[0.1, 0.1 + period, 0.1 + 2.0 * period, 0.1 + 3.0 * period],
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                FitError::Singular { .. } | FitError::PhasesNotSpread { .. }
            ),
            "{e}"
        );
        // Issue 18: one period apart by a frequency 0.1 % off (what a calibration gives), with
        // the envelope: not singular to rounding, but A and B undetermined.
        let e = NPointDesign::new(
            &m,
            &[
                0.1,
                0.1 + 1.001 * period,
                0.1 + 2.002 * period,
                0.1 + 3.003 * period,
            ],
        )
        .unwrap_err();
        assert!(matches!(e, FitError::PhasesNotSpread { .. }), "{e}");
        assert!(e.to_string().contains("whole periods apart"), "{e}");
        // A quarter period apart: spread 0.5.
        let q = evenly_spaced_currents(0.1, m.omega_rad_per_a, 4);
        assert!(NPointDesign::new(&m, &q).is_ok());
        assert!(matches!(
            NPointDesign::new(&m, &[0.1, 0.2]).unwrap_err(),
            FitError::TooFewPoints(2)
        ));
        let e = NPointDesign::new(&m, &[0.1, f64::NAN, 0.3, 0.4]).unwrap_err();
        assert!(matches!(
            e,
            FitError::NonFinite {
                what: "current",
                index: 1,
                ..
            }
        ));
        assert!(e.to_string().contains("current 2"));
        for (field, mm) in [
            (
                "omega_rad_per_a",
                NPointModel {
                    omega_rad_per_a: f64::NAN,
                    ..m
                },
            ),
            (
                "envelope_width_a",
                NPointModel {
                    envelope_width_a: 0.0,
                    ..m
                },
            ),
            (
                "reference_a",
                NPointModel {
                    reference_a: f64::INFINITY,
                    ..m
                },
            ),
        ] {
            match NPointDesign::new(&mm, &[0.1, 0.9, 1.9, 2.9]) {
                Err(FitError::Model { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{other:?}"),
            }
        }
        let d = NPointDesign::new(&m, &[0.1, 1.1, 2.1, 3.1]).unwrap();
        assert!(matches!(
            d.fit(&[1.0, 2.0, 3.0]).unwrap_err(),
            FitError::LengthMismatch { .. }
        ));
        assert!(matches!(
            d.fit(&[1.0, f64::NAN, 3.0, 4.0]).unwrap_err(),
            FitError::NonFinite {
                what: "reading",
                ..
            }
        ));
        let fit = d.fit(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!(d.estimate(&fit, NoiseModel::White(0.0), 0.0).is_err());
        assert!(d.estimate(&fit, NoiseModel::White(f64::NAN), 0.0).is_err());
        assert!(matches!(
            d.estimate(&fit, NoiseModel::White(0.1), fit.c).unwrap_err(),
            FitError::NoPolarisation { .. }
        ));
        let d3 = NPointDesign::new(&m, &[0.1, 1.1, 2.1]).unwrap();
        let f3 = d3.fit(&[1.0, 2.0, 1.5]).unwrap();
        assert_eq!(
            d3.estimate_with_residual_noise(&f3, 0.0).unwrap_err(),
            FitError::NoResidualDof
        );
        assert!(
            d3.estimate(&f3, NoiseModel::White(0.1), 0.0)
                .unwrap()
                .p_mag
                .is_finite()
        );
    }

    /// Monte Carlo: the reported uncertainties (given noise, and pooled residual noise)
    /// match the observed scatter of every quantity to 3 standard errors of the Monte Carlo,
    /// for N = 4 and N = 6.
    ///
    /// The tolerances: the sample standard deviation of `trials` near-normal values has a
    /// relative standard error 1/√(2(trials − 1)) = 0.50 % at 20 000 trials, so the reported
    /// uncertainty (worked out at the true A, B, C, so that it carries no scatter of its own)
    /// must match the observed one to 3 × 0.50 % = 1.5 %. The pooled noise estimate has its
    /// own relative error 1/√(2 dof) (dof = trials (N − 3): 0.50 % for N = 4, 0.29 % for N = 6),
    /// checked to 3 of those, and the uncertainty from it to 3 × √(1/(2(trials − 1)) +
    /// 1/(2 dof)). At |P| / σ_P ≈ 100 the linearised propagation's own error is O(10⁻⁴),
    /// negligible against these.
    #[test]
    fn reported_uncertainties_match_monte_carlo_scatter() {
        let m = model();
        let normal = Normal::new(0.0, 1.0).unwrap();
        for n in [4usize, 6] {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(40 + n as u64);
            let currents = evenly_spaced_currents(0.1, m.omega_rad_per_a, n);
            let d = NPointDesign::new(&m, &currents).unwrap();
            let (a, b, c, bkg, sigma) = (0.30, -0.12, 1.0, 0.01, 0.004);
            let truth: Vec<f64> = (0..n).map(|k| d.predict(k, a, b, c).unwrap()).collect();
            let trials = 20_000;
            let mut est = Vec::with_capacity(trials);
            let mut rss = 0.0;
            let mut dof = 0;
            for _ in 0..trials {
                let y: Vec<f64> = truth
                    .iter()
                    .map(|t| t + sigma * normal.sample(&mut rng))
                    .collect();
                let fit = d.fit(&y).unwrap();
                rss += fit.rss;
                dof += fit.dof;
                est.push(fit);
            }
            let pooled = (rss / dof as f64).sqrt();
            let se_sd = 1.0 / (2.0 * (trials - 1) as f64).sqrt();
            let se_pooled = 1.0 / (2.0 * dof as f64).sqrt();
            assert!(
                (pooled / sigma - 1.0).abs() < 3.0 * se_pooled,
                "pooled {pooled}, tolerance {}",
                3.0 * se_pooled
            );
            let exact = d.fit(&truth).unwrap();
            let reported = d.estimate(&exact, NoiseModel::White(sigma), bkg).unwrap();
            let reported_pooled = d.estimate(&exact, NoiseModel::White(pooled), bkg).unwrap();
            let values: Vec<PolarisationEstimate> = est
                .iter()
                .map(|f| d.estimate(f, NoiseModel::White(sigma), bkg).unwrap())
                .collect();
            let sd = |f: &dyn Fn(&PolarisationEstimate) -> f64| {
                let xs: Vec<f64> = values.iter().map(f).collect();
                let mu = xs.iter().sum::<f64>() / xs.len() as f64;
                (xs.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / (xs.len() - 1) as f64).sqrt()
            };
            let checks: [(&str, f64, f64, f64); 7] = [
                ("A", sd(&|p| p.a), reported.a_err, reported_pooled.a_err),
                ("B", sd(&|p| p.b), reported.b_err, reported_pooled.b_err),
                ("C", sd(&|p| p.c), reported.c_err, reported_pooled.c_err),
                (
                    "Re P",
                    sd(&|p| p.p_re),
                    reported.p_re_err,
                    reported_pooled.p_re_err,
                ),
                (
                    "Im P",
                    sd(&|p| p.p_im),
                    reported.p_im_err,
                    reported_pooled.p_im_err,
                ),
                (
                    "|P|",
                    sd(&|p| p.p_mag),
                    reported.p_mag_err,
                    reported_pooled.p_mag_err,
                ),
                (
                    "δ",
                    sd(&|p| p.phase_rad),
                    reported.phase_err_rad,
                    reported_pooled.phase_err_rad,
                ),
            ];
            let tol_given = 3.0 * se_sd;
            let tol_pooled = 3.0 * (se_sd * se_sd + se_pooled * se_pooled).sqrt();
            for (name, observed, given, pooled) in checks {
                assert!(
                    (given / observed - 1.0).abs() < tol_given,
                    "N={n} {name}: reported {given} observed {observed}, tolerance {tol_given}"
                );
                assert!(
                    (pooled / observed - 1.0).abs() < tol_pooled,
                    "N={n} {name}: pooled {pooled} observed {observed}, tolerance {tol_pooled}"
                );
            }
        }
    }

    /// The counting-noise model reports as its noise level the rms of the readings'
    /// variances κ μ; a polarisation that overflows (C′ tiny, not 0) is refused as C′ = 0 is.
    #[test]
    fn shot_noise_level_and_an_overflowing_polarisation() {
        let m = model();
        let currents = evenly_spaced_currents(0.1, m.omega_rad_per_a, 4);
        let d = NPointDesign::new(&m, &currents).unwrap();
        let y: Vec<f64> = (0..4)
            .map(|k| d.predict(k, 0.3, 0.1, 1.0).unwrap())
            .collect();
        let fit = d.fit(&y).unwrap();
        let kappa = 0.01;
        let e = d.estimate(&fit, NoiseModel::Shot(kappa), 0.0).unwrap();
        let want = (y.iter().map(|mu| kappa * mu).sum::<f64>() / 4.0).sqrt();
        assert!(
            (e.noise - want).abs() < 1e-12 * want,
            "{} vs {want}",
            e.noise
        );
        for (a, b) in [(1e10, 0.0), (0.0, 1e10)] {
            assert!(
                matches!(
                    polarisation(a, b, 1e-300, [[0.0; 3]; 3], 0.0, 1.0),
                    Err(FitError::NoPolarisation { .. })
                ),
                "A {a}, B {b}"
            );
        }
    }

    #[test]
    fn exact_data_are_recovered_and_zero_polarisation_stays_finite() {
        let m = model();
        let currents = evenly_spaced_currents(0.1, m.omega_rad_per_a, 4);
        let d = NPointDesign::new(&m, &currents).unwrap();
        let y: Vec<f64> = (0..4)
            .map(|k| d.predict(k, 0.3, 0.1, 1.0).unwrap())
            .collect();
        let fit = d.fit(&y).unwrap();
        assert!(fit.rss < 1e-28);
        let p = d.estimate(&fit, NoiseModel::White(0.01), 0.0).unwrap();
        assert!((p.p_mag - (0.3f64).hypot(0.1)).abs() < 1e-12);
        assert!((p.phase_rad - 0.1f64.atan2(0.3)).abs() < 1e-12);
        // At |P| = 0 the uncertainties stay finite: no NaN output.
        let zero = d
            .estimate(
                &NPointFit {
                    a: 0.0,
                    b: 0.0,
                    ..fit
                },
                NoiseModel::White(0.01),
                0.0,
            )
            .unwrap();
        assert!(zero.p_mag_err.is_finite() && zero.phase_err_rad == core::f64::consts::PI);
    }
}
