//! The spin-rotator's work per sample: the drive's tick and command, the input guard, the
//! lock-in references and products, and at a period's last sample the period's averages,
//! which wait for their processing ([`super::period`]).

use super::config::SpinRotatorConfig;
use super::state::{Pending, PeriodAverages, SpinRotatorState};
use crate::complex::Cf32;
use crate::lockin::LockinAveraging;
use crate::process::Process;
use crate::sawtooth::SawtoothTick;
use crate::trig::sin_cos_turns;

impl Process<f32, f32, SpinRotatorState> for SpinRotatorConfig {
    /// One detector sample (taken at the start of the current sample interval) in, the coil
    /// current to command over that interval out (A).
    #[inline]
    fn process(&self, st: &mut SpinRotatorState, y: f32) -> f32 {
        let tick = self.next_tick(st);
        self.analyse(st, &tick, y);
        self.drive.process(
            &mut st.drive,
            (tick, st.period_amplitude_a, st.period_offset_a),
        )
    }
}

impl SpinRotatorConfig {
    /// The drive's next tick, latching the amplitude and the centre offset at the start of
    /// a period: while tracking the offset changes sign every `centre_offset_periods`
    /// periods, `±centre_offset_rel · a`, within the drive's range (`a + |c|` at most the
    /// peak whose command fits `max_amplitude_a`, less what the AC pre-emphasis adds for an
    /// offset held that long); while acquiring it is 0.
    #[inline]
    fn next_tick(&self, st: &mut SpinRotatorState) -> SawtoothTick {
        let tick = self.drive.tick(&mut st.drive);
        if tick.period_start {
            let a = st.amplitude_a;
            // The sign's pattern starts with half a block (⌊M/2⌋ periods of −c, then M of +c,
            // M of −c, …), so that the AC pre-emphasis's integral of the offset swings
            // symmetrically about where it started, by ±⌈M/2⌉ N g |c|.
            let (c, since) = if st.offset_on {
                let m = self.centre_offset_periods;
                let q = st.offset_period + m - m / 2;
                st.offset_period = (st.offset_period + 1) % (2 * m);
                let magnitude = self.centre_offset_magnitude_a(a);
                let c = if (q / m) % 2 == 1 {
                    magnitude
                } else {
                    -magnitude
                };
                (c, q % m)
            } else {
                st.offset_period = 0;
                (0.0, 0)
            };
            // The periods of the other sign differ by 2c (the offset's magnitude changes only
            // slowly, with the amplitude).
            st.period_offset_flip_a = 2.0 * c;
            st.period_since_flip = since;
            st.period_offset_change_a = c - st.period_offset_a;
            st.period_amplitude_change_a = a - st.period_amplitude_a;
            st.period_amplitude_a = a;
            st.period_offset_a = c;
        }
        tick
    }

    /// The centre offset's magnitude while tracking at amplitude `a`: `centre_offset_rel · a`
    /// within the drive's range (0 if the offset does not alternate).
    pub(super) fn centre_offset_magnitude_a(&self, a: f32) -> f32 {
        if self.alternates_offset {
            (self.centre_offset_rel * a)
                .min((self.peak_limit_a - a).max(0.0) * self.offset_headroom)
        } else {
            0.0
        }
    }

    /// See [`super::SpinRotator::plan`].
    pub fn plan(
        &self,
        st: &mut SpinRotatorState,
        ticks: &mut [SawtoothTick],
        commands: &mut [f32],
    ) -> usize {
        let n = ticks.len().min(commands.len());
        for i in 0..n {
            let tick = self.next_tick(st);
            commands[i] = self.drive.process(
                &mut st.drive,
                (tick, st.period_amplitude_a, st.period_offset_a),
            );
            ticks[i] = tick;
            if tick.period_end {
                return i + 1;
            }
        }
        n
    }

    /// See [`super::SpinRotator::absorb`].
    pub fn absorb(&self, st: &mut SpinRotatorState, ticks: &[SawtoothTick], samples: &[f32]) {
        for (tick, &y) in ticks.iter().zip(samples) {
            self.analyse(st, tick, y);
        }
    }

