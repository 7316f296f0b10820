//! The apparatus response `h(f) = e^{−2πifτ} / ((1 + if/f1)(1 + if/f2))` normalised to unit DC
//! gain (paper eq. `transferfunction` divided by G), used to correct the 1f read-out and to
//! compensate the 1f → 2f lag in the phase-referenced error detector.
//!
//! # What the controller sees: the sampled response
//!
//! The controller does not see `h(f)` itself. It commands a staircase (one level per sample
//! interval, the ramp's value at the middle of the interval), the detector filters the
//! resulting intensity staircase, and the controller reads the detector at the end of each
//! interval and pairs it with the reference phase of that instant. For a slow detector this
//! is `h(f)` (times `sinc(πf/fs)`); for a detector whose bandwidth approaches the sample rate
//! the staircase's images alias back and the response differs by up to half a sample of
//! delay (an instantaneous detector reads the interval just ended: `e^{−iπf/fs}`, 16 mrad at
//! 5 Hz and 1 kHz). [`ResponseModel::eval_sampled`] is the exact response of that chain: the
//! ZOH ("step-invariant") discretisation of the delayed two-pole system, evaluated on the
//! unit circle, with the half-sample offset of the mid-interval levels.

use crate::complex::Cf32;
use crate::settings::{SettingError, positive};

crate::choice! {
    /// Whether the controller compensates the apparatus response (setting `response`).
    pub enum ResponseSource {
        /// With the response the settings give (`response_tau_s`, `response_f1_hz`,
        /// `response_f2_hz`; the simulator gives the instrument's own, or a measured one).
        Configured = "configured",
        /// No response model: no lag compensation, no read-out correction.
        None = "none",
    }
}

/// Delay and poles of the apparatus (the DC gain does not matter to the controller).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResponseModel {
    /// Pure delay τ (s), ≥ 0.
    pub tau_s: f32,
    /// First pole (Hz), > 0.
    pub f1_hz: f32,
    /// Second pole (Hz), > 0.
    pub f2_hz: f32,
}

impl ResponseModel {
    /// No delay and no poles: `h(f) = 1`.
    pub const IDENTITY: ResponseModel = ResponseModel {
        tau_s: 0.0,
        f1_hz: f32::INFINITY,
        f2_hz: f32::INFINITY,
    };

    /// Check the parameters.
    pub fn validate(&self) -> Result<(), SettingError> {
        if !(self.tau_s.is_finite() && self.tau_s >= 0.0) {
            return Err(SettingError::new(
                "response_tau_s",
                self.tau_s,
                "must be ≥ 0 (s)",
            ));
        }
        if self.f1_hz != f32::INFINITY {
            positive("response_f1_hz", self.f1_hz, "must be > 0 (Hz)")?;
        }
        if self.f2_hz != f32::INFINITY {
            positive("response_f2_hz", self.f2_hz, "must be > 0 (Hz)")?;
        }
        Ok(())
    }

    /// `h(f)` (computed in f64, rounded once).
    pub fn eval(&self, f_hz: f32) -> Cf32 {
        let f = f_hz as f64;
        let w = -core::f64::consts::TAU * f * self.tau_s as f64;
        let (dre, dim) = (libm::cos(w), libm::sin(w));
        let b1 = f / self.f1_hz as f64;
        let b2 = f / self.f2_hz as f64;
        // (1 + i b1)(1 + i b2) = (1 − b1 b2) + i (b1 + b2)
        let (pre, pim) = (1.0 - b1 * b2, b1 + b2);
        let d = pre * pre + pim * pim;
        let re = (dre * pre + dim * pim) / d;
        let im = (dim * pre - dre * pim) / d;
        Cf32::new(re as f32, im as f32)
    }
}

/// One unit-DC first-order section `ω/(s + ω)` behind a delay `τ = (d + θ/h) h`, driven by a
/// staircase of step `h` and sampled at the steps: the transfer function
/// `z^{−d} [(1 − e^{−ω(h−θ)}) + (e^{−ω(h−θ)} − e^{−ωh}) z^{−1}] / (z − e^{−ωh})` at
/// `z = e^{iφ}` (`φ = 2πf h`), in f64. `ω = ∞` is the delay alone (the value held over the
/// interval just ended).
fn section_zoh(omega: f64, h: f64, d: f64, theta: f64, phi: f64) -> (f64, f64) {
    let (zr, zi) = (libm::cos(phi), libm::sin(phi));
    let (a0, a1, p) = section_coefficients(omega, h, theta);
    // numerator a0 + a1 z^{−1} = a0 + a1 (zr − i zi)
    let (nr, ni) = (a0 + a1 * zr, -a1 * zi);
    // denominator z − p
    let (dr, di) = (zr - p, zi);
    let dd = dr * dr + di * di;
    let (qr, qi) = ((nr * dr + ni * di) / dd, (ni * dr - nr * di) / dd);
    // z^{−d}
    let (cr, ci) = (libm::cos(-d * phi), libm::sin(-d * phi));
    (qr * cr - qi * ci, qr * ci + qi * cr)
}

