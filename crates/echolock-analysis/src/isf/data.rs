//! One measured ISF: P against spin-echo time at one ΔK, from whatever file it came, and
//! which of its points a fit uses.

/// Where the scan came from (it sets the default point selection).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IsfSource {
    /// Reduced here from the raw four-point readings: the first point (t = 0) is left out
    /// by default, as in the published analysis.
    Raw,
    /// A processed ISF file: the points above its own cutoff are fitted by default.
    Processed,
}

/// P(t) at one momentum transfer.
#[derive(Clone, Debug, PartialEq)]
pub struct IsfData {
    /// A name for messages and results (the file).
    pub name: String,
    /// Where it came from.
    pub source: IsfSource,
    /// ΔK (Å⁻¹), signed as stored.
    pub dk_per_angstrom: f64,
    /// Sample temperature (K), if the file stores one.
    pub temperature_k: Option<f64>,
    /// Spin-echo times (ps).
    pub times_ps: Vec<f64>,
    /// Polarisation |P| per point.
    pub polarisation: Vec<f64>,
    /// Standard uncertainty of |P| from the counting noise (raw files), per point: what
    /// `--weights sigma` uses.
    pub sigma_counts: Option<Vec<f64>>,
    /// Standard uncertainty of |P| from the loop-to-loop scatter (n_loops − 1 degrees of
    /// freedom), per point, with two or more loops.
    pub sigma_scatter: Option<Vec<f64>>,
    /// Points at or below this time (ps) are not fitted (processed files' `cutoff`).
    pub cutoff_ps: Option<f64>,
}

/// Which points to fit.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PointSelection {
    /// Leave out the first N points (default: 1 for raw scans, 0 for processed ones).
    pub skip_points: Option<usize>,
    /// Fit only points with t ≥ this (ps), in addition to the cutoff.
    pub t_min_ps: Option<f64>,
    /// Ignore a processed file's own cutoff.
    pub ignore_cutoff: bool,
}

impl IsfData {
    /// Indices of the points to fit, in order.
    pub fn selected(&self, selection: &PointSelection) -> Vec<usize> {
        let skip = selection.skip_points.unwrap_or(match self.source {
            IsfSource::Raw => 1,
            IsfSource::Processed => 0,
        });
        let cutoff = if selection.ignore_cutoff {
            None
        } else {
            self.cutoff_ps
        };
        (0..self.times_ps.len())
            .skip(skip)
            .filter(|&i| {
                let t = self.times_ps[i];
                // NaN times are kept so that the fit names them.
                !(cutoff.is_some_and(|c| t <= c) || selection.t_min_ps.is_some_and(|m| t < m))
            })
            .collect()
    }
}
