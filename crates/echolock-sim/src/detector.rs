//! Time of flight plus the detector's two poles, discretised exactly.
//!
//! The polarised intensity `w(t)` leaves the phase coil and reaches the detector a time of
//! flight `τ` later; the detector responds as `1/((s/ω1 + 1)(s/ω2 + 1))` (unit DC gain).
//! The intensity is piecewise constant over each step of length `h` (its value is the
//! step's average). With the delay `τ = (d + m) h` (`d` whole steps, `0 ≤ m < 1`), the
//! delayed input over step `k` is `w[k−d−1]` for the first `m h` and `w[k−d]` for the rest,
//! so the state update
//!
//! `x[k+1] = Φ x[k] + Γ_old w[k−d−1] + Γ_new w[k−d]`
//!
//! is the *exact* sampled solution (a modified z-transform). The poles are taken as the
//! cascade `x1' = ω1 (u − x1)`, `x2' = ω2 (x1 − x2)`, output `x2`; each sub-interval of
//! length `t` is the affine map `x ← M(t) x + b(t) u` with
//! `M = [[e1, 0], [c, e2]]`, `e_j = e^{−ω_j t}`, `c = ω2 t e1 φ((ω2 − ω1) t)`,
//! `φ(z) = (1 − e^{−z})/z` (stable for equal or nearly equal poles), `b = (1 − e1, 1 − c − e2)`.
//! An infinite pole frequency means no pole. When the delay changes (the beam energy drifts)
//! the maps are recomputed.

/// Delay line and two-pole detector.
#[derive(Clone, Debug)]
pub struct DelayedTwoPole {
    w1: f64,
    w2: f64,
    step_s: f64,
    buf: Vec<f64>,
    mask: usize,
    pos: usize,
    delay_steps: f64,
    whole: usize,
    phi: [f64; 3],
    g_old: [f64; 2],
    g_new: [f64; 2],
    x1: f64,
    x2: f64,
}

/// One step of the state update `x ← Φ x + Γ_old w_old + Γ_new w_new`, summed so that each
/// state's dependency chain is one multiply and one add (the input terms do not depend on
/// the state); returns the output `x2`.
#[inline(always)]
fn step(
    phi: &[f64; 3],
    g_old: &[f64; 2],
    g_new: &[f64; 2],
    state: &mut (f64, f64),
    wo: f64,
    wn: f64,
) -> f64 {
    let (x1, x2) = *state;
    let x1_next = phi[0] * x1 + (g_old[0] * wo + g_new[0] * wn);
    let x2_next = phi[2] * x2 + ((phi[1] * x1 + g_old[1] * wo) + g_new[1] * wn);
    *state = (x1_next, x2_next);
    x2_next
}

/// `(1 − e^{−z})/z`, 1 at z = 0.
fn phi1(z: f64) -> f64 {
    if z.abs() < 1e-8 {
        1.0 - 0.5 * z
    } else {
        -(-z).exp_m1() / z
    }
}

/// Affine map of the cascade over an interval `t` with constant input: `(M, b)` with
/// `M = [e1, c, e2]` (lower triangular) and `b = [b1, b2]`.
fn interval_map(w1: f64, w2: f64, t: f64) -> ([f64; 3], [f64; 2]) {
    if t <= 0.0 {
        return ([1.0, 0.0, 1.0], [0.0, 0.0]);
    }
    let e1 = if w1.is_infinite() {
        0.0
    } else {
        (-w1 * t).exp()
    };
    let e2 = if w2.is_infinite() {
        0.0
    } else {
        (-w2 * t).exp()
    };
    let c = if w1.is_infinite() {
        0.0
    } else if w2.is_infinite() {
        e1
    } else {
        w2 * t * e1 * phi1((w2 - w1) * t)
    };
    ([e1, c, e2], [1.0 - e1, 1.0 - c - e2])
}

impl DelayedTwoPole {
    /// Poles `f1_hz`, `f2_hz` (∞: none), step `step_s`, room for delays up to
    /// `max_delay_s`, initial delay `delay_s`, steady state at input `w0`.
    pub fn new(
        f1_hz: f64,
        f2_hz: f64,
        step_s: f64,
        max_delay_s: f64,
        delay_s: f64,
        w0: f64,
    ) -> Self {
        let len = (((max_delay_s.max(delay_s) / step_s).ceil() as usize) + 4).next_power_of_two();
        let mut d = DelayedTwoPole {
            w1: core::f64::consts::TAU * f1_hz,
            w2: core::f64::consts::TAU * f2_hz,
            step_s,
            buf: vec![w0; len],
            mask: len - 1,
            pos: 0,
            delay_steps: -1.0,
            whole: 0,
            phi: [1.0, 0.0, 1.0],
            g_old: [0.0; 2],
            g_new: [0.0; 2],
            x1: w0,
            x2: w0,
        };
        d.set_delay_s(delay_s);
        d
    }

    /// Set the delay (s). Maps are recomputed when it changes by more than 1e-6 of a step.
    pub fn set_delay_s(&mut self, delay_s: f64) {
        let steps = (delay_s / self.step_s).max(0.0);
        if (steps - self.delay_steps).abs() <= 1e-6 {
            return;
        }
        let max = (self.buf.len() - 3) as f64;
        let steps = steps.min(max);
        self.delay_steps = steps;
        let whole = steps.floor();
        let m = steps - whole;
        self.whole = whole as usize;
        let (ma, ba) = interval_map(self.w1, self.w2, m * self.step_s);
        let (mb, bb) = interval_map(self.w1, self.w2, (1.0 - m) * self.step_s);
        // Φ = M_b M_a, Γ_old = M_b b_a, Γ_new = b_b (all lower triangular).
        self.phi = [mb[0] * ma[0], mb[1] * ma[0] + mb[2] * ma[1], mb[2] * ma[2]];
        self.g_old = [mb[0] * ba[0], mb[1] * ba[0] + mb[2] * ba[1]];
        self.g_new = bb;
    }

