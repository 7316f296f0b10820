//! The spin-rotator's work once per period, on the pending period's averages, in its steps:
//! the corrected statistics, the period's polarisation, then either an acquisition step
//! (the universal curve's Newton step, with the hand-over to tracking) or a tracking step
//! (the period's least-squares amplitude error into the Kalman filter, whose innovations
//! can send the loop back to acquisition), the references for the next periods, and the
//! time-of-flight following.

use super::config::SpinRotatorConfig;
use super::state::{Mode, Pending, SpinRotatorState};
use crate::amplitude_estimate::{PeriodFit, RESIDUAL_DOF, fit_period, level_columns};
use crate::amplitude_tracker::{AmplitudeTrackerState, TrackerMeasurement, TrackerOutcome};
use crate::complex::Cf32;
use crate::process::Process;
use crate::response::ResponseModel;
use crate::sawtooth_model::{Harmonics, OffsetHistory};
use crate::trig::sin_cos_turns;
use crate::window::PeriodStatistics;

/// Periods the running references average at most: polarisation, level, noise.
const P_REF_PERIODS: u32 = 64;
const C_REF_PERIODS: u32 = 16;
const NOISE_PERIODS: u32 = 32;
/// CUSUM of the periods' departures from the polarisation reference, `g ← max(0, g + v −
/// 2)` with `v = |p − p_ref|² / (2 var)` (mean 1 while the sample is unchanged: an
/// exponential variable), restarts the reference at `g > 20`: a false restart about once in
/// 10⁷ periods, a vanished or changed polarisation found within a period or a few. The
/// reference shapes the amplitude error's column, so a stale one would keep claiming
/// information on `x` that a vanished |P| no longer gives.
const POLARISATION_CUSUM_LIMIT: f32 = 20.0;
/// Decision limit of the residual's CUSUM (see `SpinRotatorConfig::model_misfit`).
const RESIDUAL_CUSUM_LIMIT: f32 = 20.0;
/// An amplitude change at a period's start, as the offset change whose transient it makes:
/// the previous ramp ended `Δa` lower than the model's periodic one, and only its end is
/// still in the response's memory.
const AMPLITUDE_CHANGE_WEIGHT: f32 = 1.0;
/// Passes of the acquisition's removal of the transient from the period's `W` (each
/// multiplies the error by the transient's share of the 1f, a few per cent).
const TRANSIENT_PASSES: usize = 2;
/// Largest transient (its 1f, against the period's 1f) the passes remove.
const TRANSIENT_SHARE_MAX: f32 = 0.1;
/// Estimator uncertainty (relative) below which a period enters the window read-out.
const WINDOW_UNCERTAINTY: f32 = 0.01;

/// A period's centre phase `φ = π c / a` (rad) and the offsets before it.
#[derive(Clone, Copy, Debug)]
struct Offset {
    phase_rad: f32,
    history: OffsetHistory,
}

/// The period's polarisation from its DC level and 1f value.
struct PeriodPolarisation {
    /// `p = |P| e^{iδ}`, sample-referred.
    p: Cf32,
    /// `C′` (detector units).
    c_prime: f32,
    /// `W` (lock-in frame, detector units).
    w: Cf32,
}

impl SpinRotatorConfig {
    /// Process a pending period (see [`super::SpinRotator::finish_period`]).
    pub(super) fn process_period(&self, st: &mut SpinRotatorState, p: &Pending) {
        let r = &mut st.readout;
        r.periods = r.periods.wrapping_add(1);
        r.offset = p.averages.c;
        r.valid = p.valid;
        r.amplitude_a = p.amplitude_a;
        r.centre_offset_a = p.offset_a;
        r.statistics.usable = false;
        if !p.valid || !(p.amplitude_a > 0.0) {
            if st.mode == Mode::Tracking {
                st.tracker.predict(&self.tracker);
            }
            self.report_estimate(st);
            return;
        }
        let log_a = libm::logf(p.amplitude_a);
        let pi_over_a = core::f32::consts::PI / p.amplitude_a;
        let offset = Offset {
            phase_rad: pi_over_a * p.offset_a,
            history: OffsetHistory {
                change_rad: pi_over_a
                    * (p.offset_change_a + AMPLITUDE_CHANGE_WEIGHT * p.amplitude_change_a),
                flip_rad: pi_over_a * p.offset_flip_a,
                periods_since_flip: p.periods_since_flip,
            },
        };
        if (offset.phase_rad.abs() - st.model.centre_phase_rad()).abs() > 1e-3 {
            st.model.set_centre_phase(offset.phase_rad);
        }
        let h = self.corrected(st, p);
        match st.mode {
            Mode::Acquiring => self.acquire(st, p, &h, offset, log_a),
            Mode::Tracking => self.track(st, p, &h, offset, log_a),
        }
        if st.mode == Mode::Tracking {
            self.follow_time_of_flight(st);
        }
        st.offset_on_new = st.mode == Mode::Tracking && self.alternates_offset;
        self.report_estimate(st);
    }

    /// The statistics: DC above background, harmonics corrected for the response.
    fn corrected(&self, st: &SpinRotatorState, p: &Pending) -> Harmonics {
        let hc = &st.harmonic_correction;
        let x = &p.averages.x;
        Harmonics {
            dc: p.averages.c - self.background,
            z: [x[0] * hc[0], x[1] * hc[1], x[2] * hc[2], x[3] * hc[3]],
        }
    }

    /// The period's `p`, `C′` and `W` from its DC level and 1f value alone (the envelope
    /// removed, no amplitude correction: the acquisition's); `None` if degenerate.
    fn period_polarisation(
        &self,
        st: &SpinRotatorState,
        h: &Harmonics,
        phi: f32,
    ) -> Option<PeriodPolarisation> {
        let w = st.model.solve_first_harmonic(h.z[0], phi)?;
        let c_prime = h.dc - (w.conj() * st.model.envelope_moment(1, phi < 0.0)).re;
        if !(c_prime > 0.0) {
            return None;
        }
        Some(PeriodPolarisation {
            p: (w * Cf32::from_polar(1.0, phi)).scale(1.0 / c_prime),
            c_prime,
            w,
        })
    }

    /// The least-squares fit of the period at the references.
    fn fit(
        &self,
        st: &SpinRotatorState,
        h: &Harmonics,
        o: Offset,
        c_ref: f32,
    ) -> Option<PeriodFit> {
        let m = &st.model;
        let (phi, hist) = (o.phase_rad, &o.history);
        let level = level_columns(
            &m.mean(Cf32::new(0.0, 0.0), phi, hist),
            &m.mean(Cf32::new(1.0, 0.0), phi, hist),
            &m.mean(Cf32::new(0.0, 1.0), phi, hist),
        );
        let w = st.p_ref * Cf32::from_polar(1.0, -phi);
        fit_period(&h.to_array(), &level, &m.x_column(w, phi), c_ref)
    }

    /// The level reference, or the period's own level before there is one.
    fn level_reference(st: &SpinRotatorState, h: &Harmonics) -> f32 {
        if st.c_ref_n > 0 && st.c_ref > 0.0 {
            st.c_ref
        } else {
            h.dc
        }
    }

