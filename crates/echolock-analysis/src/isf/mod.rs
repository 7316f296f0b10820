//! The intermediate scattering function (ISF): polarisation against spin-echo time at one
//! momentum transfer, its decay rate, the jump model across momentum transfers and the
//! Arrhenius law across temperatures (issue 15).
//!
//! Conventions, for every item here:
//!
//! * spin-echo time t in **ps**, decay rates α in **ps⁻¹**, momentum transfer ΔK in
//!   **Å⁻¹** (signed as the facility stores it; the models use |ΔK|), jump lengths in **Å**,
//!   azimuths in **degrees**, temperatures in **K**, energies in **meV**, the diffusion
//!   constant in **m²/s**;
//! * P is the modulus |P| of the loop-averaged complex polarisation (no unit);
//! * every uncertainty called `err` or `half_width` is the **half-width of the 68 %
//!   confidence interval**, `t_{0.84}(ν) × standard error`, Student's t with ν = n − p_free
//!   degrees of freedom and the standard error from the Jacobian at the optimum, scaled by
//!   the residual variance (MATLAB's `confint(fit, 0.68)`); a parameter that ends on a bound
//!   has none and counts as fixed for ν. The Arrhenius step is the exception: it takes the
//!   rates' half-widths as known standard errors (module [`arrhenius`]).
//!
//! Modules: [`model`] (the ISF forms), [`fit`] (one scan), [`bounded`] (the bounded
//! least-squares solver), [`student_t`] (quantiles), [`jump`] (Chudley–Elliott), [`arrhenius`],
//! [`data`] (a scan and its point selection), [`series`] (a series of scans: grouping by
//! temperature, the jump fit per group, the Arrhenius step).

pub mod arrhenius;
pub mod bounded;
pub mod data;
pub mod fit;
pub mod jump;
pub mod model;
pub mod series;
pub mod student_t;

pub use arrhenius::{ArrheniusFit, ArrheniusPoint, fit_arrhenius};
pub use data::{IsfData, IsfSource, PointSelection};
pub use fit::{IsfError, IsfFit, IsfFitOptions, SettingKind, Weighting, fit_isf};
pub use jump::{ChudleyElliottFit, JumpGeometry, Lattice, RatePoint, fit_chudley_elliott};
pub use model::IsfModel;
pub use series::{ScanFit, SeriesOptions, SeriesResults, analyse_series, fit_scan};
