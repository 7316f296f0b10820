//! `[scan]`: a simulated spin-echo scan — the sample's intermediate scattering function
//! `I(t) = a·exp(−α t) + c`, the spin-echo times and the beam time per point (the scan
//! itself is [`crate::scan`]). Times in ps, rates in ps⁻¹, beam times in s.

use echolock_sim::ConfigError;
use serde::{Deserialize, Serialize};

/// Most points a scan may have.
pub const MAX_POINTS: usize = 10_000;

/// `[scan]`: the simulated sample's ISF and the scan's spin-echo times (used by `echolock
/// simulate --scan` and `echolock compare --scan`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanConfig {
    /// Spin-echo times of the points, in the order measured (ps). Default 16 points from 0 to
    /// 800 ps, denser at short times.
    pub spin_echo_times_ps: Vec<f64>,
    /// a of I(t) = a·exp(−α t) + c. Default 0.6.
    pub amplitude: f64,
    /// α (ps⁻¹). Default 0.01.
    pub rate_per_ps: f64,
    /// c. Default 0.15.
    pub offset: f64,
    /// Beam time per point (s), the same for both methods (the four-point method's
    /// calibration scan comes out of it). Default 120.
    pub point_time_s: f64,
    /// Time after each change of point that neither method uses (s). Default 1.
    pub settle_s: f64,
}

impl Default for ScanConfig {
    fn default() -> Self {
        ScanConfig {
            spin_echo_times_ps: vec![
                0.0, 5.0, 10.0, 20.0, 30.0, 45.0, 60.0, 80.0, 100.0, 130.0, 170.0, 220.0, 300.0,
                400.0, 550.0, 800.0,
            ],
            amplitude: 0.6,
            rate_per_ps: 0.01,
            offset: 0.15,
            point_time_s: 120.0,
            settle_s: 1.0,
        }
    }
}

impl ScanConfig {
    /// I(t) at `t_ps`.
    pub fn isf(&self, t_ps: f64) -> f64 {
        self.amplitude * (-self.rate_per_ps * t_ps).exp() + self.offset
    }

    /// Check every range, naming the key, the value and what is allowed.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let n = self.spin_echo_times_ps.len();
        if !(4..=MAX_POINTS).contains(&n) {
            return Err(ConfigError::new(
                "scan.spin_echo_times_ps",
                format!("{n} points"),
                format!(
                    "4 to {MAX_POINTS} points (the fit has 3 parameters and needs a degree of freedom)"
                ),
            ));
        }
        for (k, &t) in self.spin_echo_times_ps.iter().enumerate() {
            if !(t.is_finite() && (0.0..=1e6).contains(&t)) {
                return Err(ConfigError::new(
                    "scan.spin_echo_times_ps",
                    t,
                    format!("entry {k}: a time in [0, 1e6] ps"),
                ));
            }
        }
        let unit = |key: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(ConfigError::new(
                    &format!("scan.{key}"),
                    v,
                    format!("in [{lo}, {hi}]"),
                ))
            }
        };
        unit("amplitude", self.amplitude, 0.0, 1.0)?;
        unit("offset", self.offset, 0.0, 1.0)?;
        unit("rate_per_ps", self.rate_per_ps, 0.0, 10.0)?;
        if self.amplitude + self.offset > 1.0 {
            return Err(ConfigError::new(
                "scan.offset",
                self.offset,
                format!(
                    "amplitude + offset ≤ 1 (an ISF is at most 1; amplitude = {})",
                    self.amplitude
                ),
            ));
        }
        unit("settle_s", self.settle_s, 0.0, 1e5)?;
        if !(self.point_time_s.is_finite()
            && self.point_time_s > self.settle_s
            && self.point_time_s <= 1e6)
        {
            return Err(ConfigError::new(
                "scan.point_time_s",
                self.point_time_s,
                format!(
                    "more than `settle_s` ({} s) and at most 1e6 s",
                    self.settle_s
                ),
            ));
        }
        let total = self.point_time_s * n as f64;
        if total > 1e7 {
            return Err(ConfigError::new(
                "scan.point_time_s",
                self.point_time_s,
                format!("points × point_time_s ≤ 1e7 s (it is {total:.3e} s for {n} points)"),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A change to the default scan.
    type Change = Box<dyn Fn(&mut ScanConfig)>;

    #[test]
    fn the_default_scan_is_valid_and_its_isf_is_the_formula() {
        let s = ScanConfig::default();
        s.validate().unwrap();
        assert_eq!(s.isf(0.0), 0.75);
        assert!((s.isf(100.0) - (0.6 * (-1.0f64).exp() + 0.15)).abs() < 1e-15);
    }

    #[test]
    fn bad_scans_are_refused_naming_the_key() {
        let cases: Vec<(Change, &str)> = vec![
            (
                Box::new(|s| s.spin_echo_times_ps = vec![0.0, 1.0, 2.0]),
                "spin_echo_times_ps",
            ),
            (Box::new(|s| s.spin_echo_times_ps[3] = f64::NAN), "entry 3"),
            (Box::new(|s| s.spin_echo_times_ps[0] = -1.0), "entry 0"),
            (Box::new(|s| s.amplitude = 1.5), "amplitude"),
            (Box::new(|s| s.offset = f64::INFINITY), "offset"),
            (Box::new(|s| s.offset = 0.5), "amplitude + offset ≤ 1"),
            (Box::new(|s| s.rate_per_ps = -0.1), "rate_per_ps"),
            (Box::new(|s| s.settle_s = -1.0), "settle_s"),
            (Box::new(|s| s.point_time_s = 0.5), "point_time_s"),
            (Box::new(|s| s.point_time_s = 1e6), "1e7 s"),
            (
                Box::new(|s| s.spin_echo_times_ps = vec![1.0; MAX_POINTS + 1]),
                "10000 points",
            ),
        ];
        for (change, expect) in cases {
            let mut s = ScanConfig::default();
            change(&mut s);
            let e = s.validate().unwrap_err().to_string();
            assert!(e.contains(expect), "{e} (expected {expect})");
            assert!(e.contains("[scan]"), "{e}");
        }
    }
}
