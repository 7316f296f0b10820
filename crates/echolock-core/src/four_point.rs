//! The four-point (N-point) sequencer (paper §"The 4-Point Measurement", PHYSICS.md §4): it
//! steps the phase-coil current through N points of one rotation period,
//! `I_k = I_base + k·2π/(N Ω)`, waits a settling time after each step (time of flight plus
//! the detector poles), integrates the detector over a dwell, and after the N-th point
//! emits a [`FourPointResult`]: the N mean readings and an on-board least-squares estimate
//! of `A, B, C` in `n(I) = e^{−I²/2σ²}[A cos ΩI + B sin ΩI] + C`, with
//! `P = (A + iB)/(C − background)` (the host refits the means with full uncertainties).
//!
//! One [`FourPointSequencer::step`] per detector sample returns the coil command for the next
//! interval (the crate's timing convention): the sample read at local step `s` of a point has
//! seen `s` intervals of that point's current, so the samples `s ≥ settle_samples` of the
//! `settle_samples + dwell_samples` steps of each point are integrated. Work per step is
//! bounded (a compensated sum; once per set a fixed 3×N product) and nothing is allocated.
//!
//! With an AC-coupled driver (`ac_corner_hz > 0`) the command is pre-emphasised
//! ([`crate::pre_emphasis`]) so the coil holds each current; that needs a set of zero mean
//! current (the default, [`centred_base_current_a`]), otherwise the command would grow set
//! after set, and such settings are refused.

use crate::guard::InputGuard;
use crate::pre_emphasis::{PreEmphasis, PreEmphasisState};
use crate::process::Process;
use crate::response::ResponseModel;
use crate::settings::{SettingError, positive};

/// Largest number of points per set.
pub const MAX_POINTS: usize = 64;

/// `settle_s` value that chooses the settling time from the apparatus response: time of
/// flight plus five time constants of each detector pole.
pub const SETTLE_FROM_RESPONSE: f32 = -1.0;

crate::settings! {
    /// The four-point method's settings (the `[four_point]` section of a configuration).
    pub struct FourPointSettings {
        /// Points per set N (3 … 64).
        points: u32 = 4, "", int(3, 64), restart;
        /// First current of a set (A); `none` (the default) centres the set on zero current,
        /// `−(N−1)/2 · 2π/(N Ω)`, which an AC-coupled driver needs (it cannot hold a
        /// non-zero mean current).
        base_current_a: Option<f32> = None, "A", any, restart;
        /// Wait after each step before integrating (s), or −1 to choose it from the
        /// apparatus response: time of flight plus five time constants of each detector pole
        /// (71 ms for the paper's instrument at 8 meV).
        settle_s: f32 = SETTLE_FROM_RESPONSE, "s", any, restart;
        /// Integration time per point (s).
        dwell_s: f32 = 1.0, "s", positive, restart;
    }
}

/// What the sequencer is told about the instrument: the sample rate, the phase coil's
/// rotation constant and envelope from the calibration, the apparatus response, the
/// detector's background and the coil driver's coupling and range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FourPointInstrument {
    /// Controller sample rate (Hz).
    pub sample_rate_hz: f32,
    /// Phase-coil rotation constant Ω from the calibration (rad/A): the step is 2π/(NΩ).
    pub omega_rad_per_a: f32,
    /// Envelope width σ (A) for the on-board estimate; `f32::INFINITY` for none.
    pub envelope_width_a: f32,
    /// Apparatus response, needed when `settle_s` is [`SETTLE_FROM_RESPONSE`].
    pub response: Option<ResponseModel>,
    /// Detector background (detector units), subtracted from C.
    pub background_v: f32,
    /// Corner of the driver's AC coupling to pre-compensate (Hz; 0: DC-coupled).
    pub ac_corner_hz: f32,
    /// Largest command magnitude the DAC and driver allow (A).
    pub max_command_a: f32,
}

/// The first current of a set centred on zero: `−(N − 1)/2 · 2π/(NΩ)`.
pub fn centred_base_current_a(points: u32, omega_rad_per_a: f32) -> f32 {
    let step = core::f64::consts::TAU / (points as f64 * omega_rad_per_a as f64);
    (-0.5 * (points as f64 - 1.0) * step) as f32
}