/// The coefficients `(a0, a1, p)` of [`section_zoh`]'s section.
fn section_coefficients(omega: f64, h: f64, theta: f64) -> (f64, f64, f64) {
    if omega.is_finite() {
        let e_h = libm::exp(-omega * h);
        let e_r = libm::exp(-omega * (h - theta));
        (1.0 - e_r, e_r - e_h, e_h)
    } else {
        // The delay alone: the last level before the delayed boundary.
        (1.0, 0.0, 0.0)
    }
}

/// The sampled response as a difference equation: the system [`ResponseModel::eval_sampled`]
/// evaluates, in the time domain. Level `u_i` is the detector intensity over sample interval
/// `i`; the reading at the end of interval `m − 1` (the start of interval `m`) is
/// `y_m = Σ_s w_s y_{s,m}`, `y_{s,m} = p_s y_{s,m−1} + a0_s u_{m−1−d} + a1_s u_{m−2−d}`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampledFilter {
    delay: usize,
    sections: [(f64, f64, f64, f64); 2],
    count: usize,
}

impl SampledFilter {
    /// The whole-sample part `d` of the delay.
    pub(crate) fn delay(&self) -> usize {
        self.delay
    }

    /// The sections `(a0, a1, p, w)`.
    pub(crate) fn sections(&self) -> &[(f64, f64, f64, f64)] {
        &self.sections[..self.count]
    }

    /// Run the filter from rest over the levels `u`, writing the readings `y_m`
    /// (`m = 0 … u.len() − 1`) to `y` (the shorter of the two).
    pub fn run(&self, u: &[f64], y: &mut [f64]) {
        let n = u.len().min(y.len());
        self.run_with(n, |i| u[i], |m, v| y[m] = v);
    }

    /// [`Self::run`] without buffers: `n` readings from rest, the level of interval `i`
    /// from `level(i)` (called once for each `i`, in order), each reading `y_m` passed to
    /// `reading(m, y_m)` (a microcontroller has no room for periods of samples in f64).
    pub fn run_with(
        &self,
        n: usize,
        mut level: impl FnMut(usize) -> f64,
        mut reading: impl FnMut(usize, f64),
    ) {
        let mut state = [0.0f64; 2];
        let mut previous = 0.0f64;
        for m in 0..n {
            let i = m as isize - 1 - self.delay as isize;
            let u1 = if i >= 0 { level(i as usize) } else { 0.0 };
            let u2 = previous;
            previous = u1;
            let mut out = 0.0;
            for (s, st) in self.sections[..self.count].iter().zip(state.iter_mut()) {
                let (a0, a1, p, w) = *s;
                *st = p * *st + a0 * u1 + a1 * u2;
                out += w * *st;
            }
            reading(m, out);
        }
    }
}

impl ResponseModel {
    /// The difference equation of [`Self::eval_sampled`] at `sample_rate_hz`.
    pub fn sampled_filter(&self, sample_rate_hz: f32) -> SampledFilter {
        let h = 1.0 / sample_rate_hz as f64;
        let tau = self.tau_s as f64;
        let d = libm::floor(tau / h);
        let theta = tau - d * h;
        let w1 = core::f64::consts::TAU * self.f1_hz as f64;
        let mut w2 = core::f64::consts::TAU * self.f2_hz as f64;
        let sec = |w: f64, weight: f64| {
            let (a0, a1, p) = section_coefficients(w, h, theta);
            (a0, a1, p, weight)
        };
        let (sections, count) = match (w1.is_finite(), w2.is_finite()) {
            (true, true) => {
                if (w2 - w1).abs() < 1e-6 * w1 {
                    w2 = w1 * (1.0 + 1e-6);
                }
                let k = 1.0 / (w2 - w1);
                ([sec(w1, w2 * k), sec(w2, -w1 * k)], 2)
            }
            (true, false) => ([sec(w1, 1.0), sec(w1, 0.0)], 1),
            (false, true) => ([sec(w2, 1.0), sec(w2, 0.0)], 1),
            (false, false) => ([sec(f64::INFINITY, 1.0), sec(f64::INFINITY, 0.0)], 1),
        };
        SampledFilter {
            delay: d as usize,
            sections,
            count,
        }
    }

