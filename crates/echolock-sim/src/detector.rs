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
//!
//! The update is evaluated in modal coordinates (`x1` and `x2 − c x1`, which decay
//! independently; [`Modal`]) when the two poles are far enough apart for that to be as
//! accurate, `|c| ≤ 2` (the default poles, 14.6 and 84.6 Hz at 1 kHz, give c = 1.2), and as
//! the cascade otherwise (equal or close poles, no pole): two independent recurrences run at
//! one multiply and one add per sample, where the cascade's coupling lengthens the chain.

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
    /// The second state: `x2` in the cascade form, `x2 − c x1` in the modal form.
    x2: f64,
    /// The modal form, when the poles are far enough apart ([`Modal`]).
    modal: Option<Modal>,
    /// Scratch for [`Self::run_block`]: the history and the block, in order.
    linear: Vec<f64>,
    /// Scratch for [`Self::run_block`]: the second input term of each step.
    terms: Vec<f64>,
}

/// The input terms `Γ_old w_old + Γ_new w_new` of one step (they do not depend on the
/// state, so a block computes them in one vectorised loop).
#[inline(always)]
fn input_terms(g_old: &[f64; 2], g_new: &[f64; 2], wo: f64, wn: f64) -> (f64, f64) {
    (g_old[0] * wo + g_new[0] * wn, g_old[1] * wo + g_new[1] * wn)
}

/// One step of the state update `x ← Φ x + a` (Φ lower triangular, `a` from
/// [`input_terms`]): each state's dependency chain is one multiply and one add, the
/// coupling `Φ₁₀ x₁ + a₂` off it; returns the output `x2`.
#[inline(always)]
fn step(phi: &[f64; 3], state: &mut (f64, f64), a: (f64, f64)) -> f64 {
    let (x1, x2) = *state;
    let coupled = phi[1] * x1 + a.1;
    let x1_next = phi[0] * x1 + a.0;
    let x2_next = phi[2] * x2 + coupled;
    *state = (x1_next, x2_next);
    x2_next
}

/// The cascade in modal coordinates `(x1, m = x2 − c x1)`, `c = Φ₁₀/(Φ₀₀ − Φ₁₁)`: the two
/// states then decay independently, `m ← Φ₁₁ m + h_old w_old + h_new w_new`, and the output
/// is `m + c x1`. Both recurrences are one multiply and one add, and a compiler that packs
/// the two into one vector (as it does) keeps that chain; the cascade's coupling `Φ₁₀ x1`
/// inside the pair would lengthen it to four operations. Used when `|c| ≤ 2` (the output's
/// rounding then stays within a few ulp); the cascade otherwise (equal or close poles).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Modal {
    c: f64,
    h_old: f64,
    h_new: f64,
}

impl Modal {
    /// The input terms `(a0, b)` of `x1` and `m` for one step.
    #[inline(always)]
    fn input_terms(&self, g_old: &[f64; 2], g_new: &[f64; 2], wo: f64, wn: f64) -> (f64, f64) {
        (
            g_old[0] * wo + g_new[0] * wn,
            self.h_old * wo + self.h_new * wn,
        )
    }
}

