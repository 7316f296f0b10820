//! The spin-rotator's work once per period, in its steps: the period's averages, the
//! read-out (polarimeter, the amplitude fit's correction, the projection of |P|), the
//! error, the hold, the lock detector, the gain schedule and the amplitude update, and the
//! time-of-flight following.

use super::config::SpinRotatorConfig;
use super::state::SpinRotatorState;
use crate::amplitude_fit::{AmplitudeFit, MAX_CORRECTED};
use crate::complex::Cf32;
use crate::lockin::LockinAveraging;
use crate::polarimeter::Polarisation;
use crate::process::Process;
use crate::trig::sin_cos_turns;

/// The averages of one period: DC level and the 1f–4f lock-in outputs.
struct PeriodAverages {
    c: f32,
    x1: Cf32,
    x2: Cf32,
    x3: Cf32,
    x4: Cf32,
}

impl SpinRotatorConfig {
    /// Once per period: read-outs, error, loop update. `dc_mean` is the boxcar's mean DC
    /// deviation of the period (the low-pass mode keeps its own sums).
    pub(super) fn end_period(&self, st: &mut SpinRotatorState, dc_mean: Option<f32>) {
        let Some(p) = self.period_averages(st, dc_mean) else {
            return;
        };
        let pol = self.readout(st, &p);
        let e = self.error(st, &pol, &p);
        if self.held(st, pol.magnitude) || self.faded(st, pol.magnitude) {
            return;
        }
        self.detect_lock(st, e);
        self.update_amplitude(st, e);
        if st.readout.locked {
            self.follow_time_of_flight(st);
        }
    }

    /// The period's averages, if every sample of it was valid; counts the period and
    /// moves the DC estimate to the period's mean.
    fn period_averages(
        &self,
        st: &mut SpinRotatorState,
        dc_mean: Option<f32>,
    ) -> Option<PeriodAverages> {
        let n = self.inv_n;
        let p = match self.averaging {
            LockinAveraging::Period(_) => PeriodAverages {
                c: st.dc_estimate + dc_mean.unwrap_or(f32::NAN),
                x1: st.lockin1.output,
                x2: st.lockin2.output,
                x3: st.lockin3.output,
                x4: st.lockin4.output,
            },
            LockinAveraging::Lowpass(_) => {
                let l = &st.lp_sums;
                let z = |k: usize| Cf32::new(l[k] * n, l[k + 1] * n);
                let p = PeriodAverages {
                    c: st.dc_estimate + l[0] * n,
                    x1: z(1),
                    x2: z(3),
                    x3: z(5),
                    x4: z(7),
                };
                st.lp_sums = [0.0; 9];
                p
            }
        };
        let r = &mut st.readout;
        r.periods = r.periods.wrapping_add(1);
        r.offset = p.c;
        let valid = !st.period_invalid && p.c.is_finite() && p.x1.is_finite() && p.x2.is_finite();
        st.period_invalid = false;
        r.valid = valid;
        if !valid {
            return None;
        }
        // In low-pass mode the DC low-pass holds the deviation from the DC estimate, which
        // moves; keep the low-pass C lane consistent when the estimate changes.
        if let LockinAveraging::Lowpass(_) = self.averaging {
            st.dc_lowpass.y -= p.c - st.dc_estimate;
        }
        st.dc_estimate = p.c;
        Some(p)
    }