    /// The response the controller sees at `f_hz` when it samples at `sample_rate_hz`: see
    /// the module documentation. Equals [`Self::eval`] up to `O((f_pole/fs)²)` aliasing and
    /// the `sinc(πf/fs)` of the staircase for slow detectors.
    pub fn eval_sampled(&self, f_hz: f32, sample_rate_hz: f32) -> Cf32 {
        let h = 1.0 / sample_rate_hz as f64;
        let tau = self.tau_s as f64;
        let d = libm::floor(tau / h);
        let theta = tau - d * h;
        let phi = core::f64::consts::TAU * f_hz as f64 * h;
        let w1 = core::f64::consts::TAU * self.f1_hz as f64;
        let mut w2 = core::f64::consts::TAU * self.f2_hz as f64;
        let (re, im) = match (w1.is_finite(), w2.is_finite()) {
            (true, true) => {
                // Partial fractions: ω1ω2/((s+ω1)(s+ω2)) = (ω2 F1 − ω1 F2)/(ω2 − ω1), with
                // F_i = ω_i/(s + ω_i); equal poles are split by 1e-6 (exact to ~1e-6).
                if (w2 - w1).abs() < 1e-6 * w1 {
                    w2 = w1 * (1.0 + 1e-6);
                }
                let g1 = section_zoh(w1, h, d, theta, phi);
                let g2 = section_zoh(w2, h, d, theta, phi);
                let k = 1.0 / (w2 - w1);
                ((w2 * g1.0 - w1 * g2.0) * k, (w2 * g1.1 - w1 * g2.1) * k)
            }
            // One finite pole (and the delay): that section alone.
            (true, false) => section_zoh(w1, h, d, theta, phi),
            (false, true) => section_zoh(w2, h, d, theta, phi),
            (false, false) => section_zoh(f64::INFINITY, h, d, theta, phi),
        };
        // The levels stand for the middle of their interval: half a sample earlier than the
        // boundary the reference is taken at.
        let (cr, ci) = (libm::cos(0.5 * phi), libm::sin(0.5 * phi));
        Cf32::new((re * cr - im * ci) as f32, (re * ci + im * cr) as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: a sampled sinusoid as a staircase of mid-interval values through the
    /// delayed two-pole system (64 sub-steps per sample, the delay on the sub-step grid),
    /// read at the interval ends and correlated with the reference there.
    fn brute_force(r: &ResponseModel, f: f64, fs: f64) -> (f64, f64) {
        let sub = 64usize;
        let h = 1.0 / fs;
        let dt = h / sub as f64;
        let delay_steps = libm::round(r.tau_s as f64 / dt) as usize;
        let (w1, w2) = (
            core::f64::consts::TAU * r.f1_hz as f64,
            core::f64::consts::TAU * r.f2_hz as f64,
        );
        let (e1, e2) = (libm::exp(-w1 * dt), libm::exp(-w2 * dt));
        let periods = 40.0;
        let n = libm::round(periods * fs / f) as usize;
        let settle = n / 4;
        assert!(delay_steps < 1024);
        let mut store = [0.0f64; 1024];
        let buf = &mut store[..delay_steps + 1];
        let (mut x1, mut x2) = (0.0f64, 0.0f64);
        let (mut sr, mut si, mut cnt) = (0.0, 0.0, 0usize);
        let mut pos = 0usize;
        for k in 0..n {
            let u = libm::cos(core::f64::consts::TAU * f * (k as f64 + 0.5) * h);
            for _ in 0..sub {
                buf[pos] = u;
                pos = (pos + 1) % buf.len();
                let ud = buf[pos];
                // Exact for the input held over the sub-step; the second section sees the
                // first's mean over it (second-order accurate).
                let x1_old = x1;
                x1 = ud + (x1 - ud) * e1;
                let xm = 0.5 * (x1_old + x1);
                x2 = xm + (x2 - xm) * e2;
            }
            if k >= settle {
                let t = (k + 1) as f64 * h;
                let ph = core::f64::consts::TAU * f * t;
                sr += 2.0 * x2 * libm::cos(ph);
                si += 2.0 * x2 * libm::sin(ph);
                cnt += 1;
            }
        }
        // y ≈ Re(H e^{iωt}) = |H| cos(ωt + arg H): X + iY = 2⟨y e^{iωt}⟩ → conj(H).
        (sr / cnt as f64, -si / cnt as f64)
    }

    #[test]
    fn sampled_response_matches_brute_force() {
        let fs = 1000.0;
        for r in [
            ResponseModel {
                tau_s: 6.328e-3,
                f1_hz: 14.61,
                f2_hz: 84.6,
            },
            ResponseModel {
                tau_s: 0.25e-3,
                f1_hz: 1000.0,
                f2_hz: 2000.0,
            },
            ResponseModel {
                tau_s: 1.0e-3,
                f1_hz: 300.0,
                f2_hz: 300.0,
            },
        ] {
            for f in [5.0, 10.0, 20.0] {
                let (br, bi) = brute_force(&r, f, fs);
                let h = r.eval_sampled(f as f32, fs as f32);
                let tol = 5e-5;
                assert!(
                    (h.re as f64 - br).abs() < tol && (h.im as f64 - bi).abs() < tol,
                    "{r:?} at {f} Hz: {h:?} vs ({br}, {bi})"
                );
            }
        }
        // Slow detector: the continuous response (to the staircase's sinc and aliasing).
        let r = ResponseModel {
            tau_s: 6.328e-3,
            f1_hz: 14.61,
            f2_hz: 84.6,
        };
        let (a, b) = (r.eval_sampled(5.0, 1000.0), r.eval(5.0));
        assert!((a - b).norm() < 1e-4, "{a:?} vs {b:?}");
        // Instantaneous detector: the interval just ended, half a sample late.
        let h = ResponseModel::IDENTITY.eval_sampled(5.0, 1000.0);
        assert!(
            (h.arg() + core::f32::consts::PI * 5.0 / 1000.0).abs() < 1e-6,
            "{h:?}"
        );
        assert!((h.norm() - 1.0).abs() < 1e-6);
    }

    /// The difference equation has the frequency response `eval_sampled` describes: a
    /// sinusoidal staircase of mid-interval values, read at the interval ends and correlated
    /// with the reference there.
    #[test]
    fn sampled_filter_is_eval_sampled_in_the_time_domain() {
        const N: usize = 4000;
        let fs = 1000.0f32;
        for r in [
            ResponseModel {
                tau_s: 6.328e-3,
                f1_hz: 14.61,
                f2_hz: 84.6,
            },
            ResponseModel {
                tau_s: 1.5e-3,
                f1_hz: 300.0,
                f2_hz: f32::INFINITY,
            },
            ResponseModel::IDENTITY,
        ] {
            let filter = r.sampled_filter(fs);
            for f in [5.0f64, 20.0] {
                let w = core::f64::consts::TAU * f / fs as f64;
                let mut u = [0.0f64; N];
                for (i, v) in u.iter_mut().enumerate() {
                    *v = libm::cos(w * (i as f64 + 0.5));
                }
                let mut y = [0.0f64; N];
                filter.run(&u, &mut y);
                // Whole periods after the transient.
                let per = (fs as f64 / f) as usize;
                let (start, count) = (N - 10 * per, 10 * per);
                let (mut sr, mut si) = (0.0, 0.0);
                for (m, ym) in y.iter().enumerate().skip(start).take(count) {
                    sr += 2.0 * ym * libm::cos(w * m as f64);
                    si += 2.0 * ym * libm::sin(w * m as f64);
                }
                let got = (sr / count as f64, -si / count as f64);
                let want = r.eval_sampled(f as f32, fs);
                assert!(
                    (got.0 - want.re as f64).abs() < 1e-6 && (got.1 - want.im as f64).abs() < 1e-6,
                    "{r:?} at {f} Hz: {got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn table_one_at_five_hz() {
        let r = ResponseModel {
            tau_s: 6.328e-3,
            f1_hz: 14.61,
            f2_hz: 84.6,
        };
        let h = r.eval(5.0);
        assert!((h.norm() - 0.945).abs() < 1e-3);
        let expect = -core::f32::consts::TAU * 5.0 * 6.328e-3
            - libm::atanf(5.0 / 14.61)
            - libm::atanf(5.0 / 84.6);
        assert!((h.arg() - expect).abs() < 1e-5);
        assert_eq!(ResponseModel::IDENTITY.eval(5.0), Cf32::ONE);
        assert!(ResponseModel { tau_s: -1.0, ..r }.validate().is_err());
    }
}
