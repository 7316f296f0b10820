//! The spin-rotator's estimator of the perfect amplitude once acquired: a Kalman filter of
//! `θ = ln a0` with a random-walk model, and a two-sided CUSUM test of its innovations that
//! says when the model no longer holds (a beam-energy step).
//!
//! Each period gives a measurement `z = ln a − x̂` of `θ` (`a` the period's amplitude, `x̂`
//! its amplitude error, [`crate::amplitude_estimate`]) of variance `R`. With the prior
//! `(θ̂⁻, P⁻)`:
//!
//! ```text
//! ν = z − θ̂⁻,  S = P⁻ + R,  K = P⁻/S,  θ̂ = θ̂⁻ + K ν,  P = (1 − K) P⁻ = P⁻R/S,  then P⁻ ← P + q
//! ```
//!
//! so the gain follows the information: `K ≈ 1` for the first precise measurements, then
//! the average of all of them, down to the steady state `K ≈ √(q/R)` where the process noise
//! `q` (the beam energy's wander) balances the measurements; as `R → ∞` (|P| → 0) the
//! estimate is frozen, without any threshold. Every step is linear in the measurement, so
//! the estimate is unbiased whatever the noise.
//!
//! The normalised innovations `u = ν/√S` are N(0, 1) while the model holds. A two-sided
//! CUSUM, `g± ← max(0, g± ± u − κ)` with `κ = 0.5`, raises an alarm at `g± > h = 10`: a
//! false alarm about once in 7·10⁴ periods (Siegmund's approximation of the average run
//! length, `(e^{2κ(h+1.166)} − 2κ(h+1.166) − 1)/(2κ²)` for each side: four hours at 5 Hz),
//! while a shift of `μ` standard deviations is found after about `(h + 1.17)/(μ − κ)`
//! periods (one or two for a 10 % step at the default count rate).

use crate::process::Process;

/// CUSUM reference value κ (standard deviations).
pub const CUSUM_DRIFT: f32 = 0.5;
/// CUSUM decision limit h.
pub const CUSUM_LIMIT: f32 = 10.0;

/// Tracker configuration: the process noise per period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AmplitudeTracker {
    /// Variance `q` added to `θ` per period.
    pub process_noise: f32,
}

/// Tracker state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AmplitudeTrackerState {
    /// `θ̂ = ln a0` (ln A).
    pub log_amplitude: f32,
    /// `P⁻`, the variance of `θ̂` as a prediction for the next period.
    pub variance: f32,
    /// CUSUM sums `(g+, g−)`.
    pub cusum: (f32, f32),
}

/// The outcome of one measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrackerOutcome {
    /// The estimate took the measurement; `normalised_innovation` is `u = ν/√S`.
    Updated {
        /// `u`.
        normalised_innovation: f32,
    },
    /// The CUSUM found the innovations inconsistent with the model; the state is unchanged.
    Inconsistent,
}

impl AmplitudeTrackerState {
    /// Start from `log_amplitude` with variance `variance`.
    pub fn start(log_amplitude: f32, variance: f32) -> Self {
        AmplitudeTrackerState {
            log_amplitude,
            variance,
            cusum: (0.0, 0.0),
        }
    }

    /// A period without a measurement: the prediction only.
    #[inline]
    pub fn predict(&mut self, tracker: &AmplitudeTracker) {
        self.variance += tracker.process_noise;
    }
}

impl Process<(f32, f32), TrackerOutcome, AmplitudeTrackerState> for AmplitudeTracker {
    /// One measurement `z` of `θ` with variance `r` (> 0; an infinite `r` is no
    /// information: the prediction only).
    #[inline]
    fn process(&self, st: &mut AmplitudeTrackerState, (z, r): (f32, f32)) -> TrackerOutcome {
        let p = st.variance;
        if !(r.is_finite() && r > 0.0 && z.is_finite()) {
            st.predict(self);
            return TrackerOutcome::Updated {
                normalised_innovation: 0.0,
            };
        }
        let nu = z - st.log_amplitude;
        let s = p + r;
        let u = nu / libm::sqrtf(s);
        let gp = (st.cusum.0 + u - CUSUM_DRIFT).max(0.0);
        let gm = (st.cusum.1 - u - CUSUM_DRIFT).max(0.0);
        if gp > CUSUM_LIMIT || gm > CUSUM_LIMIT {
            return TrackerOutcome::Inconsistent;
        }
        st.cusum = (gp, gm);
        let k = p / s;
        st.log_amplitude += k * nu;
        // (1 − K) P⁻ written as P⁻R/S: no cancellation when P⁻ ≫ R.
        st.variance = p * r / s + self.process_noise;
        TrackerOutcome::Updated {
            normalised_innovation: u,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(state: &mut u64) -> f32 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let a = ((*state >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let b = ((*state >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        ((-2.0 * a.ln()).sqrt() * (core::f64::consts::TAU * b).cos()) as f32
    }

    /// Without process noise the filter is the running mean of the measurements, whatever
    /// the prior's weight; with it, the steady-state gain is √(q/R).
    #[test]
    fn averages_and_reaches_its_steady_state() {
        let t = AmplitudeTracker { process_noise: 0.0 };
        let mut st = AmplitudeTrackerState::start(0.0, 1e6);
        let zs = [0.3f32, -0.1, 0.2, 0.05, 0.15];
        for &z in &zs {
            t.process(&mut st, (z, 0.1));
        }
        let mean = zs.iter().sum::<f32>() / zs.len() as f32;
        assert!((st.log_amplitude - mean).abs() < 1e-5, "{st:?}");
        assert!((st.variance - 0.1 / 5.0).abs() < 1e-5);

        let q = 1e-6f32;
        let r = 1e-4f32;
        let t = AmplitudeTracker { process_noise: q };
        let mut st = AmplitudeTrackerState::start(0.0, 1e-2);
        for _ in 0..5000 {
            t.process(&mut st, (0.0, r));
        }
        // P⁻ = P + q and P = P⁻R/(P⁻+R) at the fixed point: P⁻² − qP⁻ − qR = 0.
        let p_ss = 0.5 * (q + libm::sqrtf(q * q + 4.0 * q * r));
        assert!((st.variance / p_ss - 1.0).abs() < 1e-3, "{}", st.variance);
    }

    /// A step of 11 standard deviations is caught in one period; 5000 periods of
    /// consistent noise give no alarm (fixed seed; the chance of one is about 7 %).
    #[test]
    fn finds_steps_and_tolerates_noise() {
        let t = AmplitudeTracker {
            process_noise: 1e-8,
        };
        let r = 1e-4f32;
        let mut st = AmplitudeTrackerState::start(0.0, 1e-6);
        let mut seed = 42u64;
        for _ in 0..5000 {
            let z = 0.01 * lcg(&mut seed);
            assert!(matches!(
                t.process(&mut st, (z, r)),
                TrackerOutcome::Updated { .. }
            ));
        }
        let before = st;
        assert_eq!(
            t.process(&mut st, (0.115, r)),
            TrackerOutcome::Inconsistent,
            "{st:?}"
        );
        assert_eq!(st, before);
        // No information: the prediction only.
        let mut s2 = st;
        t.process(&mut s2, (0.5, f32::INFINITY));
        assert_eq!(s2.log_amplitude, st.log_amplitude);
        assert!(s2.variance > st.variance);
    }
}