    /// |P|, δ and `A1 + iA2` of the period, corrected for the response, the envelope and
    /// (while locked) the amplitude error the 2f–4f fit estimates.
    fn readout(&self, st: &mut SpinRotatorState, p: &PeriodAverages) -> Polarisation {
        let mut pol = self.polarimeter.process(&mut st.polarimeter, (p.c, p.x1));
        let locked = st.readout.locked;
        // A running mean of the 1f value over ~16 periods once locked (the period's own value
        // before that): the direction |P| is projected on, and the reference of the
        // amplitude correction.
        if locked {
            st.w_smooth_n = st.w_smooth_n.saturating_add(1);
            let k = 1.0 / (st.w_smooth_n.min(16) as f32);
            st.w_smooth = st.w_smooth + (pol.a - st.w_smooth).scale(k);
        } else {
            st.w_smooth = pol.a;
            st.w_smooth_n = 0;
        }
        st.readout.amplitude_corrected = false;
        if let Some(fit) = &self.amplitude_fit {
            // The harmonics in the same convention as the 1f value: Z_n = X_n + iY_n divided
            // by conj(h(n f)). The sensitivities, the envelope template and the correction
            // terms use the running mean: with the period's own noisy value, the products of
            // its noise with the harmonics' (correlated under Poisson statistics) would bias
            // x̂ and the correction.
            let hc = &st.harmonic_correction;
            let z = [p.x2 * hc[0], p.x3 * hc[1], p.x4 * hc[2]];
            if let Some(x) = fit.process(&mut (), (st.w_smooth, z)) {
                st.readout.amplitude_error_fit = x;
                if locked && x.abs() < MAX_CORRECTED {
                    let (a, c_prime) =
                        AmplitudeFit::correct_with(pol.a, pol.c_prime, st.w_smooth, x);
                    pol = Polarisation {
                        magnitude: pol.magnitude,
                        phase_rad: a.arg(),
                        a,
                        c_prime,
                    };
                    st.readout.amplitude_corrected = true;
                }
            }
        }
        // |P| once locked: the projection of the 1f value on the running mean's direction.
        // The magnitude of a noisy vector is biased by σ²/(2|A|) (Rice), +4e-5 in |P| per
        // period at the default count rate, which averaging over periods does not remove;
        // the projection is linear in the noise and has no such bias.
        let w = st.w_smooth;
        let wn = w.norm();
        pol.magnitude = if !(pol.c_prime > 0.0) {
            0.0
        } else if locked && wn > 0.0 {
            (pol.a.re * w.re + pol.a.im * w.im) / (wn * pol.c_prime)
        } else {
            pol.a.norm() / pol.c_prime
        };
        let r = &mut st.readout;
        r.polarisation = pol.magnitude;
        r.phase_rad = pol.phase_rad;
        r.a = pol.a;
        pol
    }

    /// The error detector's output for the period, clamped to ±0.8 (0 if not finite).
    fn error(&self, st: &mut SpinRotatorState, pol: &Polarisation, p: &PeriodAverages) -> f32 {
        let e = self.detector.process(
            &mut st.detector,
            (pol.c_prime, p.x1, p.x2, cos_2delta(pol.a)),
        );
        let e = if e.is_finite() {
            e.clamp(-0.8, 0.8)
        } else {
            0.0
        };
        st.readout.error = e;
        e
    }

    /// Whether the loop is frozen this period by the hold. The hold only applies once the
    /// loop has locked: while acquiring, a small |P| reading may just mean a wrong amplitude
    /// (at a ≪ a0 the spin hardly turns and the 1f component is weak), and freezing then
    /// would never let the loop find the signal.
    fn held(&self, st: &mut SpinRotatorState, polarisation: f32) -> bool {
        if st.ever_locked && self.hold.process(&mut st.readout.holding, polarisation) {
            st.lock_count = 0;
            return true;
        }
        false
    }

    /// Whether the period is skipped because, once locked, its |P| has fallen to less than
    /// half of its running mean: its error is then dominated by noise (the error is
    /// normalised by |c1|²), and a large step would follow (it happens as the polarisation
    /// fades into a hold). Updates the running mean otherwise.
    fn faded(&self, st: &mut SpinRotatorState, polarisation: f32) -> bool {
        if st.readout.locked {
            if polarisation < 0.5 * st.polarisation_mean {
                return true;
            }
            st.polarisation_mean += 0.1 * (polarisation - st.polarisation_mean);
        } else {
            st.polarisation_mean = polarisation;
        }
        false
    }

    /// Lock after `lock_periods` periods in a row within the tolerance; unlock after four
    /// in a row beyond four times the tolerance.
    fn detect_lock(&self, st: &mut SpinRotatorState, e: f32) {
        if e.abs() < self.lock_tolerance {
            st.lock_count = st.lock_count.saturating_add(1);
        } else {
            st.lock_count = 0;
        }
        let r = &mut st.readout;
        if r.locked {
            if e.abs() > 4.0 * self.lock_tolerance {
                st.unlock_count += 1;
                if st.unlock_count >= 4 {
                    r.locked = false;
                    st.rate = 0.0;
                    st.lock_count = 0;
                }
            } else {
                st.unlock_count = 0;
            }
        } else if st.lock_count >= self.lock_periods {
            r.locked = true;
            st.ever_locked = true;
            st.unlock_count = 0;
            st.periods_since_lock = 0;
        }
    }