/// One step in the modal form: `(a0, b)` are the input terms of `x1` and `m`.
#[inline(always)]
fn step_modal(phi: &[f64; 3], c: f64, state: &mut (f64, f64), a0: f64, b: f64) -> f64 {
    let (x1, m) = *state;
    let x1_next = phi[0] * x1 + a0;
    let m_next = phi[2] * m + b;
    *state = (x1_next, m_next);
    m_next + c * x1_next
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
        let z = (w2 - w1) * t;
        if z.abs() < 1.0 {
            w2 * t * e1 * phi1(z)
        } else {
            // The same, w2 (e1 − e2)/(w2 − w1), in the form that stays finite when one pole
            // is so fast that its exponential underflows (e^{−z} would overflow: 0 · ∞).
            w2 * (e1 - e2) / (w2 - w1)
        }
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
            modal: None,
            linear: Vec::new(),
            terms: Vec::new(),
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
        // The form for the new map, the state carried over through the physical output.
        let x2 = self.output();
        let c = self.phi[1] / (self.phi[0] - self.phi[2]);
        self.modal = (c.abs() <= 2.0).then(|| Modal {
            c,
            h_old: self.g_old[1] - c * self.g_old[0],
            h_new: self.g_new[1] - c * self.g_new[0],
        });
        self.x2 = match self.modal {
            Some(md) => x2 - md.c * self.x1,
            None => x2,
        };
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
        let y = match self.modal {
            Some(md) => {
                let (a0, b) = md.input_terms(&self.g_old, &self.g_new, wo, wn);
                step_modal(&self.phi, md.c, &mut state, a0, b)
            }
            None => step(
                &self.phi,
                &mut state,
                input_terms(&self.g_old, &self.g_new, wo, wn),
            ),
        };
        (self.x1, self.x2) = state;
        y
    }

    /// [`Self::advance`] for each intensity of `w`, `out[k]` = `post(k, output)`: the same
    /// arithmetic, bit for bit, with the delay line read from a linear copy (the history, then
    /// the block), the state in locals, and the input terms of all steps computed first.
    #[inline(always)]
    pub fn run_block(
        &mut self,
        w: &[f64],
        out: &mut [f64],
        mut post: impl FnMut(usize, f64) -> f64,
    ) {
        let n = w.len().min(out.len());
        if n == 0 {
            return;
        }
        let mut linear = core::mem::take(&mut self.linear);
        linear.clear();
        // The `whole + 1` most recent inputs, oldest first: input k of the block is
        // `linear[whole + 1 + k]`; its step reads `w_new` = `linear[k + 1]` and
        // `w_old` = `linear[k]`.
        linear.extend(
            (0..=self.whole)
                .rev()
                .map(|j| self.buf[self.pos.wrapping_sub(j) & self.mask]),
        );
        linear.extend_from_slice(&w[..n]);
        let (phi, g_old, g_new) = (self.phi, self.g_old, self.g_new);
        let mut terms = core::mem::take(&mut self.terms);
        terms.resize(n, 0.0);
        let out = &mut out[..n];
        let mut state = (self.x1, self.x2);
        match self.modal {
            Some(md) => {
                for ((o, t), pair) in out.iter_mut().zip(terms.iter_mut()).zip(linear.windows(2)) {
                    (*o, *t) = md.input_terms(&g_old, &g_new, pair[0], pair[1]);
                }
                for (k, (o, &b)) in out.iter_mut().zip(&terms).enumerate() {
                    let y = step_modal(&phi, md.c, &mut state, *o, b);
                    *o = post(k, y);
                }
            }
            None => {
                for ((o, t), pair) in out.iter_mut().zip(terms.iter_mut()).zip(linear.windows(2)) {
                    (*o, *t) = input_terms(&g_old, &g_new, pair[0], pair[1]);
                }
                for (k, (o, &t)) in out.iter_mut().zip(&terms).enumerate() {
                    let y = step(&phi, &mut state, (*o, t));
                    *o = post(k, y);
                }
            }
        }
        (self.x1, self.x2) = state;
        self.terms = terms;
        // Into the ring (only its newest `len` inputs can still be read), in at most two
        // contiguous pieces: input k goes to position `pos + 1 + k` (mod len).
        let len = self.mask + 1;
        let keep = n.min(len);
        let first = (self.pos + 1 + (n - keep)) & self.mask;
        let src = &w[n - keep..n];
        let head = keep.min(len - first);
        self.buf[first..first + head].copy_from_slice(&src[..head]);
        self.buf[..keep - head].copy_from_slice(&src[head..]);
        self.pos = (self.pos + n) & self.mask;
        self.linear = linear;
    }

    /// Detector output now.
    pub fn output(&self) -> f64 {
        match self.modal {
            Some(md) => self.x2 + md.c * self.x1,
            None => self.x2,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use echolock_physics::ApparatusResponse;

    /// Issue 18: a pole far above the sample rate (`[detector] f1_hz` = 2e5 Hz and up made
    /// every sample NaN: e^{−w1 t} underflowed while e^{(w1 − w2) t} overflowed) is the
    /// one-pole response of the other, finite for any pole.
    #[test]
    fn very_fast_poles_stay_finite() {
        let h = 1e-3;
        let mut one = DelayedTwoPole::new(f64::INFINITY, 84.6, h, 0.01, 6e-3, 0.0);
        for f1 in [2e5, 1e7, 1e12, 1e300] {
            for (a, b) in [(f1, 84.6), (84.6, f1), (f1, f1 * 1.5)] {
                let mut d = DelayedTwoPole::new(a, b, h, 0.01, 6e-3, 0.0);
                let mut r = DelayedTwoPole::new(f64::INFINITY, a.min(b), h, 0.01, 6e-3, 0.0);
                for k in 0..200 {
                    let w = if k % 50 < 25 { 1.0 } else { 0.2 };
                    let (y, yr) = (d.advance(w), r.advance(w));
                    assert!(y.is_finite(), "f = ({a}, {b}): sample {k} = {y}");
                    if a.max(b) >= 1e7 {
                        assert!((y - yr).abs() < 1e-3, "f = ({a}, {b}): {y} vs {yr}");
                    }
                }
            }
        }
        assert!(one.advance(1.0).is_finite());
    }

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

    /// Poles far apart run in modal coordinates, equal or close ones (and none) as the
    /// cascade; both forms are checked against the analytic step response above.
    #[test]
    fn the_form_follows_the_poles() {
        let form = |f1: f64, f2: f64| DelayedTwoPole::new(f1, f2, 1e-3, 0.02, 6.57e-3, 0.0).modal;
        let md = form(14.61, 84.6).expect("modal for the default poles");
        assert!((md.c - 1.2).abs() < 0.1, "{md:?}");
        assert!(form(7.0, 300.0).is_some());
        assert!(form(20.0, 20.0).is_none());
        assert!(form(5.0, 5.000001).is_none());
        assert!(form(f64::INFINITY, f64::INFINITY).is_none());
    }

    /// A change of delay re-expresses the state for the new map: the output is continuous
    /// (to rounding), in either form.
    #[test]
    fn a_change_of_delay_keeps_the_output() {
        for (f1, f2) in [(14.61, 84.6), (20.0, 20.0)] {
            let mut d = DelayedTwoPole::new(f1, f2, 1e-3, 0.02, 6.57e-3, 0.0);
            for k in 0..40 {
                d.advance(1.0 + (k as f64 * 0.37).sin());
            }
            let before = d.output();
            d.set_delay_s(7.9e-3);
            assert!((d.output() - before).abs() < 1e-15, "{f1} {f2}");
        }
    }

    /// The block interface gives what stepping gives, bit for bit, in both forms, for
    /// blocks of any length (also longer than the delay line) mixed with single steps.
    #[test]
    fn blocks_are_bit_identical_to_steps() {
        for (f1, f2) in [(14.61, 84.6), (20.0, 20.0), (f64::INFINITY, 84.6)] {
            let mut a = DelayedTwoPole::new(f1, f2, 1e-3, 0.02, 6.57e-3, 0.3);
            let mut b = a.clone();
            let input: Vec<f64> = (0..3000).map(|k| 1.0 + (k as f64 * 0.013).sin()).collect();
            let stepped: Vec<f64> = input.iter().map(|&w| a.advance(w)).collect();
            let mut blocked = vec![0.0; input.len()];
            let mut start = 0;
            for len in [1usize, 7, 64, 1, 300, 2, 129].iter().cycle() {
                if start >= input.len() {
                    break;
                }
                let end = (start + len).min(input.len());
                if *len == 1 {
                    blocked[start] = b.advance(input[start]);
                } else {
                    b.run_block(&input[start..end], &mut blocked[start..end], |_, y| y);
                }
                start = end;
            }
            for (k, (x, y)) in stepped.iter().zip(&blocked).enumerate() {
                assert_eq!(x.to_bits(), y.to_bits(), "poles {f1}, {f2}: sample {k}");
            }
        }
    }
}