    /// The analysis of one detector sample read at `tick`: guard, lock-ins, and at the end
    /// of a period its averages.
    #[inline]
    fn analyse(&self, st: &mut SpinRotatorState, tick: &SawtoothTick, y: f32) {
        let v = self.guarded(st, y);
        let (s1, c1) = self.reference(st, tick);
        let s2 = 2.0 * s1 * c1;
        let c2 = c1 * c1 - s1 * s1;
        let (s3, c3) = (s2 * c1 + c2 * s1, c2 * c1 - s2 * s1);
        let (s4, c4) = (2.0 * s2 * c2, c2 * c2 - s2 * s2);
        let d = v - st.dc_estimate;
        let end = tick.period_end;
        let [l1, l2, l3, l4] = &mut st.lockin;
        let o1 = self.lockin.process(l1, (d, (s1, c1), end));
        let o2 = self.lockin.process(l2, (d, (s2, c2), end));
        let o3 = self.lockin.process(l3, (d, (s3, c3), end));
        let o4 = self.lockin.process(l4, (d, (s4, c4), end));
        let dc_mean = match self.averaging {
            LockinAveraging::Period(pa) => pa.process(&mut st.dc, (d, end)),
            LockinAveraging::Lowpass(lp) => {
                // The low-pass outputs are averaged over each period before use: their ripple
                // at f, 2f, … averages out exactly, and the error computed from the averages
                // has no ripple-product bias (averaging the error of rippling outputs would).
                let dev = lp.process(&mut st.dc_lowpass, d);
                if let (Some(x1), Some(x2), Some(x3), Some(x4)) = (o1, o2, o3, o4) {
                    let l = &mut st.lp_sums;
                    l[0] += dev;
                    l[1] += x1.re;
                    l[2] += x1.im;
                    l[3] += x2.re;
                    l[4] += x2.im;
                    l[5] += x3.re;
                    l[6] += x3.im;
                    l[7] += x4.re;
                    l[8] += x4.im;
                }
                None
            }
        };
        if end {
            self.end_period(st, dc_mean);
        }
    }

    /// At a period's last sample: its averages become the pending period, after the
    /// processing of the one before if it has not run yet; the amplitude the processed
    /// period asked for is taken for the next period.
    #[inline]
    fn end_period(&self, st: &mut SpinRotatorState, dc_mean: Option<f32>) {
        let (averages, valid) = self.period_averages(st, dc_mean);
        if let Some(p) = st.pending.take() {
            self.process_period(st, &p);
        }
        st.amplitude_a = st.amplitude_new_a;
        st.offset_on = st.offset_on_new;
        st.pending = Some(Pending {
            averages,
            valid,
            amplitude_a: st.period_amplitude_a,
            offset_a: st.period_offset_a,
            offset_change_a: st.period_offset_change_a,
            amplitude_change_a: st.period_amplitude_change_a,
            offset_flip_a: st.period_offset_flip_a,
            periods_since_flip: st.period_since_flip,
        });
    }

    /// The period's averages and whether every sample of it was valid; moves the DC
    /// estimate to the period's mean.
    fn period_averages(
        &self,
        st: &mut SpinRotatorState,
        dc_mean: Option<f32>,
    ) -> (PeriodAverages, bool) {
        let n = self.inv_n;
        let p = match self.averaging {
            LockinAveraging::Period(_) => PeriodAverages {
                c: st.dc_estimate + dc_mean.unwrap_or(f32::NAN),
                x: st.lockin.map(|l| l.output),
            },
            LockinAveraging::Lowpass(_) => {
                let l = &st.lp_sums;
                let z = |k: usize| Cf32::new(l[k] * n, l[k + 1] * n);
                let p = PeriodAverages {
                    c: st.dc_estimate + l[0] * n,
                    x: [z(1), z(3), z(5), z(7)],
                };
                st.lp_sums = [0.0; 9];
                p
            }
        };
        let valid = !st.period_invalid && p.c.is_finite() && p.x.iter().all(|x| x.is_finite());
        st.period_invalid = false;
        if valid {
            // In low-pass mode the DC low-pass holds the deviation from the DC estimate,
            // which moves; keep the low-pass C lane consistent when the estimate changes.
            if let LockinAveraging::Lowpass(_) = self.averaging {
                st.dc_lowpass.y -= p.c - st.dc_estimate;
            }
            st.dc_estimate = p.c;
        }
        (p, valid)
    }

    /// The sample itself if the guard passes it; otherwise the current DC estimate, with the
    /// sample counted as invalid and its period marked.
    #[inline]
    fn guarded(&self, st: &mut SpinRotatorState, y: f32) -> f32 {
        if !st.initialised {
            // First sample ever: take it as the DC estimate if it is usable.
            if self.guard.is_valid(y) {
                st.dc_estimate = y;
                st.initialised = true;
            }
        }
        if self.guard.is_valid(y) {
            y
        } else {
            st.readout.invalid_samples = st.readout.invalid_samples.saturating_add(1);
            st.period_invalid = true;
            st.dc_estimate
        }
    }

    /// The lock-in reference `(sin ψ, cos ψ)`, `ψ = π(2x − 1)` for the tick's phase `x` in
    /// turns: exact (polynomial) at the start of each period and every 32 samples,
    /// otherwise by rotating the previous sample's reference by the phase step (4
    /// multiplications instead of a polynomial; the rounding error grows to at most ~2e-6
    /// before the next resynchronisation).
    #[inline]
    fn reference(&self, st: &mut SpinRotatorState, tick: &SawtoothTick) -> (f32, f32) {
        let r = if tick.period_start || st.ref_age >= 31 {
            st.ref_age = 0;
            sin_cos_turns(tick.turns - 0.5)
        } else {
            st.ref_age += 1;
            let (s, c) = st.reference;
            (
                s * self.ref_cos + c * self.ref_sin,
                c * self.ref_cos - s * self.ref_sin,
            )
        };
        st.reference = r;
        r
    }
}