    /// An acquisition step: the detector's error, the Newton step on `ln a0` with the
    /// acquisition gain (or a jump to `a/n` when the n-th harmonic dominates, the spin turning
    /// n times per period), and the hand-over to tracking after `lock_periods` periods within
    /// `lock_tolerance`.
    fn acquire(
        &self,
        st: &mut SpinRotatorState,
        p: &Pending,
        h: &Harmonics,
        o: Offset,
        log_a: f32,
    ) {
        let c_ref = Self::level_reference(st, h);
        // The period's polarisation and the detector's 1f and 2f without the transient of
        // the period's change of amplitude and offset (after a Newton step of tens of per
        // cent the previous ramp ended a radian away from where the periodic signal the
        // detector assumes would have: uncorrected, the step's error reads about 0.3 of the
        // step larger, and a 5 % step moves the period's |P| by 2 %). The transient is
        // linear in the period's `W`, which is measured with it: `W` from the statistics
        // as they are, then again with that `W`'s transient removed, twice (off by the
        // transient's
        // share to the power of the passes plus one: 2e-6 of |P| after a 5 % step).
        let mut pol = self.period_polarisation(st, h, o.phase_rad);
        let mut x = [p.averages.x[0], p.averages.x[1]];
        if !o.history.is_none() {
            for _ in 0..TRANSIENT_PASSES {
                let Some(q) = &pol else { break };
                let t = st.model.transient(q.w, &o.history);
                // Only a transient well below the 1f (a step of up to ~15 %), where each
                // pass shrinks the error by its share: after the large steps early in an
                // acquisition the linear transient is itself rough, and passes on it can
                // take `W` further off (the paper's detector, which reads it, then failed
                // to lock at a sample phase it locks at otherwise).
                if Cf32::new(t[1], t[2]).norm_sqr()
                    > TRANSIENT_SHARE_MAX * TRANSIENT_SHARE_MAX * h.z[0].norm_sqr()
                {
                    break;
                }
                pol = self.period_polarisation(st, &without_transient(h, &t), o.phase_rad);
            }
            let w = pol.as_ref().map_or(Cf32::default(), |q| q.w);
            let t = st.model.transient(w, &o.history);
            let hc = &st.harmonic_correction;
            x[0] = x[0] - Cf32::new(t[1], t[2]) / hc[0];
            x[1] = x[1] - Cf32::new(t[3], t[4]) / hc[1];
        }
        let (c_prime, w) = pol
            .as_ref()
            .map_or((0.0, Cf32::default()), |q| (q.c_prime, q.w));
        let e = self
            .detector
            .process(&mut st.detector, (c_prime, x[0], x[1], cos_2delta(w)));
        let e = if e.is_finite() {
            e.clamp(-0.8, 0.8)
        } else {
            0.0
        };
        st.readout.error = e;
        st.readout.amplitude_error = -e;
        if let Some(n) = dominant_harmonic(h) {
            st.acquisition_log_amplitude = log_a - libm::logf(n as f32);
            st.lock_count = 0;
        } else {
            let z = log_a - libm::logf(1.0 - e);
            st.acquisition_log_amplitude +=
                self.gain_acquisition * (z - st.acquisition_log_amplitude);
            if e.abs() < self.lock_tolerance {
                st.lock_count = st.lock_count.saturating_add(1);
            } else {
                st.lock_count = 0;
            }
        }
        st.amplitude_new_a = self.clamp_amplitude(libm::expf(st.acquisition_log_amplitude));
        let fit = self.fit(st, h, o, c_ref);
        if let Some(q) = &pol {
            Self::update_references(st, q.p, q.c_prime);
        }
        let near = e.abs() < self.lock_tolerance;
        if let (Some(f), true) = (&fit, near) {
            Self::update_noise(st, f.residual, c_ref);
        }
        self.readout_polarisation(st, pol.as_ref(), false);
        if st.lock_count >= self.lock_periods {
            // Hand over: the acquisition's estimate, with a variance of at least the
            // tolerance squared and at least what the acquisition's gain leaves of the noise.
            let p0 = self.handover_variance(st.noise_var, fit.as_ref());
            let m = fit
                .filter(|_| st.noise_n > 0)
                .map(|f| self.measurement(st, f, o, log_a));
            // The prior from the acquisition, then the period's own fit (its nuisance and its
            // amplitude error: within the tolerance the fit's linearisation holds).
            st.tracker = AmplitudeTrackerState::start(st.acquisition_log_amplitude, p0, None);
            if matches!(
                self.tracker.process(&mut st.tracker, m.as_ref()),
                TrackerOutcome::Inconsistent
            ) {
                st.tracker =
                    AmplitudeTrackerState::start(st.acquisition_log_amplitude, p0, m.as_ref());
            }
            st.tracker.cusum = (0.0, 0.0);
            st.tracker.clamp_log_amplitude(
                libm::logf(self.min_amplitude_a),
                libm::logf(self.max_amplitude_a),
            );
            st.mode = Mode::Tracking;
            st.p_ref_n = st.p_ref_n.min(1);
            st.p_ref_cusum = 0.0;
            st.p_ref_restarts = 0;
            st.residual_cusum = 0.0;
            st.lock_count = 0;
        }
    }

    /// The tracker's prior variance at the hand-over: at least the lock tolerance squared,
    /// and at least the variance the acquisition's smoothing `z̄ ← z̄ + g (z − z̄)` leaves of
    /// the periods' measurement noise `r` in its steady state, `Σ_k g² (1 − g)^{2k} r =
    /// g r / (2 − g)` (`r` the period fit's amplitude variance at the noise `noise_var`; 0
    /// without a fit).
    fn handover_variance(&self, noise_var: f32, fit: Option<&PeriodFit>) -> f32 {
        let g = self.gain_acquisition;
        let r = fit.map_or(0.0, |f| {
            noise_var * f.variance_per_noise * self.noise_correlation
        });
        (self.lock_tolerance * self.lock_tolerance).max(g / (2.0 - g) * r)
    }