impl Default for FourPointInstrument {
    /// The paper's instrument at 8 meV: Ω = 4.273 rad/A, σ = 22.3 A, 1 kHz, the Table I
    /// response, the 0.1 Hz AC coupling compensated.
    fn default() -> Self {
        FourPointInstrument {
            sample_rate_hz: 1000.0,
            omega_rad_per_a: 4.273,
            envelope_width_a: 22.3,
            response: Some(ResponseModel {
                tau_s: 6.328e-3,
                f1_hz: 14.61,
                f2_hz: 84.6,
            }),
            background_v: 0.0,
            ac_corner_hz: 0.1,
            max_command_a: 1.07,
        }
    }
}

/// Coefficients of the sequencer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FourPointConfig {
    points: usize,
    currents_a: [f32; MAX_POINTS],
    /// Rows of the pseudo-inverse transposed: (A, B, C) = Σ pinv[m] · mean_m.
    pinv: [[f32; 3]; MAX_POINTS],
    settle_samples: u32,
    dwell_samples: u32,
    inv_dwell: f32,
    pre: PreEmphasis,
    guard: InputGuard,
    background: f32,
    peak_command_a: f32,
}

/// The result of one set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FourPointResult {
    /// Sets completed so far, this one included (1-based).
    pub set: u32,
    /// Points in the set.
    pub points: u32,
    /// The wanted coil currents (A).
    pub currents_a: [f32; MAX_POINTS],
    /// Mean detector reading at each point (detector units); 0 where a point had no valid
    /// sample.
    pub means: [f32; MAX_POINTS],
    /// On-board A (detector units).
    pub a: f32,
    /// On-board B (detector units).
    pub b: f32,
    /// On-board C (detector units).
    pub c: f32,
    /// On-board |P| = |A + iB|/(C − background).
    pub polarisation: f32,
    /// On-board δ = atan2(B, A) (rad).
    pub phase_rad: f32,
    /// No invalid (NaN or saturated) sample in the set.
    pub valid: bool,
    /// Invalid samples in the set.
    pub invalid_samples: u32,
}

impl Default for FourPointResult {
    fn default() -> Self {
        FourPointResult {
            set: 0,
            points: 0,
            currents_a: [0.0; MAX_POINTS],
            means: [0.0; MAX_POINTS],
            a: 0.0,
            b: 0.0,
            c: 0.0,
            polarisation: 0.0,
            phase_rad: 0.0,
            valid: false,
            invalid_samples: 0,
        }
    }
}

/// Run-time state of the sequencer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FourPointState {
    point: usize,
    tick: u32,
    sum: f32,
    compensation: f32,
    valid_count: u32,
    means: [f32; MAX_POINTS],
    set_invalid: u32,
    point_empty: bool,
    pre: PreEmphasisState,
    sets: u32,
    invalid_samples: u32,
    latest: FourPointResult,
}

