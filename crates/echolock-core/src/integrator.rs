//! Integrator with gain, clamped to a range, with anti-windup: the *state* is clamped, so the
//! integrator never winds up beyond its limits and leaves them as soon as the input turns.

use crate::process::Process;

/// Integrator configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Integrator {
    /// Gain per update.
    pub gain: f32,
    /// Lower clamp.
    pub min: f32,
    /// Upper clamp.
    pub max: f32,
}

/// Integrator state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IntegratorState {
    /// Current value, always within `[min, max]`.
    pub value: f32,
    /// True if the last update hit a clamp.
    pub clamped: bool,
}

impl Process<f32, f32, IntegratorState> for Integrator {
    /// `value ← clamp(value + gain · input)`; non-finite input leaves the state unchanged.
    #[inline]
    fn process(&self, state: &mut IntegratorState, input: f32) -> f32 {
        self.add(state, self.gain * input)
    }
}

impl Integrator {
    /// `value ← clamp(value + delta)`; non-finite `delta` leaves the state unchanged.
    #[inline]
    pub fn add(&self, state: &mut IntegratorState, delta: f32) -> f32 {
        if delta.is_finite() {
            let v = state.value + delta;
            state.clamped = v < self.min || v > self.max;
            state.value = v.clamp(self.min, self.max);
        }
        state.value
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamps_and_recovers_immediately() {
        let i = Integrator {
            gain: 1.0,
            min: -1.0,
            max: 1.0,
        };
        let mut s = IntegratorState::default();
        for _ in 0..100 {
            i.process(&mut s, 0.5);
        }
        assert_eq!(s.value, 1.0);
        assert!(s.clamped);
        i.process(&mut s, -0.25);
        assert_eq!(s.value, 0.75);
        i.process(&mut s, f32::NAN);
        assert_eq!(s.value, 0.75);
    }
}