    /// A tracking step: the period's amplitude error by least squares into the tracker; an
    /// inconsistent innovation unlocks at once (and the period becomes an acquisition step).
    fn track(&self, st: &mut SpinRotatorState, p: &Pending, h: &Harmonics, o: Offset, log_a: f32) {
        let c_ref = Self::level_reference(st, h);
        let x_prior = log_a - st.tracker.log_amplitude();
        let prior_var = st.tracker.variance();
        let mut fit = self.fit(st, h, o, c_ref);
        // A polarisation that has changed (or vanished) restarts the reference, and the
        // period is fitted again with the amplitude error's column of its own polarisation;
        // it gives no measurement of the amplitude (the change may have come within it).
        let rot = Cf32::from_polar(1.0, o.phase_rad);
        let mut changed = false;
        if let Some(f) = fit
            && let Some(q) = Self::fitted_polarisation(&f, rot)
            && self.polarisation_changed(st, &q, &f)
        {
            st.p_ref = q.p;
            fit = self.fit(st, h, o, c_ref);
            changed = true;
        }
        let m = fit
            .filter(|_| st.noise_n > 0)
            .map(|f| self.measurement(st, f, o, log_a));
        if let (true, Some(m)) = (changed, &m) {
            st.tracker.restart_nuisance(m);
        }
        // A period run at an amplitude far from the estimate (the one or two periods after
        // the hand-over still run at what the acquisition asked for) is beyond the fit's
        // linearisation in `x`: it is not a measurement. (`x_prior` is the commanded
        // amplitude against the estimate, not a noisy quantity.)
        let m = m.filter(|_| !changed && x_prior.abs() <= self.lock_tolerance);
        let r = m.map_or(f32::INFINITY, |m| m.amplitude_variance());
        st.readout.error = 0.0;
        st.readout.amplitude_error = fit.map_or(f32::NAN, |f| f.amplitude_error);
        // (A period in which the polarisation changed is not tested: the change may have
        // come within it. But a sample that changes once matches its new reference from the
        // next period on, or the one after if the change came within a period; a reference
        // restarted in three periods running — each an alarm a true sample gives about once
        // in 10⁷ periods — means the model itself no longer holds, as when an energy step
        // has left the amplitude tens of per cent off.)
        st.p_ref_restarts = if changed {
            st.p_ref_restarts.saturating_add(1)
        } else {
            0
        };
        let misfit =
            st.p_ref_restarts >= 3 || (!changed && fit.is_some_and(|f| self.model_misfit(st, &f)));
        if misfit
            || matches!(
                self.tracker.process(&mut st.tracker, m.as_ref()),
                TrackerOutcome::Inconsistent
            )
        {
            st.mode = Mode::Acquiring;
            st.lock_count = 0;
            st.acquisition_log_amplitude = st.tracker.log_amplitude();
            st.readout.holding = false;
            self.acquire(st, p, h, o, log_a);
            return;
        }
        st.tracker.clamp_log_amplitude(
            libm::logf(self.min_amplitude_a),
            libm::logf(self.max_amplitude_a),
        );
        st.amplitude_new_a = self.clamp_amplitude(libm::expf(st.tracker.log_amplitude()));
        // Holding: the period's gain is below a tenth of the steady state's for its own
        // noise, K < 0.1 √(q/R), i.e. q R > 100 P⁻² (|P| has all but vanished).
        st.readout.holding = self.tracker.process_noise * r > 100.0 * prior_var * prior_var;
        // Locked: the estimate is precise, the amplitude at it, and the period informative
        // (a hold has no evidence that a0 is still where it was).
        st.readout.locked = libm::sqrtf(st.tracker.variance()) <= self.lock_uncertainty
            && x_prior.abs() <= 0.01
            && !st.readout.holding;
        let pol = fit.and_then(|f| Self::fitted_polarisation(&f, rot));
        st.readout.statistics = PeriodStatistics {
            harmonics: *h,
            centre_phase_rad: o.phase_rad,
            offset: o.history,
            prior_amplitude_error: x_prior,
            reference_polarisation: st.p_ref,
            reference_level: c_ref,
            background_rel: self.background / c_ref,
            noise_variance: st.noise_var * self.noise_correlation,
            usable: fit.is_some()
                && st.noise_n > 0
                && prior_var <= WINDOW_UNCERTAINTY * WINDOW_UNCERTAINTY,
        };
        self.readout_polarisation(st, pol.as_ref(), true);
        if let Some(q) = &pol {
            Self::update_references(st, q.p, q.c_prime);
        }
        if let Some(f) = &fit {
            Self::update_noise(st, f.residual, c_ref);
        }
    }

    /// The period's measurement for the tracker.
    fn measurement(
        &self,
        st: &SpinRotatorState,
        fit: PeriodFit,
        o: Offset,
        log_a: f32,
    ) -> TrackerMeasurement {
        TrackerMeasurement {
            fit,
            log_amplitude: log_a,
            centre_phase_rad: o.phase_rad,
            noise_variance: st.noise_var * self.noise_correlation,
        }
    }

    /// The amplitude within its limits.
    fn clamp_amplitude(&self, a: f32) -> f32 {
        if a.is_finite() {
            a.clamp(self.min_amplitude_a, self.max_amplitude_a)
        } else {
            self.min_amplitude_a
        }
    }

    /// The CUSUM test of the fit's residual against the measured noise: `v = rᵀWr/(5σ²)`
    /// (mean 1, χ²₅/5 while the model holds), `g ← max(0, g + v − 2)`, alarm at `g > 20`
    /// (a false alarm far less than once in 10⁹ periods; an amplitude two rotations off,
    /// as after a step to a quarter of the beam energy, within a period). `true` on an alarm.
    fn model_misfit(&self, st: &mut SpinRotatorState, f: &PeriodFit) -> bool {
        if st.noise_n < NOISE_PERIODS || !(st.noise_var > 0.0) {
            return false;
        }
        let v = f.residual / (RESIDUAL_DOF * st.noise_var);
        if !v.is_finite() {
            return false;
        }
        st.residual_cusum = (st.residual_cusum + v - 2.0).max(0.0);
        if st.residual_cusum > RESIDUAL_CUSUM_LIMIT {
            st.residual_cusum = 0.0;
            return true;
        }
        false
    }

    /// The period's polarisation from its fit (`rot` = `e^{iφ}`, the centre phase).
    fn fitted_polarisation(f: &PeriodFit, rot: Cf32) -> Option<PeriodPolarisation> {
        (f.c_prime > 0.0).then(|| PeriodPolarisation {
            p: (f.w * rot).scale(1.0 / f.c_prime),
            c_prime: f.c_prime,
            w: f.w,
        })
    }

    /// The CUSUM test of the period's polarisation against the reference: on an alarm the
    /// reference restarts (its count is set to 0, so that the period's polarisation is all
    /// of it) and the result is `true`.
    fn polarisation_changed(
        &self,
        st: &mut SpinRotatorState,
        q: &PeriodPolarisation,
        f: &PeriodFit,
    ) -> bool {
        if st.p_ref_n == 0 || st.noise_n == 0 {
            return false;
        }
        let v = self.polarisation_departure(st, q, f);
        if !v.is_finite() {
            return false;
        }
        st.p_ref_cusum = (st.p_ref_cusum + v - 2.0).max(0.0);
        if st.p_ref_cusum > POLARISATION_CUSUM_LIMIT {
            st.p_ref_n = 0;
            st.p_ref_cusum = 0.0;
            return true;
        }
        false
    }

    /// `v = |p − p_ref|² / (2 var)`, the period's departure from the polarisation
    /// reference: `var` the variance of a component of `p − p_ref`, the period's own
    /// (`σ²` times the fit's, `W`'s and `C′`'s uncertainty propagated to `p = W/C′`) and
    /// the reference's, a mean of `n` such periods, `var = σ_p² (1 + 1/n)`. While the
    /// sample is unchanged `v` is exponential, mean 1. (`W`'s variance alone over `C′²`
    /// left out `C′`'s and made the mean 1.22 at the default instrument.)
    fn polarisation_departure(
        &self,
        st: &SpinRotatorState,
        q: &PeriodPolarisation,
        f: &PeriodFit,
    ) -> f32 {
        let var = st.noise_var
            * f.sample_polarisation_variance_per_noise()
            * (1.0 + 1.0 / st.p_ref_n as f32)
            * self.noise_correlation;
        (q.p - st.p_ref).norm_sqr() / (2.0 * var)
    }

    /// Running means of the polarisation and the level.
    fn update_references(st: &mut SpinRotatorState, p: Cf32, c_prime: f32) {
        if p.is_finite() {
            st.p_ref_n = (st.p_ref_n + 1).min(P_REF_PERIODS);
            st.p_ref = st.p_ref + (p - st.p_ref).scale(1.0 / st.p_ref_n as f32);
        }
        if c_prime.is_finite() && c_prime > 0.0 {
            st.c_ref_n = (st.c_ref_n + 1).min(C_REF_PERIODS);
            st.c_ref += (c_prime - st.c_ref) / st.c_ref_n as f32;
        }
    }

