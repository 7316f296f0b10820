//! Sample/hold of the feedback loop (paper, end of "Experimental Results"): while the
//! polarisation is below a threshold the error carries no information about the amplitude,
//! so the integrator is frozen. A small hysteresis (release at 1.25× the threshold) stops
//! chatter when |P| sits at the threshold.

use crate::process::Process;
use crate::settings::{SettingError, in_range};

/// Hold configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleHold {
    threshold: f32,
    release: f32,
}

impl SampleHold {
    /// Hold while |P| < `hold_threshold` (a polarisation, 0 … 1; 0 disables the hold).
    pub fn new(hold_threshold: f32) -> Result<Self, SettingError> {
        in_range(
            "hold_threshold",
            hold_threshold,
            0.0,
            1.0,
            "must be in [0, 1] (a polarisation)",
        )?;
        Ok(SampleHold {
            threshold: hold_threshold,
            release: (hold_threshold * 1.25).min(1.0),
        })
    }
}

impl Process<f32, bool, bool> for SampleHold {
    /// Update the hold flag (the state) from the latest |P|; returns true while holding.
    #[inline]
    fn process(&self, holding: &mut bool, polarisation: f32) -> bool {
        let p = if polarisation.is_finite() {
            polarisation
        } else {
            0.0
        };
        *holding = if *holding {
            p < self.release
        } else {
            p < self.threshold
        };
        *holding
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hysteresis() {
        let h = SampleHold::new(0.1).unwrap();
        let mut holding = false;
        assert!(!h.process(&mut holding, 0.2));
        assert!(h.process(&mut holding, 0.05));
        assert!(h.process(&mut holding, 0.11));
        assert!(!h.process(&mut holding, 0.13));
        assert!(h.process(&mut holding, f32::NAN));
        assert_eq!(SampleHold::new(1.5).unwrap_err().setting, "hold_threshold");
        assert!(SampleHold::new(-0.1).is_err());
    }
}