impl FourPointConfig {
    /// Validate the settings and derive the coefficients; `guard` is the detector's valid
    /// input range. Every refusal names the setting.
    pub fn new(
        settings: &FourPointSettings,
        instrument: &FourPointInstrument,
        guard: InputGuard,
    ) -> Result<Self, SettingError> {
        settings.validate()?;
        let (s, i) = (settings, instrument);
        positive("sample_rate_hz", i.sample_rate_hz, "must be > 0 (Hz)")?;
        let n = s.points as usize;
        if !(i.omega_rad_per_a.is_finite() && i.omega_rad_per_a != 0.0) {
            return Err(SettingError::new(
                "omega_rad_per_a",
                i.omega_rad_per_a,
                "must be finite and non-zero (rad/A)",
            ));
        }
        if !(i.envelope_width_a > 0.0) {
            return Err(SettingError::new(
                "envelope_width_a",
                i.envelope_width_a,
                "must be > 0 (A), or inf for no envelope",
            ));
        }
        let base_current_a = s
            .base_current_a
            .unwrap_or_else(|| centred_base_current_a(s.points, i.omega_rad_per_a));
        if !base_current_a.is_finite() {
            return Err(SettingError::new(
                "base_current_a",
                base_current_a,
                "must be finite (A)",
            ));
        }
        positive("dwell_s", s.dwell_s, "must be > 0 (s)")?;
        let settle_s = if s.settle_s == SETTLE_FROM_RESPONSE {
            match i.response {
                Some(r) => {
                    r.validate()?;
                    let tc = |f: f32| {
                        if f.is_infinite() {
                            0.0
                        } else {
                            1.0 / (core::f32::consts::TAU * f)
                        }
                    };
                    r.tau_s + 5.0 * (tc(r.f1_hz) + tc(r.f2_hz))
                }
                None => {
                    return Err(SettingError::new(
                        "settle_s",
                        s.settle_s,
                        "-1 (from the apparatus response) needs a response model",
                    ));
                }
            }
        } else if s.settle_s.is_finite() && s.settle_s >= 0.0 {
            s.settle_s
        } else {
            return Err(SettingError::new(
                "settle_s",
                s.settle_s,
                "must be ≥ 0 (s), or -1 to choose it from the apparatus response",
            ));
        };
        // The first usable sample is taken at least one interval after the step.
        let settle_samples = libm::ceilf(settle_s * i.sample_rate_hz - 1e-3).max(1.0);
        let dwell_samples = libm::roundf(s.dwell_s * i.sample_rate_hz);
        if !(dwell_samples >= 1.0) || settle_samples + dwell_samples > 4.0e9 {
            return Err(SettingError::new(
                "dwell_s",
                s.dwell_s,
                "must give between 1 and 4e9 samples per point",
            ));
        }
        if !i.background_v.is_finite() {
            return Err(SettingError::new(
                "background_v",
                i.background_v,
                "must be finite (V)",
            ));
        }
        if guard.min.is_nan() || guard.max.is_nan() || !(guard.max > guard.min) {
            return Err(SettingError::new(
                "input_max",
                guard.max,
                "must be > input_min (detector units)",
            ));
        }
        positive("max_command_a", i.max_command_a, "must be > 0 (A)")?;
        let pre = PreEmphasis::new(i.ac_corner_hz, i.sample_rate_hz)?;

        // Currents, computed in f64 about the set's middle so that a centred set is
        // symmetric.
        let step = core::f64::consts::TAU / (n as f64 * i.omega_rad_per_a as f64);
        let half = 0.5 * (n as f64 - 1.0);
        let mid = base_current_a as f64 + half * step;
        let mut currents_a = [0.0f32; MAX_POINTS];
        for (k, c) in currents_a.iter_mut().take(n).enumerate() {
            *c = (mid + (k as f64 - half) * step) as f32;
        }
        let d = (settle_samples + dwell_samples) as f64;
        if pre.gain() > 0.0 && mid.abs() > 1e-6 * step.abs() {
            return Err(SettingError::new(
                "base_current_a",
                base_current_a,
                "with an AC-coupled driver (ac_corner_hz > 0) the set must average to zero current, or the pre-emphasised command grows without bound: use the centred base −(N−1)/2 · 2π/(NΩ)",
            )
            .with_limit(centred_base_current_a(s.points, i.omega_rad_per_a)));
        }
        // Peak command over a set: z moves linearly within each point.
        let mut z = 0.0f64;
        let mut peak = 0.0f64;
        for &c in currents_a.iter().take(n) {
            let c = c as f64;
            let first = z + c * pre.scale() as f64;
            z += d * pre.gain() as f64 * c;
            let last = z - pre.gain() as f64 * c + c * pre.scale() as f64;
            peak = peak.max(first.abs()).max(last.abs());
        }
        if peak > i.max_command_a as f64 {
            return Err(SettingError::new(
                "base_current_a",
                base_current_a,
                "puts the set's coil command beyond max_command_a (the DAC and driver range)",
            )
            .with_limit(peak as f32));
        }

        // On-board least squares: pinv = (XᵀX)⁻¹Xᵀ in f64, by cofactors.
        let inv_two_s2 = if i.envelope_width_a.is_infinite() {
            0.0
        } else {
            0.5 / (i.envelope_width_a as f64 * i.envelope_width_a as f64)
        };
        let mut rows = [[0.0f64; 3]; MAX_POINTS];
        let mut g = [[0.0f64; 3]; 3];
        for (row, &c) in rows.iter_mut().zip(currents_a.iter()).take(n) {
            let x = c as f64;
            let w = libm::exp(-x * x * inv_two_s2);
            let ph = i.omega_rad_per_a as f64 * x;
            *row = [w * libm::cos(ph), w * libm::sin(ph), 1.0];
            for j in 0..3 {
                for k in 0..3 {
                    g[j][k] += row[j] * row[k];
                }
            }
        }
        let cof = |r0: usize, r1: usize, c0: usize, c1: usize| {
            g[r0][c0] * g[r1][c1] - g[r0][c1] * g[r1][c0]
        };
        let adj = [
            [cof(1, 2, 1, 2), -cof(0, 2, 1, 2), cof(0, 1, 1, 2)],
            [-cof(1, 2, 0, 2), cof(0, 2, 0, 2), -cof(0, 1, 0, 2)],
            [cof(1, 2, 0, 1), -cof(0, 2, 0, 1), cof(0, 1, 0, 1)],
        ];
        let det = g[0][0] * adj[0][0] + g[0][1] * adj[1][0] + g[0][2] * adj[2][0];
        let scale = g[0][0] * g[1][1] * g[2][2];
        if !(det > 1e-9 * scale) {
            return Err(SettingError::new(
                "omega_rad_per_a",
                i.omega_rad_per_a,
                "gives currents that do not determine A, B and C (singular set)",
            ));
        }
        let mut pinv = [[0.0f32; 3]; MAX_POINTS];
        for (p, row) in pinv.iter_mut().zip(rows.iter()).take(n) {
            for (j, v) in p.iter_mut().enumerate() {
                *v = ((0..3).map(|k| adj[j][k] * row[k]).sum::<f64>() / det) as f32;
            }
        }
        Ok(FourPointConfig {
            points: n,
            currents_a,
            pinv,
            settle_samples: settle_samples as u32,
            dwell_samples: dwell_samples as u32,
            inv_dwell: 1.0 / dwell_samples,
            pre,
            guard,
            background: i.background_v,
            peak_command_a: peak as f32,
        })
    }