    /// Current delay in steps.
    pub fn delay_steps(&self) -> f64 {
        self.delay_steps
    }

    /// Push the intensity of the coming step and advance by one step; returns the detector
    /// output at the end of the step.
    #[inline]
    pub fn advance(&mut self, w: f64) -> f64 {
        self.pos = (self.pos + 1) & self.mask;
        self.buf[self.pos] = w;
        let i_new = self.pos.wrapping_sub(self.whole) & self.mask;
        let i_old = i_new.wrapping_sub(1) & self.mask;
        let (wo, wn) = (self.buf[i_old], self.buf[i_new]);
        let mut state = (self.x1, self.x2);
        let y = step(&self.phi, &self.g_old, &self.g_new, &mut state, wo, wn);
        (self.x1, self.x2) = state;
        y
    }

    /// The state in a local working copy for a sample loop (see [`DetectorKernel`]).
    #[inline]
    pub fn kernel(&mut self) -> DetectorKernel<'_> {
        DetectorKernel {
            buf: &mut self.buf[..=self.mask],
            mask: self.mask,
            pos: self.pos,
            whole: self.whole,
            phi: self.phi,
            g_old: self.g_old,
            g_new: self.g_new,
            x1: &mut self.x1,
            x2: &mut self.x2,
            pos_out: &mut self.pos,
        }
    }

    /// Detector output now.
    pub fn output(&self) -> f64 {
        self.x2
    }
}

/// [`DelayedTwoPole::advance`] on a local copy of the state, for sample loops: the copy
/// lives in registers (the delay line's stores cannot alias it), and [`Self::finish`]
/// writes it back. Bit-identical to calling `advance` step by step.
pub struct DetectorKernel<'a> {
    buf: &'a mut [f64],
    mask: usize,
    pos: usize,
    whole: usize,
    phi: [f64; 3],
    g_old: [f64; 2],
    g_new: [f64; 2],
    x1: &'a mut f64,
    x2: &'a mut f64,
    pos_out: &'a mut usize,
}

impl DetectorKernel<'_> {
    /// Start a run of steps: returns the state `(x1, x2)` to carry in locals.
    #[inline(always)]
    pub fn state(&self) -> (f64, f64) {
        (*self.x1, *self.x2)
    }

    /// [`DelayedTwoPole::advance`] with the state `(x1, x2)` passed and returned.
    #[inline(always)]
    pub fn advance(&mut self, state: &mut (f64, f64), w: f64) -> f64 {
        self.pos = (self.pos + 1) & self.mask;
        let m = self.mask;
        self.buf[self.pos & m] = w;
        let i_new = self.pos.wrapping_sub(self.whole) & m;
        let i_old = i_new.wrapping_sub(1) & m;
        let (wo, wn) = (self.buf[i_old], self.buf[i_new]);
        step(&self.phi, &self.g_old, &self.g_new, state, wo, wn)
    }

    /// Write the state back.
    #[inline(always)]
    pub fn finish(self, state: (f64, f64)) {
        *self.x1 = state.0;
        *self.x2 = state.1;
        *self.pos_out = self.pos;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use echolock_physics::ApparatusResponse;

    /// The sampled step response equals the analytic two-pole-plus-delay response to 1e-9.
    #[test]
    fn step_response_is_exact() {
        for &(f1, f2, tau, h) in &[
            (14.61, 84.6, 6.57e-3, 1e-3),
            (14.61, 84.6, 6.328e-3, 2.5e-4),
            (20.0, 20.0, 3.3e-3, 1e-3),
            (5.0, 5.000001, 0.0, 1e-3),
            (7.0, 300.0, 12.0e-3, 1e-4),
        ] {
            let r = ApparatusResponse {
                dc_gain: 1.0,
                f1_hz: f1,
                f2_hz: f2,
                tau_s: tau,
            };
            let mut d = DelayedTwoPole::new(f1, f2, h, 0.02, tau, 0.0);
            let mut worst = 0.0f64;
            for k in 0..((0.5 / h) as usize) {
                let y = d.advance(1.0);
                let t = (k + 1) as f64 * h;
                worst = worst.max((y - r.normalised_step(t)).abs());
            }
            assert!(worst < 1e-9, "f1={f1} f2={f2} tau={tau}: {worst}");
        }
    }

    #[test]
    fn infinite_poles_pass_the_delayed_input() {
        let mut d = DelayedTwoPole::new(f64::INFINITY, f64::INFINITY, 1e-3, 0.01, 2e-3, 0.0);
        let out: Vec<f64> = (0..6).map(|k| d.advance(k as f64 + 1.0)).collect();
        assert_eq!(out, vec![0.0, 0.0, 1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn holds_a_steady_state() {
        let mut d = DelayedTwoPole::new(14.61, 84.6, 1e-3, 0.01, 6.57e-3, 2.5);
        for _ in 0..100 {
            assert!((d.advance(2.5) - 2.5).abs() < 1e-12);
        }
        d.set_delay_s(6.0e-3);
        assert!((d.delay_steps() - 6.0).abs() < 1e-9);
    }
}
