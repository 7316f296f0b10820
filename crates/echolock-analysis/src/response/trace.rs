//! A square-wave trace: uniformly sampled coil current and detector signal, checked once.

use super::edges::finite_min_max;
use super::error::ResponseError;

/// Fewest samples a trace may hold.
pub const MIN_SAMPLES: usize = 16;

/// Relative tolerance on the uniformity of the time steps.
pub const UNIFORM_TOLERANCE: f64 = 0.01;

/// Whether every value is finite (`v − v` is 0 for finite values and NaN otherwise; eight
/// lanes, so that it vectorises).
#[allow(clippy::eq_op)] // `v − v` is deliberate: NaN exactly when `v` is not finite.
fn all_finite(x: &[f64]) -> bool {
    let mut acc = [0.0f64; 8];
    let chunks = x.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..8 {
            acc[i] += c[i] - c[i];
        }
    }
    let tail: f64 = rest.iter().map(|v| v - v).sum();
    (acc.iter().sum::<f64>() + tail) == 0.0
}

/// `max |t[i+1] − t[i] − dt|`, or NaN if any time is not finite (one pass, eight lanes, so
/// that it vectorises; `v − v` is 0 for finite values and NaN otherwise).
#[allow(clippy::eq_op)] // `v − v` is deliberate: NaN exactly when `v` is not finite.
fn largest_step_deviation(t: &[f64], dt: f64) -> f64 {
    let mut worst = [0.0f64; 8];
    let mut nan = [0.0f64; 8];
    let (before, after) = (&t[..t.len() - 1], &t[1..]);
    let (b8, a8) = (before.chunks_exact(8), after.chunks_exact(8));
    let (b_rest, a_rest) = (b8.remainder(), a8.remainder());
    for (b, a) in b8.zip(a8) {
        for i in 0..8 {
            let e = (a[i] - b[i] - dt).abs();
            worst[i] = if e > worst[i] { e } else { worst[i] };
            nan[i] += a[i] - a[i];
        }
    }
    let mut w = worst.iter().copied().fold(0.0, f64::max);
    let mut tail = t[0] - t[0];
    for (b, a) in b_rest.iter().zip(a_rest) {
        w = w.max((a - b - dt).abs());
        tail += a - a;
    }
    if nan.iter().sum::<f64>() + tail == 0.0 {
        w
    } else {
        f64::NAN
    }
}

/// A recorded or simulated square-wave measurement: `t_s` (s), the coil current `coil_a` (A)
/// and the detector signal (any unit; G is then in that unit per A), sampled at the same
/// instants, uniformly.
#[derive(Clone, Debug, PartialEq)]
pub struct Trace {
    t_s: Vec<f64>,
    coil_a: Vec<f64>,
    detector: Vec<f64>,
    dt_s: f64,
    coil_range: (f64, f64),
}