    /// Points per set.
    pub fn points(&self) -> usize {
        self.points
    }

    /// The wanted currents of a set (A).
    pub fn currents_a(&self) -> &[f32] {
        &self.currents_a[..self.points]
    }

    /// Samples waited after each step.
    pub fn settle_samples(&self) -> u32 {
        self.settle_samples
    }

    /// Samples integrated per point.
    pub fn dwell_samples(&self) -> u32 {
        self.dwell_samples
    }

    /// Samples per set: N · (settle + dwell).
    pub fn samples_per_set(&self) -> u64 {
        self.points as u64 * (self.settle_samples + self.dwell_samples) as u64
    }

    /// Largest command magnitude over a set (A).
    pub fn peak_command_a(&self) -> f32 {
        self.peak_command_a
    }
}

impl Process<f32, f32, FourPointState> for FourPointConfig {
    /// One sample: see [`FourPointSequencer::step`].
    #[inline]
    fn process(&self, st: &mut FourPointState, y: f32) -> f32 {
        let j = st.point;
        if st.tick >= self.settle_samples {
            if self.guard.is_valid(y) {
                // Kahan-compensated sum: the mean stays exact to f32 rounding for any dwell.
                let t = y - st.compensation;
                let s = st.sum + t;
                st.compensation = (s - st.sum) - t;
                st.sum = s;
                st.valid_count += 1;
            } else {
                st.invalid_samples = st.invalid_samples.saturating_add(1);
                st.set_invalid = st.set_invalid.saturating_add(1);
            }
        }
        let command = self.pre.process(&mut st.pre, self.currents_a[j]);
        st.tick += 1;
        if st.tick == self.settle_samples + self.dwell_samples {
            if st.valid_count > 0 {
                st.means[j] = st.sum / st.valid_count as f32;
            } else {
                st.means[j] = 0.0;
                st.point_empty = true;
            }
            st.sum = 0.0;
            st.compensation = 0.0;
            st.valid_count = 0;
            st.tick = 0;
            st.point += 1;
            if st.point == self.points {
                self.finish_set(st);
                st.point = 0;
            }
        }
        command
    }
}

impl FourPointConfig {
    fn finish_set(&self, st: &mut FourPointState) {
        st.sets = st.sets.saturating_add(1);
        let r = &mut st.latest;
        r.set = st.sets;
        r.points = self.points as u32;
        r.currents_a = self.currents_a;
        r.means = st.means;
        r.invalid_samples = st.set_invalid;
        r.valid = st.set_invalid == 0 && !st.point_empty;
        let (mut a, mut b, mut c) = (0.0f32, 0.0f32, 0.0f32);
        for (p, &m) in self.pinv.iter().zip(st.means.iter()).take(self.points) {
            a += p[0] * m;
            b += p[1] * m;
            c += p[2] * m;
        }
        r.a = a;
        r.b = b;
        r.c = c;
        let cp = c - self.background;
        let mag = libm::sqrtf(a * a + b * b);
        r.polarisation = if cp != 0.0 {
            mag / libm::fabsf(cp)
        } else {
            0.0
        };
        if !r.polarisation.is_finite() {
            r.polarisation = 0.0;
            r.valid = false;
        }
        r.phase_rad = libm::atan2f(b, a);
        st.set_invalid = 0;
        st.point_empty = false;
    }
}