    /// Running mean of the noise variance of a harmonic's component, from a period's
    /// weighted residual; at least the rounding of the lock-in sums (`(2e-6 C′)²`), so that
    /// a noise-free instrument does not claim infinite precision.
    fn update_noise(st: &mut SpinRotatorState, residual: f32, c_ref: f32) {
        // The floor is the model's own accuracy, ~1e-4 of the level (its systematic errors
        // without noise: the per-sign x̂ of an ideal instrument reads 2.4e-4 off): without
        // it a noiseless instrument's residuals make the innovation tests alarm at those
        // systematics. Any real detector's noise is far above (counting noise alone is
        // ~5e-3 of the level per period at the paper's rate).
        let floor = 1e-4 * c_ref;
        let mut s2 = (residual / RESIDUAL_DOF).max(floor * floor);
        // Winsorised once the estimate stands: a period the model does not describe (an
        // energy step) must not inflate the noise for the next minutes. χ²₅/5 exceeds 9
        // once in 10⁸ periods, so the cap does not bias the estimate.
        if st.noise_n >= NOISE_PERIODS {
            s2 = s2.min(9.0 * st.noise_var);
        }
        if s2.is_finite() && s2 > 0.0 {
            st.noise_n = (st.noise_n + 1).min(NOISE_PERIODS);
            st.noise_var += (s2 - st.noise_var) / st.noise_n as f32;
        }
    }

    /// The period's |P|, δ and `A1 + iA2` for the read-out series: while tracking, |P| is
    /// the projection of the period's `p` on the reference's direction (linear in the
    /// noise, so without the Rice bias of a noisy vector's length).
    fn readout_polarisation(
        &self,
        st: &mut SpinRotatorState,
        pol: Option<&PeriodPolarisation>,
        tracking: bool,
    ) {
        let Some(q) = pol else {
            st.readout.polarisation = 0.0;
            return;
        };
        let rn = st.p_ref.norm();
        let referral = self.readout_referral(st);
        let projected = if tracking && rn > 0.0 {
            (q.p.re * st.p_ref.re + q.p.im * st.p_ref.im) / rn
        } else {
            q.p.norm()
        };
        st.readout.polarisation = projected * referral.norm();
        st.readout.phase_rad = (q.p * referral).arg();
        st.readout.a = (q.p * referral).scale(q.c_prime);
    }

    /// The factor the reported polarisation is multiplied by: 1, or without
    /// `correct_readout` the apparatus response at f (`h*(f)`, as the uncorrected 1f sees it).
    pub(super) fn readout_referral(&self, st: &SpinRotatorState) -> Cf32 {
        if self.corrects_readout {
            Cf32::ONE
        } else {
            Cf32::ONE / st.harmonic_correction[0]
        }
    }

    /// The estimate and the lock flags in the read-out.
    fn report_estimate(&self, st: &mut SpinRotatorState) {
        let r = &mut st.readout;
        match st.mode {
            Mode::Acquiring => {
                r.tracking = false;
                r.locked = false;
                r.holding = false;
                r.amplitude_estimate_a = libm::expf(st.acquisition_log_amplitude);
                r.amplitude_uncertainty_rel = f32::INFINITY;
            }
            Mode::Tracking => {
                r.tracking = true;
                r.amplitude_estimate_a = libm::expf(st.tracker.log_amplitude());
                r.amplitude_uncertainty_rel = libm::sqrtf(st.tracker.variance());
            }
        }
    }

    /// Rescale the flight part of the response delay to the estimated perfect amplitude
    /// (∝ beam speed) when it has moved by more than 0.1 % since the last update.
    pub(super) fn follow_time_of_flight(&self, st: &mut SpinRotatorState) {
        let reference = self.reference_amplitude_a;
        let Some(model) = self.response else {
            return;
        };
        let a0 = match st.mode {
            Mode::Tracking => libm::expf(st.tracker.log_amplitude()),
            Mode::Acquiring => return,
        };
        if !(reference > 0.0) || (a0 / st.response_amplitude_a - 1.0).abs() < 1e-3 {
            return;
        }
        st.response_amplitude_a = a0;
        let fixed = self.fixed_delay_s;
        // The sampled responses at the configured delay, turned by the change of delay: a
        // few polynomial sines, cheap enough for a microcontroller without FPU (exact for
        // the continuous response; for the sampled one the change of the aliased terms with
        // the delay is left out: 1.3e-5 of the 3f correction for a 0.9-ms change, measured).
        let tau = fixed + (model.tau_s - fixed) * reference / a0;
        let dtau = tau - model.tau_s;
        let f = self.frequency_hz;
        let h: [Cf32; 4] = core::array::from_fn(|k| {
            let (sn, cs) = sin_cos_turns(-(k as f32 + 1.0) * f * dtau);
            self.sampled_response[k] * Cf32::new(cs, sn)
        });
        st.detector.lag_compensation = h[0] / h[1];
        st.harmonic_correction = [
            Cf32::ONE / h[0].conj(),
            Cf32::ONE / h[1].conj(),
            Cf32::ONE / h[2].conj(),
            Cf32::ONE / h[3].conj(),
        ];
        // The offset transient (8 N filter steps in f64, costly on the board) follows the
        // delay more coarsely: at 0.3 % of a0 the flight delay moves by ~11 µs, the 4f phase
        // by 1.4 mrad, the transient (≈ 3 % of the 1f) by ≈ 4e-5 of it.
        if !(st.transient_amplitude_a > 0.0) || (a0 / st.transient_amplitude_a - 1.0).abs() >= 3e-3
        {
            st.transient_amplitude_a = a0;
            let filter = ResponseModel {
                tau_s: tau,
                ..model
            }
            .sampled_filter(self.sample_rate_hz);
            st.model.set_transient(&filter, &st.harmonic_correction);
        }
    }
}

/// The corrected statistics `h` less a transient `t` (as nine reals, per the unit of `W`).
fn without_transient(h: &Harmonics, t: &[f32; crate::sawtooth_model::STATISTICS]) -> Harmonics {
    Harmonics {
        dc: h.dc - t[0],
        z: core::array::from_fn(|n| h.z[n] - Cf32::new(t[2 * n + 1], t[2 * n + 2])),
    }
}