impl Trace {
    /// Check and hold the three columns: equal lengths, at least [`MIN_SAMPLES`] samples,
    /// every value finite, time strictly increasing with uniform steps (within 1 % of the
    /// mean step).
    pub fn new(t_s: Vec<f64>, coil_a: Vec<f64>, detector: Vec<f64>) -> Result<Self, ResponseError> {
        if t_s.len() != coil_a.len() || t_s.len() != detector.len() {
            return Err(ResponseError::LengthMismatch {
                t_s: t_s.len(),
                coil_a: coil_a.len(),
                detector: detector.len(),
            });
        }
        let n = t_s.len();
        if n < MIN_SAMPLES {
            return Err(ResponseError::TooShort {
                samples: n,
                needed: MIN_SAMPLES,
            });
        }
        let not_finite = |column, values: &[f64]| {
            let row = values.iter().position(|v| !v.is_finite()).unwrap_or(0);
            ResponseError::NotFinite {
                column,
                row,
                value: values[row],
            }
        };
        let coil_range = finite_min_max(&coil_a).ok_or_else(|| not_finite("coil_a", &coil_a))?;
        if !all_finite(&detector) {
            return Err(not_finite("detector", &detector));
        }
        // Finite, strictly increasing and uniform: one fast pass for the largest deviation
        // from the mean step (NaN if a time is not finite), then, only if it fails, a
        // search for the first offending row.
        let dt = (t_s[n - 1] - t_s[0]) / (n - 1) as f64;
        let tol = UNIFORM_TOLERANCE * dt;
        if dt > 0.0 && largest_step_deviation(&t_s, dt) <= tol {
            return Ok(Trace {
                t_s,
                coil_a,
                detector,
                dt_s: dt,
                coil_range,
            });
        }
        if let Some(row) = t_s.iter().position(|v| !v.is_finite()) {
            return Err(ResponseError::NotFinite {
                column: "t_s",
                row,
                value: t_s[row],
            });
        }
        if let Some(i) = t_s.windows(2).position(|w| !(w[1] > w[0])) {
            return Err(ResponseError::NotIncreasing {
                row: i + 1,
                t_s: t_s[i + 1],
                previous_s: t_s[i],
            });
        }
        if let Some(i) = t_s
            .windows(2)
            .position(|w| !((w[1] - w[0] - dt).abs() <= tol))
        {
            return Err(ResponseError::NonUniform {
                row: i + 1,
                step_s: t_s[i + 1] - t_s[i],
                mean_step_s: dt,
            });
        }
        Ok(Trace {
            t_s,
            coil_a,
            detector,
            dt_s: dt,
            coil_range,
        })
    }

    /// Sampling instants (s).
    pub fn t_s(&self) -> &[f64] {
        &self.t_s
    }

    /// Coil current (A).
    pub fn coil_a(&self) -> &[f64] {
        &self.coil_a
    }

    /// Detector signal.
    pub fn detector(&self) -> &[f64] {
        &self.detector
    }

    /// Smallest and largest coil current (A).
    pub fn coil_range_a(&self) -> (f64, f64) {
        self.coil_range
    }

    /// Mean sample interval `(t_last − t_first)/(n − 1)` (s).
    pub fn sample_interval_s(&self) -> f64 {
        self.dt_s
    }

    /// Samples.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Never true (a trace holds at least [`MIN_SAMPLES`] samples).
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// Duration `n Δt` (s).
    pub fn duration_s(&self) -> f64 {
        self.dt_s * self.t_s.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(n: usize) -> Vec<f64> {
        (0..n).map(|i| i as f64 * 1e-3).collect()
    }

    #[test]
    fn refuses_what_cannot_be_analysed() {
        let ok = Trace::new(ramp(100), vec![0.0; 100], vec![1.0; 100]).unwrap();
        assert!((ok.sample_interval_s() - 1e-3).abs() < 1e-15);
        assert!((ok.duration_s() - 0.1).abs() < 1e-12);

        let e = Trace::new(ramp(100), vec![0.0; 99], vec![1.0; 100]).unwrap_err();
        assert!(matches!(
            e,
            ResponseError::LengthMismatch { coil_a: 99, .. }
        ));
        let e = Trace::new(ramp(5), vec![0.0; 5], vec![1.0; 5]).unwrap_err();
        assert!(matches!(e, ResponseError::TooShort { samples: 5, .. }));

        let mut det = vec![1.0; 100];
        det[42] = f64::NAN;
        let e = Trace::new(ramp(100), vec![0.0; 100], det).unwrap_err();
        assert!(matches!(
            e,
            ResponseError::NotFinite {
                column: "detector",
                row: 42,
                ..
            }
        ));
        assert!(
            e.to_string().contains("`detector` is NaN in data row 43"),
            "{e}"
        );

        let mut t = ramp(100);
        t[50] = t[49];
        let e = Trace::new(t, vec![0.0; 100], vec![1.0; 100]).unwrap_err();
        assert!(
            matches!(e, ResponseError::NotIncreasing { row: 50, .. }),
            "{e}"
        );

        let mut t = ramp(100);
        for v in t.iter_mut().skip(60) {
            *v += 0.5e-3;
        }
        let e = Trace::new(t, vec![0.0; 100], vec![1.0; 100]).unwrap_err();
        assert!(
            matches!(e, ResponseError::NonUniform { row: 60, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("not uniformly sampled"), "{e}");
    }
}