impl FourPointState {
    /// The initial state: about to command the first point of the first set.
    pub fn new() -> Self {
        FourPointState {
            point: 0,
            tick: 0,
            sum: 0.0,
            compensation: 0.0,
            valid_count: 0,
            means: [0.0; MAX_POINTS],
            set_invalid: 0,
            point_empty: false,
            pre: PreEmphasisState::default(),
            sets: 0,
            invalid_samples: 0,
            latest: FourPointResult::default(),
        }
    }
}

impl Default for FourPointState {
    fn default() -> Self {
        Self::new()
    }
}

/// The four-point sequencer: configuration plus state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FourPointSequencer {
    /// Coefficients.
    pub config: FourPointConfig,
    /// Run-time state.
    pub state: FourPointState,
}

impl FourPointSequencer {
    /// A sequencer about to start its first set (see [`FourPointConfig::new`]).
    pub fn new(
        settings: &FourPointSettings,
        instrument: &FourPointInstrument,
        guard: InputGuard,
    ) -> Result<Self, SettingError> {
        Ok(FourPointSequencer {
            config: FourPointConfig::new(settings, instrument, guard)?,
            state: FourPointState::new(),
        })
    }

    /// Process one detector sample (taken at the start of the current sample interval) and
    /// return the coil current to command over that interval (A).
    #[inline]
    pub fn step(&mut self, detector_sample: f32) -> f32 {
        self.config.process(&mut self.state, detector_sample)
    }

    /// Sets completed so far.
    pub fn completed_sets(&self) -> u32 {
        self.state.sets
    }

    /// The latest set's result (set 0: none yet).
    pub fn latest(&self) -> &FourPointResult {
        &self.state.latest
    }