/// The harmonic `n` of 2–4 whose amplitude exceeds twice the 1f's and is the largest such,
/// if any: the spin turns about `n` times per period (the amplitude is `n a0`).
fn dominant_harmonic(h: &Harmonics) -> Option<usize> {
    let z1 = h.z[0].norm();
    (2..=4)
        .filter(|&n| h.z[n - 1].norm() > 2.0 * z1)
        .max_by(|&a, &b| h.z[a - 1].norm().total_cmp(&h.z[b - 1].norm()))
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

#[cfg(test)]
mod tests {
    use super::super::SpinRotator;
    use super::super::settings::{InstrumentSettings, SpinRotatorSettings};
    use super::super::state::PeriodAverages;
    use super::*;
    use crate::guard::InputGuard;
    use core::f32::consts::PI;

    /// The default controller on an instrument of wavelength spread `spread_rel`.
    fn controller(spread_rel: f32) -> SpinRotator {
        let i = InstrumentSettings {
            wavelength_spread_rel: spread_rel,
            background_v: 0.2,
            ..Default::default()
        };
        SpinRotator::new(&SpinRotatorSettings::default(), &i, InputGuard::UNBOUNDED).unwrap()
    }

    /// A period exactly as the statistics' model has it at `x = 0` (the amplitude `a_a` is
    /// a0): level `c`, sample polarisation `p`, centre offset `offset_a`, the offset and
    /// the amplitude changed at its start by `offset_change_a` and `amplitude_change_a`
    /// (the transient they leave through the response in the statistics), the averages as
    /// measured (before the response correction). Sets the model's centre phase.
    fn model_period(
        sr: &mut SpinRotator,
        c: f32,
        p: Cf32,
        a_a: f32,
        offset_a: f32,
        offset_change_a: f32,
        amplitude_change_a: f32,
    ) -> Pending {
        let pending = Pending {
            amplitude_a: a_a,
            offset_a,
            offset_change_a,
            amplitude_change_a,
            ..Default::default()
        };
        with_model_averages(sr, c, p, pending)
    }

    /// `pending` (its amplitude, offset and offset history) with the averages of the
    /// model's statistics at `x = 0` for the level `c` and the sample polarisation `p`: the
    /// offset history's transient as the period's `Offset` is defined (the change at the
    /// start, amplitude and offset, in spin phase `π/a` per ampere; the last sign change).
    fn with_model_averages(sr: &mut SpinRotator, c: f32, p: Cf32, pending: Pending) -> Pending {
        let a_a = pending.amplitude_a;
        let phi = PI * pending.offset_a / a_a;
        let history = OffsetHistory {
            change_rad: PI / a_a * (pending.offset_change_a + pending.amplitude_change_a),
            flip_rad: PI / a_a * pending.offset_flip_a,
            periods_since_flip: pending.periods_since_flip,
        };
        let st = &mut sr.state;
        st.model.set_centre_phase(phi);
        let m = st
            .model
            .mean(p * Cf32::from_polar(1.0, -phi), phi, &history);
        let hc = st.harmonic_correction;
        Pending {
            averages: PeriodAverages {
                c: c * m[0] + sr.config.background,
                x: core::array::from_fn(|n| Cf32::new(c * m[2 * n + 1], c * m[2 * n + 2]) / hc[n]),
            },
            valid: true,
            ..pending
        }
    }

    /// A tracking controller with the references of `p` and `c`, the estimate at `a` with
    /// variance `variance`, and a noise estimate of σ² = `noise_var`.
    fn tracking(sr: &mut SpinRotator, p: Cf32, c: f32, a: f32, variance: f32, noise_var: f32) {
        let st = &mut sr.state;
        st.mode = Mode::Tracking;
        st.tracker = AmplitudeTrackerState::start(libm::logf(a), variance, None);
        (st.p_ref, st.p_ref_n, st.c_ref, st.c_ref_n) = (p, 64, c, 16);
        (st.noise_var, st.noise_n) = (noise_var, 32);
    }

    /// With a 50 Hz sawtooth (20 samples a period) the default response's slow pole keeps
    /// 16 % of a period's state into the next: a tracking period after a change of the
    /// centre offset's sign, and those after it while the sign is held, carry the older
    /// periods' other sign through that memory. Their statistics as the model has them
    /// read the sample and x̂ = 0 to 1e-6 (measured 2026-12-18: |P| 6e-8, δ 6e-8 rad, x̂
    /// 1.5e-7) at each period of the held sign; the flip's and the change's weights in the
    /// history are the amplitude's `π/a` per ampere (a = 0.55 A, so that `2π` is not one).
    #[test]
    fn a_held_offset_s_history_is_read_through_the_response_s_memory() {
        let settings = SpinRotatorSettings {
            sawtooth_frequency_hz: 50.0,
            ..Default::default()
        };
        let i = InstrumentSettings {
            background_v: 0.2,
            ..Default::default()
        };
        let (c, a) = (1.3f32, 0.55f32);
        let p = Cf32::from_polar(0.36, 0.4);
        let offset = 0.25 * a;
        for since in 0..4u32 {
            let mut sr = SpinRotator::new(&settings, &i, InputGuard::UNBOUNDED).unwrap();
            assert!(
                sr.state.model.period_memory() > 0.1,
                "{}",
                sr.state.model.period_memory()
            );
            tracking(&mut sr, p, c, a, 1e-6, 1e-8);
            let pending = Pending {
                amplitude_a: a,
                offset_a: offset,
                offset_change_a: if since == 0 { 2.0 * offset } else { 0.0 },
                amplitude_change_a: 0.0,
                offset_flip_a: 2.0 * offset,
                periods_since_flip: since,
                ..Default::default()
            };
            let pending = with_model_averages(&mut sr, c, p, pending);
            sr.config.process_period(&mut sr.state, &pending);
            let r = &sr.state.readout;
            assert!(r.tracking, "{since}: {r:?}");
            assert!((r.polarisation - 0.36).abs() < 1e-6, "{since}: {r:?}");
            assert!((r.phase_rad - 0.4).abs() < 1e-6, "{since}: {r:?}");
            assert!(r.amplitude_error.abs() < 1e-6, "{since}: {r:?}");
        }
    }

    /// An acquisition period whose statistics are the model's at `x = 0`, after the
    /// amplitude changed at its start by ±5 % (the transient the change leaves through the
    /// default response, a delay and two poles, is in the statistics): its polarisation is
    /// the sample's and its level `C`, and the detector's error the same as without the
    /// change, once the transient is removed. (Measured 2026-12-18: |P| to 2e-7, δ to
    /// 6e-7 rad, the error equal to f32's last bit; left in, the transient moves |P| by 2 %
    /// and the error by 1e-4, and the removal's first pass alone leaves 5e-5 of |P|.) The
    /// error itself, −1.4e-4, is the detector's at this 1 % wavelength spread, whose
    /// envelope it leaves out.
    #[test]
    fn acquisition_reads_a_model_period_with_its_transient_removed() {
        let p = Cf32::from_polar(0.36, 0.4);
        let (c, a) = (1.3f32, 0.55f32);
        let mut errors = [0.0f32; 3];
        for (k, change) in [0.0f32, 0.05, -0.05].into_iter().enumerate() {
            let mut sr = controller(0.01);
            let pending = model_period(&mut sr, c, p, a, 0.0, 0.0, change * a);
            sr.config.process_period(&mut sr.state, &pending);
            let r = &sr.state.readout;
            errors[k] = r.error;
            assert!(!r.tracking);
            assert!((r.polarisation - 0.36).abs() < 2e-6, "{change}: {r:?}");
            assert!((r.phase_rad - 0.4).abs() < 5e-6, "{change}: {r:?}");
            assert!((r.a - p.scale(c)).norm() < 5e-6, "{change}: {r:?}");
        }
        assert!(errors[0].abs() < 2e-4, "{errors:?}");
        assert!(
            errors.iter().all(|e| (e - errors[0]).abs() < 1e-6),
            "{errors:?}"
        );
    }

    /// The period's polarisation from its level and 1f alone removes the envelope's part of
    /// the level, `Re(W̄ E_1)` with the moments of the period's centre-phase sign: on an
    /// instrument with a 5 % wavelength spread (|Re(W̄ E_1)| ≈ 3e-4 and 1e-3 of the level at
    /// ∓π/4 for |P| = 0.36) `p` and `C′` are the model's to 1e-5, where the term's sign
    /// reversed, or the other sign's moments, is ≥ 20 times that.
    #[test]
    fn period_polarisation_removes_the_envelope_s_level() {
        let (c, a) = (1.3f32, 0.5f32);
        let p = Cf32::from_polar(0.36, 0.4);
        for offset in [-0.25f32 * a, 0.25 * a] {
            let mut sr = controller(0.05);
            let pending = model_period(&mut sr, c, p, a, offset, 0.0, 0.0);
            let phi = PI * offset / a;
            let h = sr.config.corrected(&sr.state, &pending);
            let q = sr.config.period_polarisation(&sr.state, &h, phi).unwrap();
            assert!((q.p - p).norm() < 1e-5, "{offset}: {:?}", q.p);
            assert!(
                (q.c_prime / c - 1.0).abs() < 1e-5,
                "{offset}: {}",
                q.c_prime
            );
            let model = &sr.state.model;
            let w = p * Cf32::from_polar(1.0, -phi);
            for negative in [false, true] {
                let e1 = model.envelope_moment(1, negative);
                let term = (w.conj() * e1).re;
                let other = (w.conj() * model.envelope_moment(1, !negative)).re;
                assert!(
                    term.abs() > 2e-4 && (term - other).abs() > 2e-4,
                    "{term} {other}"
                );
            }
        }
    }

    /// The n-th harmonic dominates when it exceeds twice the 1f; of several, the largest.
    #[test]
    fn dominant_harmonic_is_the_largest_beyond_twice_the_first() {
        let h = |z: [f32; 4]| Harmonics {
            dc: 1.0,
            z: z.map(|v| Cf32::new(0.6 * v, -0.8 * v)),
        };
        assert_eq!(dominant_harmonic(&h([0.3, 0.5, 0.2, 0.1])), None);
        assert_eq!(dominant_harmonic(&h([0.1, 0.19, 0.19, 0.19])), None);
        assert_eq!(dominant_harmonic(&h([0.1, 0.5, 0.3, 0.05])), Some(2));
        assert_eq!(dominant_harmonic(&h([0.1, 0.3, 0.5, 0.05])), Some(3));
        assert_eq!(dominant_harmonic(&h([0.1, 0.3, 0.05, 0.5])), Some(4));
        assert_eq!(dominant_harmonic(&h([0.1, 0.4, 0.5, 0.3])), Some(3));
        assert_eq!(dominant_harmonic(&h([0.0, 0.0, 0.0, 1e-3])), Some(4));
    }

    /// The hand-over's prior variance: the tolerance squared, or the acquisition smoothing's
    /// steady-state variance of the periods' noise, summed as a series here.
    #[test]
    fn handover_variance_is_the_smoothing_s_steady_state() {
        let mut sr = controller(0.01);
        // (Boxcar lock-ins' noise is white, a correlation of 1: a low-pass's is not.)
        sr.config.noise_correlation = 1.7;
        let cfg = &sr.config;
        let tol2 = cfg.lock_tolerance * cfg.lock_tolerance;
        let fit = PeriodFit {
            variance_per_noise: 3.0,
            ..Default::default()
        };
        assert_eq!(cfg.handover_variance(0.5, None), tol2);
        assert_eq!(cfg.handover_variance(1e-9, Some(&fit)), tol2);
        for noise_var in [0.01f32, 0.2] {
            let r = noise_var as f64 * 3.0 * cfg.noise_correlation as f64;
            let g = cfg.gain_acquisition as f64;
            let steady: f64 = (0..10_000).map(|k| g * g * (1.0 - g).powi(2 * k) * r).sum();
            let want = steady.max(tol2 as f64);
            assert!(steady > 2.0 * tol2 as f64, "{steady} {tol2}");
            let got = cfg.handover_variance(noise_var, Some(&fit)) as f64;
            assert!((got / want - 1.0).abs() < 1e-5, "{got} {want}");
        }
    }

    /// A controller acquiring a period from the hand-over, with the references of the
    /// sample's `p` and level `c` and a noise estimate of `noise_n` periods at σ² = 1e-6.
    fn one_period_from_the_hand_over(noise_n: u32, p: Cf32, c: f32) -> SpinRotator {
        let mut sr = controller(0.01);
        let st = &mut sr.state;
        st.lock_count = sr.config.lock_periods - 1;
        (st.p_ref, st.p_ref_n, st.c_ref, st.c_ref_n) = (p, 4, c, 4);
        st.noise_var = 1e-6;
        st.noise_n = noise_n;
        sr
    }

    /// The hand-over's tracker starts from the acquisition's prior and takes the period's
    /// own measurement (its variance then well below the prior's, the period's amplitude
    /// variance at σ² = 1e-6 about 1e-3 of it), whether or not the noise was known
    /// before: the hand-over period's own residual (within the lock tolerance) gives it.
    #[test]
    fn the_hand_over_takes_its_period_s_measurement() {
        let p = Cf32::from_polar(0.36, 0.4);
        for noise_n in [0u32, 1, 5] {
            let mut sr = one_period_from_the_hand_over(noise_n, p, 1.3);
            let pending = model_period(&mut sr, 1.3, p, 0.5, 0.0, 0.0, 0.0);
            sr.config.process_period(&mut sr.state, &pending);
            let st = &sr.state;
            assert_eq!(st.mode, Mode::Tracking);
            let prior = sr.config.lock_tolerance * sr.config.lock_tolerance;
            let v = st.tracker.variance();
            assert!(v < 1e-2 * prior, "{noise_n}: {v} {prior}");
            assert!(st.noise_n > noise_n);
        }
    }

    /// A tracking period goes to the window read-out only with a fit, a noise estimate,
    /// and the estimate of a0 precise to 1 % before it (`WINDOW_UNCERTAINTY`).
    #[test]
    fn a_period_is_usable_only_with_a_precise_estimate_and_a_noise_estimate() {
        let p = Cf32::from_polar(0.36, 0.4);
        let (c, a) = (1.3f32, 0.5f32);
        for (variance, noise_n, usable) in [
            (1e-6f32, 32u32, true),
            (0.9e-4, 32, true),
            (1.1e-4, 32, false),
            (1e-3, 32, false),
            (1e-6, 0, false),
        ] {
            let mut sr = controller(0.01);
            let st = &mut sr.state;
            st.mode = Mode::Tracking;
            st.tracker = AmplitudeTrackerState::start(libm::logf(a), variance, None);
            st.p_ref = p;
            st.p_ref_n = 64;
            st.c_ref = c;
            st.c_ref_n = 16;
            st.noise_var = 1e-6;
            st.noise_n = noise_n;
            let pending = model_period(&mut sr, c, p, a, 0.0, 0.0, 0.0);
            sr.config.process_period(&mut sr.state, &pending);
            let r = &sr.state.readout;
            assert!(r.tracking, "{r:?}");
            assert_eq!(r.statistics.usable, usable, "{variance} {noise_n}: {r:?}");
            assert_eq!(r.statistics.reference_level, c);
            assert!(
                (r.statistics.background_rel - 0.2 / c).abs() < 1e-7,
                "{r:?}"
            );
        }
    }

    /// The response corrections follow the estimated a0 once it has moved by 0.1 % from
    /// where they were last computed, the model's offset transient (costly) once by 0.3 %;
    /// below, nothing is recomputed; while acquiring, nothing follows.
    #[test]
    fn the_time_of_flight_is_followed_after_a_move_only() {
        let i = InstrumentSettings {
            response_reference_amplitude_a: 0.6,
            response_fixed_delay_s: 1e-3,
            ..Default::default()
        };
        let s = SpinRotatorSettings::default();
        let reference = SpinRotator::new(&s, &i, InputGuard::UNBOUNDED).unwrap();
        let a_ref = reference.config.reference_amplitude_a;
        assert!(a_ref > 0.0 && reference.state.response_amplitude_a == a_ref);
        for (moved, corrections, transient) in [
            (0.0f32, false, false),
            (5e-4, false, false),
            (-8e-4, false, false),
            (2e-3, true, false),
            (-2.5e-3, true, false),
            (5e-3, true, true),
            (-4e-3, true, true),
        ] {
            let mut sr = reference;
            let a0 = a_ref * (1.0 + moved);
            sr.state.tracker = AmplitudeTrackerState::start(libm::logf(a0), 1e-6, None);
            let acquiring = sr.state;
            sr.config.follow_time_of_flight(&mut sr.state);
            assert_eq!(sr.state, acquiring, "acquiring, {moved}");
            sr.state.mode = Mode::Tracking;
            let before = sr.state;
            sr.config.follow_time_of_flight(&mut sr.state);
            let st = &sr.state;
            assert_eq!(
                st.harmonic_correction != before.harmonic_correction,
                corrections,
                "{moved}"
            );
            assert_eq!(
                st.detector.lag_compensation != before.detector.lag_compensation,
                corrections,
                "{moved}"
            );
            assert_eq!(st.model != before.model, transient, "{moved}");
            if corrections {
                assert!((st.response_amplitude_a / a0 - 1.0).abs() < 1e-6, "{moved}");
            }
            if transient {
                assert!(
                    (st.transient_amplitude_a / a0 - 1.0).abs() < 1e-6,
                    "{moved}"
                );
            }
        }
    }

    /// A tracking period whose statistics are the model's (no response, no envelope, at
    /// either sign of the centre offset, for 16 phases) reads the sample's δ and |P| to
    /// f32's last bits and x̂ = 0 to 1e-9: the fit's solve is refined once (measured
    /// 2026-12-18: δ 6e-8 rad, |P| 6e-8, x̂ 3e-12; the first solve alone leaves δ 1.8e-6
    /// rad, |P| 1.3e-6 and x̂ 2.9e-6 where the lock-in-frame W is near real).
    #[test]
    fn a_model_period_s_fit_is_exact_to_rounding() {
        use crate::response::ResponseSource;
        let (c, a) = (1.0f32, 0.5f32);
        let settings = SpinRotatorSettings {
            response: ResponseSource::None,
            envelope_correction: false,
            ..Default::default()
        };
        for k in 0..16 {
            let delta = k as f32 * core::f32::consts::TAU / 16.0 - 3.0;
            let p = Cf32::from_polar(0.36, delta);
            for offset in [-0.25f32 * a, 0.25 * a] {
                let mut sr = SpinRotator::new(
                    &settings,
                    &InstrumentSettings::default(),
                    InputGuard::UNBOUNDED,
                )
                .unwrap();
                let st = &mut sr.state;
                st.mode = Mode::Tracking;
                st.tracker = AmplitudeTrackerState::start(libm::logf(a), 1e-8, None);
                (st.p_ref, st.p_ref_n, st.c_ref, st.c_ref_n) = (p, 64, c, 16);
                (st.noise_var, st.noise_n) = (1e-8, 32);
                let pending = model_period(&mut sr, c, p, a, offset, 0.0, 0.0);
                sr.config.process_period(&mut sr.state, &pending);
                let r = &sr.state.readout;
                let dd = libm::remainderf(r.phase_rad - delta, core::f32::consts::TAU);
                assert!(dd.abs() < 2e-7, "δ {delta} offset {offset}: {dd}");
                assert!((r.polarisation - 0.36).abs() < 1.2e-7, "{r:?}");
                assert!(r.amplitude_error.abs() < 1e-9, "{r:?}");
            }
        }
    }

    /// An acquisition period run at `1 + x` of a0 (the model's statistics to first order,
    /// `mean + x ∂/∂x`) reads the amplitude error `x` (the detector's error `−x`), to the
    /// linearisation's O(x²) and the detector's own error (measured 2026-12-18: 1.5e-4 off
    /// at x = ±1 %, the slope 1.5 % high; a Newton step's error, which the next corrects).
    #[test]
    fn acquisition_reads_the_amplitude_error() {
        let p = Cf32::from_polar(0.36, 0.4);
        let (c, a) = (1.3f32, 0.5f32);
        for x in [0.01f32, -0.01] {
            let mut sr = controller(0.01);
            let mut pending = model_period(&mut sr, c, p, a, 0.0, 0.0, 0.0);
            let col = sr.state.model.x_column(p, 0.0);
            let hc = sr.state.harmonic_correction;
            pending.averages.c += c * x * col[0];
            for (n, v) in pending.averages.x.iter_mut().enumerate() {
                *v = *v + Cf32::new(c * x * col[2 * n + 1], c * x * col[2 * n + 2]) / hc[n];
            }
            sr.config.process_period(&mut sr.state, &pending);
            let r = &sr.state.readout;
            assert!((r.amplitude_error - x).abs() < 5e-4, "{x}: {r:?}");
            assert_eq!(r.error, -r.amplitude_error);
        }
    }

    /// The polarisation CUSUM's statistic is normalised: with the periods' statistics
    /// noisy as the fit assumes (white in the corrected statistics, as counting noise
    /// before the detector's poles is: σ² per harmonic component, σ²/2 for the level; no
    /// response, so that the corrections do not colour it; a noise correlation of 1.6 in
    /// the configuration and σ²/1.6 in the estimate, so that their product is the noise),
    /// the reference the mean of `n` = 1 or 3 such periods, `v` has mean 1 (an exponential
    /// variable): 4 000 periods each, within 3 of the Monte Carlo's errors (1/√4000 =
    /// 1.6 %, so 4.7 %; measured 1.000 and 0.994; W's variance alone, without C′'s, gave
    /// 1.22). Without a reference, or a noise estimate, there is no test and the CUSUM
    /// stays as it is.
    #[test]
    fn the_polarisation_departure_has_mean_one_without_a_change() {
        let (c, a, sigma) = (1.3f32, 0.5f32, 0.01f32);
        let p = Cf32::from_polar(0.36, 0.4);
        let settings = SpinRotatorSettings {
            response: crate::response::ResponseSource::None,
            ..Default::default()
        };
        let i = InstrumentSettings {
            background_v: 0.2,
            ..Default::default()
        };
        let mut sr = SpinRotator::new(&settings, &i, InputGuard::UNBOUNDED).unwrap();
        sr.config.noise_correlation = 1.6;
        let mut seed = 7u64;
        let mut gauss = || {
            let mut u = || {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((seed >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (x, y) = (u(), u());
            (libm::sqrt(-2.0 * libm::log(x)) * libm::cos(core::f64::consts::TAU * y)) as f32
        };
        let offset = 0.25 * a;
        let clean = model_period(&mut sr, c, p, a, offset, 0.0, 0.0);
        let rot = Cf32::from_polar(1.0, PI * offset / a);
        let o = Offset {
            phase_rad: PI * offset / a,
            history: OffsetHistory::default(),
        };
        let mut noisy = || {
            let mut pending = clean;
            pending.averages.c += sigma / core::f32::consts::SQRT_2 * gauss();
            for x in pending.averages.x.iter_mut() {
                *x = *x + Cf32::new(sigma * gauss(), sigma * gauss());
            }
            pending
        };
        let st0 = {
            let st = &mut sr.state;
            st.mode = Mode::Tracking;
            (st.p_ref, st.c_ref, st.c_ref_n) = (p, c, 16);
            (st.noise_var, st.noise_n) = (sigma * sigma / 1.6, 32);
            *st
        };
        let cfg = sr.config;
        for n in [1u32, 3] {
            let trials = 4000;
            let mut sum = 0.0f64;
            for _ in 0..trials {
                let mut st = st0;
                let mut fitted = || {
                    let h = cfg.corrected(&st, &noisy());
                    let f = cfg.fit(&st, &h, o, c).unwrap();
                    (SpinRotatorConfig::fitted_polarisation(&f, rot).unwrap(), f)
                };
                let mut reference = Cf32::default();
                for _ in 0..n {
                    reference = reference + fitted().0.p.scale(1.0 / n as f32);
                }
                let (q, f) = fitted();
                st.p_ref = reference;
                st.p_ref_n = n;
                sum += cfg.polarisation_departure(&st, &q, &f) as f64;
            }
            let mean = sum / trials as f64;
            assert!(
                (mean - 1.0).abs() < 3.0 / libm::sqrt(trials as f64),
                "n {n}: {mean}"
            );
        }
        // No reference, or no noise estimate: no test.
        let q = PeriodPolarisation {
            p: p.scale(2.0),
            c_prime: c,
            w: p,
        };
        let mut f = PeriodFit {
            c_prime: c,
            w: p,
            ..Default::default()
        };
        for (k, row) in f.covariance_per_noise.iter_mut().enumerate() {
            row[k] = 1.0;
        }
        for (p_ref_n, noise_n) in [(0u32, 32u32), (8, 0)] {
            let mut st = st0;
            (st.p_ref_n, st.noise_n, st.p_ref_cusum) = (p_ref_n, noise_n, 5.0);
            assert!(!cfg.polarisation_changed(&mut st, &q, &f));
            assert_eq!(st.p_ref_cusum, 5.0);
        }
    }

    /// An acquisition period whose 3f dominates (the spin turning three times a period: the
    /// amplitude is 3 a0) jumps the amplitude to a third, and restarts the lock count.
    #[test]
    fn a_dominant_harmonic_jumps_the_amplitude_to_its_fraction() {
        for (n, a) in [(2usize, 1.1f32), (3, 0.9), (4, 0.9)] {
            let mut sr = controller(0.01);
            sr.state.lock_count = 1;
            let mut pending = Pending {
                amplitude_a: a,
                valid: true,
                ..Default::default()
            };
            pending.averages.c = 1.0 + sr.config.background;
            let hc = sr.state.harmonic_correction;
            for (k, (x, hc)) in pending.averages.x.iter_mut().zip(hc).enumerate() {
                let v = if k + 1 == n { 0.3 } else { 0.02 };
                *x = Cf32::new(v, 0.0) / hc;
            }
            sr.config.process_period(&mut sr.state, &pending);
            let want = a / n as f32;
            assert!(
                (sr.state.amplitude_new_a / want - 1.0).abs() < 1e-5,
                "{n}: {}",
                sr.state.amplitude_new_a
            );
            assert_eq!(sr.state.lock_count, 0);
        }
    }

    /// The residual's CUSUM runs only once the noise estimate stands (32 periods): before,
    /// a period whose residual is 1 000 times the noise's neither alarms nor counts; after,
    /// it alarms at once (`v − 2` > 20) and the CUSUM restarts.
    #[test]
    fn the_residual_test_waits_for_the_noise_estimate() {
        let sr = controller(0.01);
        let f = PeriodFit {
            residual: 1000.0 * RESIDUAL_DOF * 1e-6,
            ..Default::default()
        };
        for (noise_n, alarm) in [(1u32, false), (31, false), (32, true)] {
            let mut st = sr.state;
            (st.noise_var, st.noise_n, st.residual_cusum) = (1e-6, noise_n, 3.0);
            assert_eq!(sr.config.model_misfit(&mut st, &f), alarm, "{noise_n}");
            assert_eq!(
                st.residual_cusum,
                if alarm { 0.0 } else { 3.0 },
                "{noise_n}"
            );
        }
        // A residual at the noise: the CUSUM drifts down (v − 2 = −1 a period).
        let mut st = sr.state;
        (st.noise_var, st.noise_n, st.residual_cusum) = (1e-6, 32, 3.0);
        let f = PeriodFit {
            residual: RESIDUAL_DOF * 1e-6,
            ..Default::default()
        };
        assert!(!sr.config.model_misfit(&mut st, &f));
        assert!(
            (st.residual_cusum - 2.0).abs() < 1e-6,
            "{}",
            st.residual_cusum
        );
    }

    /// The references are running means: the level over up to 16 periods, the
    /// polarisation over up to 64.
    #[test]
    fn the_references_are_running_means() {
        let mut st = controller(0.01).state;
        for k in 1..=20 {
            SpinRotatorConfig::update_references(
                &mut st,
                Cf32::new(k as f32, -(k as f32)),
                k as f32,
            );
            // Means of 1…k while k ≤ 16 (level) and ≤ 64 (polarisation).
            let mean = (k as f32 + 1.0) / 2.0;
            if k <= 16 {
                assert!((st.c_ref - mean).abs() < 1e-5, "{k}: {}", st.c_ref);
            }
            assert!(
                (st.p_ref - Cf32::new(mean, -mean)).norm() < 1e-5,
                "{k}: {:?}",
                st.p_ref
            );
        }
        assert_eq!((st.c_ref_n, st.p_ref_n), (16, 20));
    }

    /// The noise estimate, once it stands, is winsorised: a period's χ²/5 counts at most
    /// 9 times the estimate (a period the model does not describe must not inflate it).
    #[test]
    fn the_noise_estimate_is_winsorised_once_it_stands() {
        let mut st = controller(0.01).state;
        (st.noise_var, st.noise_n) = (1e-6, 32);
        SpinRotatorConfig::update_noise(&mut st, 100.0 * RESIDUAL_DOF * 1e-6, 1.0);
        let want = 1e-6 + (9e-6 - 1e-6) / 32.0;
        assert!((st.noise_var / want - 1.0).abs() < 1e-5, "{}", st.noise_var);
        // Before it stands, the running mean takes the period as it is.
        (st.noise_var, st.noise_n) = (1e-6, 3);
        SpinRotatorConfig::update_noise(&mut st, 100.0 * RESIDUAL_DOF * 1e-6, 1.0);
        let want = 1e-6 + (1e-4 - 1e-6) / 4.0;
        assert!((st.noise_var / want - 1.0).abs() < 1e-5, "{}", st.noise_var);
    }

    /// While tracking, |P| is the period's `p` projected on the reference's direction
    /// (linear in the noise: no Rice bias); while acquiring it is |p| whatever the
    /// reference.
    #[test]
    fn tracking_projects_the_polarisation_on_the_reference() {
        let (c, a) = (1.3f32, 0.55f32);
        let p = Cf32::from_polar(0.36, 0.4);
        let turned = Cf32::from_polar(0.36, 0.45);
        // Tracking with the reference 0.05 rad from the period's p, a departure the noise
        // (σ² = 1e-3) does not make a change of the sample (v ≈ 0.1): the reference's x
        // column, and the fit of a period at x = 0 still gives p.
        let mut sr = controller(0.01);
        tracking(&mut sr, turned, c, a, 1e-6, 1e-3);
        let pending = model_period(&mut sr, c, p, a, 0.0, 0.0, 0.0);
        sr.config.process_period(&mut sr.state, &pending);
        let r = sr.state.readout;
        assert!(r.tracking);
        assert!(
            (r.polarisation - 0.36 * libm::cosf(0.05)).abs() < 2e-5,
            "{r:?}"
        );
        assert_eq!(r.statistics.reference_polarisation, turned);
        assert!((r.phase_rad - 0.4).abs() < 5e-5, "{r:?}");
        // Acquiring, with the same reference.
        let mut sr = controller(0.01);
        (sr.state.p_ref, sr.state.p_ref_n) = (turned, 4);
        let pending = model_period(&mut sr, c, p, a, 0.0, 0.0, 0.0);
        sr.config.process_period(&mut sr.state, &pending);
        let r = sr.state.readout;
        assert!(!r.tracking);
        assert!((r.polarisation - 0.36).abs() < 2e-6, "{r:?}");
    }

    /// `cos 2δ` of a zero vector is 0 (no phase: the detector's slope term vanishes), of
    /// others the trigonometric value.
    #[test]
    fn cos_2delta_of_zero_is_zero() {
        assert_eq!(cos_2delta(Cf32::default()), 0.0);
        for k in 0..8 {
            let d = k as f32 * 0.7 - 2.0;
            let got = cos_2delta(Cf32::from_polar(0.3, d));
            assert!((got - libm::cosf(2.0 * d)).abs() < 1e-6, "{d}: {got}");
        }
    }
}