    /// The gains `(g, g_i)` of this period: the acquisition gain until lock, then
    /// `1/(m + 1/g_acq)` down to the tracking gain, which brings the rate term `g²/2`.
    fn gain_schedule(&self, st: &mut SpinRotatorState) -> (f32, f32) {
        if st.readout.locked {
            st.periods_since_lock = st.periods_since_lock.saturating_add(1);
            let m = st.periods_since_lock as f32;
            let g = 1.0 / (m + 1.0 / self.gain_acquisition);
            if g > self.gain_tracking {
                (g, 0.0)
            } else {
                let g = self.gain_tracking;
                (g, 0.5 * g * g)
            }
        } else {
            (self.gain_acquisition, 0.0)
        }
    }

    /// A step of `g` along `ln a` towards the period's estimate `a/(1 − e)` of a0 (exact,
    /// Newton, for `g = 1` with the linearised detector; `a(1 + g e)` to first order), plus
    /// the rate term, within the amplitude limits (anti-windup). Once locked, a single
    /// period moves the amplitude by at most `g · 4 ×` the lock tolerance.
    fn update_amplitude(&self, st: &mut SpinRotatorState, e: f32) {
        let e = if st.readout.locked {
            e.clamp(-4.0 * self.lock_tolerance, 4.0 * self.lock_tolerance)
        } else {
            e
        };
        let (g, gi) = self.gain_schedule(st);
        st.rate = (st.rate + gi * e).clamp(-0.05, 0.05);
        let step = libm::expf(-g * libm::logf(1.0 - e));
        let a = st.amplitude_a * step * (1.0 + st.rate);
        if a.is_finite() {
            if a <= self.min_amplitude_a || a >= self.max_amplitude_a {
                st.rate = 0.0;
            }
            st.amplitude_a = a.clamp(self.min_amplitude_a, self.max_amplitude_a);
        }
    }

    /// Rescale the flight part of the response delay to the locked amplitude (∝ beam speed)
    /// when it has moved by more than 0.1 % since the last update.
    pub(super) fn follow_time_of_flight(&self, st: &mut SpinRotatorState) {
        let reference = self.reference_amplitude_a;
        let Some(model) = self.response else {
            return;
        };
        if !(reference > 0.0) || (st.amplitude_a / st.response_amplitude_a - 1.0).abs() < 1e-3 {
            return;
        }
        st.response_amplitude_a = st.amplitude_a;
        let fixed = self.fixed_delay_s;
        // The sampled responses at the configured delay, turned by the change of delay: a
        // few polynomial sines, cheap enough for the sample interrupt of a microcontroller
        // without FPU (exact for the continuous response; for the sampled one the change of
        // the aliased terms with the delay is of second order and below 1e-6 here).
        let tau = fixed + (model.tau_s - fixed) * reference / st.amplitude_a;
        let dtau = tau - model.tau_s;
        let f = self.frequency_hz;
        let h: [Cf32; 4] = core::array::from_fn(|k| {
            let (sn, cs) = sin_cos_turns(-(k as f32 + 1.0) * f * dtau);
            self.sampled_response[k] * Cf32::new(cs, sn)
        });
        st.detector.lag_compensation = h[0] / h[1];
        st.harmonic_correction = [
            Cf32::ONE / h[1].conj(),
            Cf32::ONE / h[2].conj(),
            Cf32::ONE / h[3].conj(),
        ];
        if self.corrects_readout {
            st.polarimeter.response_correction = Cf32::ONE / h[0].conj();
        }
    }
}

/// `cos 2δ = (re² − im²)/|a|²` without trigonometry.
#[inline]
fn cos_2delta(a: Cf32) -> f32 {
    let n = a.norm_sqr();
    if n > 0.0 {
        (a.re * a.re - a.im * a.im) / n
    } else {
        0.0
    }
}