    /// Invalid samples so far.
    pub fn invalid_samples(&self) -> u32 {
        self.state.invalid_samples
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ideal(omega: f32) -> (FourPointSettings, FourPointInstrument) {
        (
            FourPointSettings {
                settle_s: 0.03,
                dwell_s: 0.2,
                ..Default::default()
            },
            FourPointInstrument {
                omega_rad_per_a: omega,
                envelope_width_a: f32::INFINITY,
                response: None,
                ac_corner_hz: 0.0,
                ..Default::default()
            },
        )
    }

    fn sequencer(s: &(FourPointSettings, FourPointInstrument)) -> FourPointSequencer {
        FourPointSequencer::new(&s.0, &s.1, InputGuard::UNBOUNDED).unwrap()
    }

    /// A first-order lag of time constant 3 ms on an ideal instrument: the sample read at
    /// the start of interval k has seen the commands of intervals < k.
    fn run(seq: &mut FourPointSequencer, omega: f32, p: f32, delta: f32, samples: usize) -> usize {
        let mut y = 1.0f32;
        let mut x = 1.0f32;
        let mut results = 0;
        let a = 1.0 - libm::expf(-1.0 / 3.0);
        for _ in 0..samples {
            let before = seq.completed_sets();
            let i = seq.step(y);
            let target = 1.0 + p * libm::cosf(omega * i - delta);
            x += a * (target - x);
            y = x;
            if seq.completed_sets() != before {
                results += 1;
            }
        }
        results
    }

    #[test]
    fn measures_polarisation_and_phase_on_an_ideal_instrument() {
        let omega = 4.273;
        let s = ideal(omega);
        for k in 0..12 {
            let delta = -3.0 + k as f32 * 0.5;
            let mut seq = sequencer(&s);
            let n = run(&mut seq, omega, 0.36, delta, 5 * 4 * 230);
            assert_eq!(n, 5);
            let r = seq.latest();
            assert!(r.valid && r.set == 5 && r.points == 4);
            assert!((r.polarisation - 0.36).abs() < 1e-4, "{}", r.polarisation);
            let d = libm::remainderf(r.phase_rad - delta, core::f32::consts::TAU);
            assert!(d.abs() < 2e-4, "δ={delta}: {}", r.phase_rad);
            assert!((r.c - 1.0).abs() < 1e-4);
        }
    }

    #[test]
    fn timing_settle_and_dwell_in_samples() {
        let c = FourPointConfig::new(
            &FourPointSettings::default(),
            &FourPointInstrument::default(),
            InputGuard::UNBOUNDED,
        )
        .unwrap();
        // τ + 5(1/2πf1 + 1/2πf2) = 6.328 + 5(10.894 + 1.881) ms = 70.2 ms → 71 samples.
        assert_eq!(c.settle_samples(), 71);
        assert_eq!(c.dwell_samples(), 1000);
        assert_eq!(c.samples_per_set(), 4 * 1071);
        // A centred set: −3/8, −1/8, 1/8, 3/8 of a period.
        let period = core::f32::consts::TAU / 4.273;
        let cur = c.currents_a();
        assert!((cur[0] + 0.375 * period).abs() < 1e-6 && (cur[3] - 0.375 * period).abs() < 1e-6);
        assert!((cur[0] + cur[3]).abs() < 1e-7 && (cur[1] + cur[2]).abs() < 1e-7);
        // With the AC compensation, the peak command stays within the DAC range.
        assert!(c.peak_command_a() < 1.07 && c.peak_command_a() > 0.55);
    }

    #[test]
    fn refuses_bad_settings_by_name() {
        let s = FourPointSettings::default();
        let i = FourPointInstrument::default();
        let g = InputGuard::UNBOUNDED;
        let cases: [(FourPointSettings, FourPointInstrument, InputGuard, &str); 10] = [
            (FourPointSettings { points: 2, ..s }, i, g, "points"),
            (FourPointSettings { points: 65, ..s }, i, g, "points"),
            (FourPointSettings { dwell_s: 0.0, ..s }, i, g, "dwell_s"),
            (
                FourPointSettings {
                    settle_s: -2.0,
                    ..s
                },
                i,
                g,
                "settle_s",
            ),
            (
                s,
                FourPointInstrument {
                    response: None,
                    ..i
                },
                g,
                "settle_s",
            ),
            (
                s,
                FourPointInstrument {
                    omega_rad_per_a: f32::NAN,
                    ..i
                },
                g,
                "omega_rad_per_a",
            ),
            (
                s,
                FourPointInstrument {
                    envelope_width_a: 0.0,
                    ..i
                },
                g,
                "envelope_width_a",
            ),
            // Not centred with an AC-coupled driver.
            (
                FourPointSettings {
                    base_current_a: Some(0.0),
                    ..s
                },
                i,
                g,
                "base_current_a",
            ),
            // Beyond the DAC range.
            (
                s,
                FourPointInstrument {
                    max_command_a: 0.5,
                    ..i
                },
                g,
                "base_current_a",
            ),
            (
                s,
                i,
                InputGuard {
                    min: 0.0,
                    max: f32::NEG_INFINITY,
                },
                "input_max",
            ),
        ];
        for (settings, instrument, guard, name) in cases {
            let e = FourPointConfig::new(&settings, &instrument, guard).unwrap_err();
            assert_eq!(e.setting, name, "{e}");
        }
        // DC-coupled, any base is fine.
        let dc = FourPointInstrument {
            ac_corner_hz: 0.0,
            max_command_a: 5.0,
            ..i
        };
        let base = FourPointSettings {
            base_current_a: Some(0.0),
            ..s
        };
        assert!(FourPointConfig::new(&base, &dc, g).is_ok());
    }

    #[test]
    fn invalid_samples_mark_the_set_and_never_poison_it() {
        let omega = 4.273;
        let (s, i) = ideal(omega);
        let mut seq = FourPointSequencer::new(&s, &i, InputGuard { min: 0.0, max: 5.0 }).unwrap();
        let mut y = 1.0f32;
        let mut k = 0usize;
        let mut invalid_sets = 0;
        let mut last = 0;
        while seq.completed_sets() < 4 {
            let i = seq.step(y);
            y = 1.0 + 0.3 * libm::cosf(omega * i - 0.2);
            if seq.completed_sets() == 1 && k % 97 == 0 {
                y = f32::NAN;
            }
            if seq.completed_sets() == 2 && k % 89 == 0 {
                y = 9.0;
            }
            k += 1;
            if seq.completed_sets() != last {
                last = seq.completed_sets();
                let r = seq.latest();
                assert!(r.polarisation.is_finite() && r.phase_rad.is_finite());
                if !r.valid {
                    invalid_sets += 1;
                    assert!(r.invalid_samples > 0);
                }
                assert!((r.polarisation - 0.3).abs() < 2e-3, "{r:?}");
            }
        }
        assert_eq!(invalid_sets, 2);
        assert!(seq.invalid_samples() > 10);
    }
}
