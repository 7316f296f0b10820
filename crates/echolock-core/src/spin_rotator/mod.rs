//! The spin-rotator controller (paper `fig:blockdiagram`, `fig:modelfirstlevel`):
//! a sawtooth drive of the phase coil whose amplitude is held at one spin rotation per period
//! by an estimator of the perfect amplitude a0 from the detector's harmonics, and a
//! continuous read-out of |P|, δ and C from the DC level and the 1f–4f lock-ins.
//!
//! One [`SpinRotator::step`] per detector sample returns the coil command for the next sample
//! interval; the work per sample is bounded (the lock-ins), and the work of a period's end
//! can run outside the sample interrupt ([`SpinRotator::finish_period`]); nothing is
//! allocated.
//!
//! # The loop
//!
//! The amplitude is the estimate of a0: `a = e^θ̂` with `θ̂` the estimate of `ln a0`.
//!
//! * **Acquisition**: each period's error from the error detector
//!   ([`crate::error_detector`], the universal curve: `x̂` from anywhere in `0 < a < 2 a0`)
//!   gives `z = ln a − ln(1 + x̂)`, and `θ̂ ← θ̂ + g (z − θ̂)` with `g = 2π B_acq / f` (a
//!   damped Newton step). When the n-th harmonic dominates the first (the spin turns n
//!   times per period, as after a large beam-energy step), `θ̂ = ln(a/n)` at once. After
//!   `lock_periods` periods in a row within `lock_tolerance` the tracking estimator takes
//!   over, starting from the acquisition's estimate.
//! * **Tracking**: each period's amplitude error `x̂` by least squares from all its
//!   statistics, DC and 1f–4f ([`crate::amplitude_estimate`], linear in the period's noise,
//!   with its variance `R` from the measured noise), is a measurement `z = ln a − x̂` of
//!   `ln a0` for a Kalman filter ([`crate::amplitude_tracker`]). Its gain follows the
//!   information: fast at high |P|, slow and steady at low |P|, frozen as |P| → 0, with no
//!   threshold. A CUSUM test of the innovations returns the loop to acquisition at once when
//!   they stop being consistent with the model (a beam-energy step).
//! * **Lock** is the estimator's own state: tracking, the estimate's standard deviation at
//!   most `lock_uncertainty_rel`, the period's amplitude within 1 % of it, and not holding.
//!   **Hold** (reported, nothing is switched) is a period whose measurement carries less
//!   than 1 % of the information the estimate already has. A CUSUM of the fits' residuals
//!   returns the loop to acquisition when the model no longer fits (an amplitude two
//!   rotations off); a CUSUM of the periods' polarisation restarts its reference when the
//!   sample changes. No period is dropped because of its own |P|.
//!
//! The update from period `k` sets the amplitude of period `k + 2`: the processing of a
//! period may run any time before the end of the next one, on the board in its main loop,
//! with results that do not depend on when it ran.
//!
//! # The centre offset
//!
//! How much a calibration-free measurement learns about |P| and δ depends on the spin phase
//! at the ramp's centre, `δ − φ` (docs/physics-notes.md §1). While tracking, the controller
//! offsets the sawtooth's centre by `±c = ±centre_offset_rel · a`, the sign changing every
//! `centre_offset_periods` periods (an AC-coupled driver cannot hold a constant offset),
//! within the drive's range with the L/R overshoot and what the AC pre-emphasis adds for the
//! held offset (`a + |c|` at most the peak whose command fits `max_amplitude_a`): alternating
//! ±π/4 keeps ≥ 98 % of the best information for every δ. The model of the statistics
//! includes the offset and the transient a change of it leaves in the detector's response,
//! so the read-out is referred to the sample; the transient's information is caught only in
//! part by a period's statistics, which is why the sign is held for 4 periods by default
//! (docs/physics-notes.md §2b). Low-pass lock-ins do not alternate (they would mix the two
//! signs' periods).
//!
//! # The read-out
//!
//! Each period reports its |P|, δ (corrected for the prior amplitude error) for plots, and
//! its statistics for the window read-out ([`crate::window`]), which forms |P| and δ from a
//! whole window at once with the window's common amplitude error estimated from the same
//! data; the magnitude is taken once.
//!
//! # Where things are
//!
//! [`settings`] (the settings, each defined once), [`config`] (the coefficients derived
//! from them), [`state`] (what changes as it runs), `sample` (the work per sample) and
//! `period` (the work at each period's end, in named steps).
//!
//! # AC-coupled drivers
//!
//! The paper's current amplifier is AC-coupled (its input capacitor). A high-pass of corner
//! `f_c` bends the sawtooth ("curved sawtooth", `fig:inputoutputreal`), which makes the spin
//! rotate unevenly within a period. With `ac_corner_hz > 0` the command is pre-emphasised,
//! `u = d + z`, `z ← z + (1 − e^{−2π f_c Δt}) d`, so that the high-pass output is exactly the
//! staircase `d` (any initial mismatch decays with the high-pass time constant).
//!
//! # The coil's L/R
//!
//! The coil current lags the command with the coil's L/R time constant; at the flyback that
//! smears a full reversal over ~L/R, which biases the harmonics (|P| by +0.1 %, δ by
//! −0.5 mrad for the default 20 µs coil at 1 kHz). With `coil_time_constant_s > 0` the drive
//! inverts the lag exactly at the sample level ([`crate::coil_lag`]).

pub mod config;
mod period;
mod sample;
pub mod settings;
pub mod state;

pub use config::SpinRotatorConfig;
pub use settings::{Averaging, InstrumentSettings, SpinRotatorSettings};
pub use state::{Readout, SpinRotatorState};

use crate::guard::InputGuard;
use crate::process::Process;
use crate::sawtooth::SawtoothTick;
use crate::settings::SettingError;

/// The spin-rotator: configuration plus state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpinRotator {
    /// Coefficients.
    pub config: SpinRotatorConfig,
    /// Run-time state.
    pub state: SpinRotatorState,
}

impl SpinRotator {
    /// A controller in its initial state (see [`SpinRotatorConfig::new`]).
    pub fn new(
        settings: &SpinRotatorSettings,
        instrument: &InstrumentSettings,
        guard: InputGuard,
    ) -> Result<Self, SettingError> {
        let config = SpinRotatorConfig::new(settings, instrument, guard)?;
        Ok(SpinRotator {
            config,
            state: SpinRotatorState::new(&config),
        })
    }

    /// Process one detector sample (taken at the start of the current sample interval) and
    /// return the coil current to command over that interval (A).
    #[inline]
    pub fn step(&mut self, detector_sample: f32) -> f32 {
        self.config.process(&mut self.state, detector_sample)
    }

    /// Block processing, for a host that runs the instrument a period at a time (the
    /// simulator): the commands of the coming samples up to and including the end of the
    /// current period (at most `commands.len()`), with their ticks; returns how many. Within
    /// a period the commands do not depend on the detector (the amplitude is latched at the
    /// period's start), so `plan` then [`Self::absorb`] of the samples read at those ticks is
    /// bit for bit the same as [`Self::step`] sample by sample. The sample read at tick `k`
    /// is the detector at the end of interval `k − 1`.
    pub fn plan(&mut self, ticks: &mut [SawtoothTick], commands: &mut [f32]) -> usize {
        self.config.plan(&mut self.state, ticks, commands)
    }

    /// The detector samples read at the ticks of the last [`Self::plan`].
    pub fn absorb(&mut self, ticks: &[SawtoothTick], samples: &[f32]) {
        self.config.absorb(&mut self.state, ticks, samples)
    }

    /// Latest read-outs (those of the last period processed).
    pub fn readout(&self) -> &Readout {
        &self.state.readout
    }

    /// Process the period that has ended, if it is still pending: the work of a period's end
    /// (the estimator, the read-out), which a board runs outside the sample interrupt. If it
    /// is not called, [`Self::step`] does it at the end of the next period; the results are
    /// the same either way, since a period's update takes effect at the start of the period
    /// after next. Returns whether there was a period to process.
    pub fn finish_period(&mut self) -> bool {
        match self.state.pending.take() {
            Some(p) => {
                self.config.process_period(&mut self.state, &p);
                true
            }
            None => false,
        }
    }

    /// Whether a period's end waits for [`Self::finish_period`].
    pub fn period_pending(&self) -> bool {
        self.state.pending.is_some()
    }

    /// The ramp-centre phase magnitude `|φ| = π|c|/a` (rad) the controller alternates while
    /// tracking at amplitude `amplitude_a` (0 when it does not offset).
    pub fn centre_phase_rad(&self, amplitude_a: f32) -> f32 {
        core::f32::consts::PI * self.config.centre_offset_magnitude_a(amplitude_a) / amplitude_a
    }

    /// The factor to multiply a polarisation estimated from the statistics by to report it
    /// as the read-out does (1 unless `correct_readout` is off).
    pub fn readout_referral(&self) -> crate::complex::Cf32 {
        self.config.readout_referral(&self.state)
    }

    /// The statistics' model of the last period processed (for [`crate::window::Window`]).
    pub fn model(&self) -> &crate::sawtooth_model::SawtoothModel {
        self.state.model()
    }

    /// Take new coefficients but keep the run-time state (amplitude, lock, averages): for
    /// settings that do not change the sampling (gains, thresholds, response model; see
    /// [`SpinRotatorSettings::needs_restart`]). The state's corrections are refreshed from
    /// `config`.
    pub fn retune(&mut self, config: SpinRotatorConfig) {
        self.config = config;
        self.state.take_corrections(&config);
        config.follow_time_of_flight(&mut self.state);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::response::ResponseSource;

    /// No response model and no envelope: the ideal instrument's controller.
    fn ideal_settings() -> SpinRotatorSettings {
        SpinRotatorSettings {
            response: ResponseSource::None,
            envelope_correction: false,
            ..Default::default()
        }
    }

    /// A controller for `settings` on the default instrument, with unbounded input.
    fn controller(settings: &SpinRotatorSettings) -> SpinRotator {
        SpinRotator::new(
            settings,
            &InstrumentSettings::default(),
            InputGuard::UNBOUNDED,
        )
        .unwrap()
    }

    fn config_error(
        settings: &SpinRotatorSettings,
        instrument: &InstrumentSettings,
    ) -> SettingError {
        SpinRotatorConfig::new(settings, instrument, InputGuard::UNBOUNDED).unwrap_err()
    }

    /// Ideal instrument (no delay, no poles): the sample taken at the end of an interval sees
    /// the ramp there, `y = C (1 + P cos(Ω0 I − δ))` with `I` half a step above the command.
    fn ideal_sample(sr: &SpinRotator, command_a: f32, omega: f32, p: f32, delta: f32) -> f32 {
        let half_step = sr.readout().amplitude_a / sr.config.samples_per_period();
        1.0 + p * libm::cosf(omega * (command_a + half_step) - delta)
    }

    fn run_ideal(settings: &SpinRotatorSettings, a0: f32, delta: f32, samples: usize) -> Readout {
        let mut sr = controller(settings);
        let omega = core::f32::consts::PI / a0;
        let mut y = 1.0;
        for _ in 0..samples {
            let i = sr.step(y);
            y = ideal_sample(&sr, i, omega, 0.36, delta);
        }
        *sr.readout()
    }

    /// `plan` + `absorb` a period at a time is `step` sample by sample, bit for bit, through
    /// acquisition, lock and tracking (an instrument with one sample of memory and a
    /// deterministic "noise" so that every branch is exercised).
    #[test]
    fn block_processing_is_step_bit_for_bit() {
        let s = SpinRotatorSettings {
            initial_amplitude_a: 0.3,
            ..Default::default()
        };
        let omega = core::f32::consts::PI / 0.7;
        let instrument = |cmd: f32, k: u32| {
            let jitter = ((k.wrapping_mul(2_654_435_761) >> 16) as f32 / 65_536.0 - 0.5) * 0.02;
            1.0 + 0.36 * libm::cosf(omega * cmd - 0.4) + jitter
        };
        let mut a = controller(&s);
        let mut b = a;
        let mut y_a = 1.0f32;
        let mut cmds_a = [0.0f32; 20_000];
        for (k, c) in cmds_a.iter_mut().enumerate() {
            *c = a.step(y_a);
            y_a = instrument(*c, k as u32);
        }
        let mut ticks = [SawtoothTick {
            turns: 0.0,
            ramp: 0.0,
            period_start: false,
            period_end: false,
        }; 77];
        let mut cmds = [0.0f32; 77];
        let mut ys = [0.0f32; 77];
        let mut y_b = 1.0f32;
        let mut k = 0u32;
        while k < 20_000 {
            let room = (20_000 - k).min(77) as usize;
            let n = b.plan(&mut ticks[..room], &mut cmds[..room]);
            for i in 0..n {
                assert_eq!(cmds[i].to_bits(), cmds_a[k as usize + i].to_bits());
                ys[i] = y_b;
                y_b = instrument(cmds[i], k + i as u32);
            }
            b.absorb(&ticks[..n], &ys[..n]);
            k += n as u32;
        }
        assert_eq!(a.state, b.state);
        // Acquired and tracking (the instrument is not the configured one: no response).
        assert!(a.readout().tracking, "{:?}", a.readout());
    }

    #[test]
    fn locks_and_reads_out_on_an_ideal_instrument() {
        let s = ideal_settings();
        for k in 0..16 {
            let delta = k as f32 * core::f32::consts::TAU / 16.0 - 3.0;
            for &start in &[0.3f32, 1.7] {
                let a0 = 0.5;
                let st = SpinRotatorSettings {
                    initial_amplitude_a: start * a0,
                    ..s
                };
                let r = run_ideal(&st, a0, delta, 200 * 80);
                // Noiseless, the last period's read-out is off by at most 2.1e-5 (a/a0),
                // 5.4e-7 (|P|) and 7.7e-7 rad (δ) over these 32 runs (measured 2026-12-18).
                // The bounds are loose: this instrument reads a continuous ramp, whose
                // periods that change the offset's sign the model reads 1.4e-4 rad off (see
                // `tests/readout_phase.rs`, which pins every period to 1e-6 rad on the
                // sampled identity response); a lock-in reference shifted by 0.0005 turn
                // (3.1 mrad) fails here too.
                assert!(
                    (r.amplitude_a / a0 - 1.0).abs() < 5e-4,
                    "δ={delta} start={start}: a/a0={}",
                    r.amplitude_a / a0
                );
                assert!(r.locked);
                assert!((r.polarisation - 0.36).abs() < 7e-4, "{}", r.polarisation);
                let dd = libm::remainderf(r.phase_rad - delta, core::f32::consts::TAU);
                // The command holds the mid-interval ramp value: no phase lag.
                assert!(dd.abs() < 1e-3, "δ={delta}: read {}", r.phase_rad);
            }
        }
    }

    /// Without noise the noise estimate is its floor, the model's accuracy: 1e-4 of the level
    /// (at C = 2, where a floor relative to the level and an absolute one differ), so that
    /// the innovation tests do not alarm at the model's own systematics.
    #[test]
    fn without_noise_the_noise_estimate_is_the_floor() {
        let mut sr = controller(&ideal_settings());
        let a0 = 0.5f32;
        let omega = core::f32::consts::PI / a0;
        let mut y = 2.0;
        for _ in 0..200 * 100 {
            let i = sr.step(y);
            y = 2.0 * ideal_sample(&sr, i, omega, 0.36, 0.4);
        }
        let r = sr.readout();
        assert!(r.tracking && r.locked, "{r:?}");
        let st = r.statistics;
        assert!((st.reference_level / 2.0 - 1.0).abs() < 0.01, "{st:?}");
        let floor = (1e-4 * st.reference_level).powi(2);
        // At the floor, or a little above where a period's residual is (the periods after
        // a sign change: 4 % above on average, measured).
        let ratio = st.noise_variance / floor;
        assert!(
            (0.999..1.1).contains(&ratio),
            "noise variance {} against the floor {floor}",
            st.noise_variance
        );
    }

    #[test]
    fn refuses_bad_settings_by_name() {
        let s = SpinRotatorSettings::default();
        let i = InstrumentSettings::default();
        let cases: [(SpinRotatorSettings, InstrumentSettings, &str); 12] = [
            (
                SpinRotatorSettings {
                    averaging: Averaging::Lowpass,
                    lowpass_time_constant_s: 0.0,
                    ..s
                },
                i,
                "lowpass_time_constant_s",
            ),
            (
                SpinRotatorSettings {
                    centre_offset_rel: 0.6,
                    ..s
                },
                i,
                "centre_offset_rel",
            ),
            (
                s,
                InstrumentSettings {
                    sample_rate_hz: 1003.0,
                    ..i
                },
                "sawtooth_frequency_hz",
            ),
            (
                SpinRotatorSettings {
                    acquisition_bandwidth_hz: 1.6,
                    ..s
                },
                i,
                "acquisition_bandwidth_hz",
            ),
            (
                SpinRotatorSettings {
                    initial_amplitude_a: 2.0,
                    ..s
                },
                i,
                "initial_amplitude_a",
            ),
            (
                SpinRotatorSettings {
                    lock_periods: 0,
                    ..s
                },
                i,
                "lock_periods",
            ),
            (
                SpinRotatorSettings {
                    tracking_bandwidth_hz: -1.0,
                    ..s
                },
                i,
                "tracking_bandwidth_hz",
            ),
            (
                s,
                InstrumentSettings {
                    response_fixed_delay_s: 1.0,
                    ..i
                },
                "response_fixed_delay_s",
            ),
            (
                SpinRotatorSettings {
                    centre_offset_periods: 0,
                    ..s
                },
                i,
                "centre_offset_periods",
            ),
            // A held sign needs the response's delay to end 3 samples before the period:
            // 9.5 ms at 1 kHz is 9 samples of a 10-sample (100 Hz) period.
            (
                SpinRotatorSettings {
                    sawtooth_frequency_hz: 100.0,
                    acquisition_bandwidth_hz: 5.0,
                    ..s
                },
                InstrumentSettings {
                    response_tau_s: 9.5e-3,
                    ..i
                },
                "centre_offset_periods",
            ),
            // An empty amplitude range, even with the start in it.
            (
                SpinRotatorSettings {
                    min_amplitude_a: 0.5,
                    max_amplitude_a: 0.5,
                    initial_amplitude_a: 0.5,
                    ..s
                },
                i,
                "max_amplitude_a",
            ),
            // A held offset sign (4 periods by default) with a delay of 198 of the period's
            // 200 samples: its transient is not modelled.
            (
                s,
                InstrumentSettings {
                    response_tau_s: 0.198,
                    ..i
                },
                "centre_offset_periods",
            ),
        ];
        for (settings, instrument, name) in cases {
            let e = config_error(&settings, &instrument);
            assert_eq!(e.setting, name, "{e}");
        }
        // The stability limit is computed: a gain of 1 per period, f / 2π.
        let e = config_error(&cases[3].0, &i);
        assert!((e.limit.unwrap() - 5.0 / core::f32::consts::TAU).abs() < 1e-4);
        // … and is fine with the sign changing every period.
        assert!(
            SpinRotatorConfig::new(
                &SpinRotatorSettings {
                    centre_offset_periods: 1,
                    ..cases[9].0
                },
                &cases[9].1,
                InputGuard::UNBOUNDED
            )
            .is_ok()
        );
        // A non-whole period is fine with the low-pass.
        let lp = SpinRotatorSettings {
            averaging: Averaging::Lowpass,
            acquisition_bandwidth_hz: 0.3,
            ..s
        };
        let odd = InstrumentSettings {
            sample_rate_hz: 1003.0,
            ..i
        };
        assert!(SpinRotatorConfig::new(&lp, &odd, InputGuard::UNBOUNDED).is_ok());
        // An empty input range.
        let e = SpinRotatorConfig::new(&s, &i, InputGuard { min: 1.0, max: 1.0 }).unwrap_err();
        assert_eq!(e.setting, "input_max");
        // That delay is fine with a sign changed every period, or without an offset.
        let long = InstrumentSettings {
            response_tau_s: 0.198,
            ..i
        };
        for ok in [
            SpinRotatorSettings {
                centre_offset_periods: 1,
                ..s
            },
            SpinRotatorSettings {
                centre_offset_rel: 0.0,
                ..s
            },
        ] {
            assert!(SpinRotatorConfig::new(&ok, &long, InputGuard::UNBOUNDED).is_ok());
        }
    }

    /// The compensations asked for reach the drive and the response: the AC pre-emphasis
    /// at the instrument's corner (none without `ac_compensation`), the coil's L/R taken
    /// out of the response's delay (it is in `response_tau_s`, and the drive removes it).
    #[test]
    fn compensations_reach_the_drive_and_the_response() {
        let i = InstrumentSettings {
            ac_corner_hz: 0.1,
            coil_time_constant_s: 20e-6,
            ..Default::default()
        };
        let on = SpinRotatorConfig::new(&SpinRotatorSettings::default(), &i, InputGuard::UNBOUNDED)
            .unwrap();
        let direct = crate::drive::SawtoothDrive::new(5.0, 1000.0, true, 0.1).unwrap();
        assert!(direct.ac_gain() > 0.0);
        assert_eq!(on.drive.ac_gain(), direct.ac_gain());
        assert!(on.drive.lag_headroom() > 1.0);
        let tau = on.response.unwrap().tau_s;
        assert!((tau - (6.328e-3 - 20e-6)).abs() < 1e-9, "{tau}");
        let off = SpinRotatorConfig::new(
            &SpinRotatorSettings {
                ac_compensation: false,
                coil_lag_compensation: false,
                ..Default::default()
            },
            &i,
            InputGuard::UNBOUNDED,
        )
        .unwrap();
        assert_eq!(off.drive.ac_gain(), 0.0);
        assert_eq!(off.drive.lag_headroom(), 1.0);
        assert_eq!(off.response.unwrap().tau_s, 6.328e-3);
    }

    /// The loop gains per period are `2π B/f` (acquisition, tracking), the tracker's process
    /// noise `(2π B_trk/f · 1 %)²`, the period `1/f`.
    #[test]
    fn gains_process_noise_and_period() {
        let sr = controller(&SpinRotatorSettings::default());
        let (ga, gt) = sr.config.gains();
        let tau = core::f32::consts::TAU;
        assert!((ga - tau * 0.65 / 5.0).abs() < 1e-6, "{ga}");
        assert!((gt - tau * 0.01 / 5.0).abs() < 1e-7, "{gt}");
        let q = (tau * 0.01 / 5.0 * 0.01).powi(2);
        assert!((sr.config.tracker.process_noise / q - 1.0).abs() < 1e-5);
        assert!((sr.config.period_s() - 0.2).abs() < 1e-7);
    }

    /// `dac_limited_max_amplitude_a` is the largest amplitude whose commands fit the DAC:
    /// driven at it (no offset), the commands reach the DAC's range and stay within it —
    /// exactly, `a (1 − 1/N)`, for the plain ramp; within it, for at least 85 % of it (the
    /// bound adds the L/R overshoot and the AC pre-emphasis's integral, which do not peak
    /// together), with both compensations.
    #[test]
    fn dac_limited_amplitude_fits_the_dac() {
        let dac = crate::coil::CoilDac::new(12, 5.0, 0.428).unwrap();
        let max = dac.max_current_a();
        for (ac, lag) in [(0.0f32, 0.0f32), (0.5, 20e-6)] {
            let i = InstrumentSettings {
                ac_corner_hz: ac,
                coil_time_constant_s: lag,
                ..Default::default()
            };
            let cfg =
                SpinRotatorConfig::new(&SpinRotatorSettings::default(), &i, InputGuard::UNBOUNDED)
                    .unwrap();
            let a = cfg.dac_limited_max_amplitude_a(&dac);
            let mut st = crate::drive::SawtoothDriveState::default();
            let mut peak = 0.0f32;
            for _ in 0..200 * 20 {
                let t = cfg.drive.tick(&mut st);
                let u = cfg.drive.process(&mut st, (t, a, 0.0));
                peak = peak.max(u.abs());
            }
            assert!(
                peak <= max * (1.0 + 1e-6),
                "AC {ac} L/R {lag}: {peak} vs {max}"
            );
            if ac == 0.0 {
                assert!((peak / max - 1.0).abs() < 1e-6, "{peak} vs {max}");
            } else {
                assert!(peak > 0.85 * max, "AC {ac} L/R {lag}: {peak} vs {max}");
            }
        }
    }

    /// The centre offset while tracking: `±centre_offset_rel · a` (π/4 of spin phase at the
    /// default 0.25) where it fits, else what is left of the drive's range, whose ramp
    /// reaches ±(1 − 1/N) of the amplitude (no L/R or AC compensation here): `a + |c| =
    /// max_amplitude_a / (1 − 1/N)`; none with the low-pass lock-ins.
    #[test]
    fn centre_offset_within_the_drive_range() {
        let sr = controller(&ideal_settings());
        let phi = sr.centre_phase_rad(0.5);
        assert!((phi - core::f32::consts::FRAC_PI_4).abs() < 1e-6, "{phi}");
        let a = 0.95f32;
        let c = 1.0 / (1.0 - 1.0 / 200.0) - a;
        let phi = sr.centre_phase_rad(a);
        assert!(
            (phi - core::f32::consts::PI * c / a).abs() < 1e-5,
            "{phi} vs {}",
            core::f32::consts::PI * c / a
        );
        let lp = controller(&SpinRotatorSettings {
            averaging: Averaging::Lowpass,
            acquisition_bandwidth_hz: 0.3,
            ..ideal_settings()
        });
        assert_eq!(lp.centre_phase_rad(0.5), 0.0);
    }

    /// `retune` takes the new coefficients and their corrections but keeps the run: a locked
    /// loop stays locked at its amplitude.
    #[test]
    fn retune_keeps_the_state_and_takes_the_corrections() {
        let mut sr = controller(&ideal_settings());
        let a0 = 0.5f32;
        let omega = core::f32::consts::PI / a0;
        let mut y = 1.0;
        for _ in 0..200 * 40 {
            let i = sr.step(y);
            y = ideal_sample(&sr, i, omega, 0.36, 0.4);
        }
        assert!(sr.readout().locked);
        let before = sr.state;
        let new = SpinRotatorConfig::new(
            &SpinRotatorSettings {
                response: ResponseSource::Configured,
                tracking_bandwidth_hz: 0.005,
                ..ideal_settings()
            },
            &InstrumentSettings::default(),
            InputGuard::UNBOUNDED,
        )
        .unwrap();
        assert_ne!(new.harmonic_correction, sr.config.harmonic_correction);
        sr.retune(new);
        assert_eq!(sr.config, new);
        assert_eq!(sr.state.harmonic_correction, new.harmonic_correction);
        assert_eq!(sr.state.tracker, before.tracker);
        assert_eq!(sr.state.amplitude_a, before.amplitude_a);
        assert!(sr.readout().locked);
    }

    /// An instrument exactly as the statistics' model describes it: the level of sample
    /// interval `i` at the spin phase `Ω0 I_i` of its command (which holds the mid-interval
    /// ramp value), `b + C (1 + e P cos(Ω0 I − δ))` with the Gaussian envelope
    /// `e = exp(−s² (Ω0 I)²/2)` of the wavelength spread `s`, through the sampled response
    /// (delay and poles), read at the interval's end; white Gaussian noise of `sigma` per
    /// sample (fixed seed). `a0(period)`, `pol(period)` = `(|P|, δ)` may change with time.
    /// Calls `each(sr, period)` after every period's end.
    struct Instrument {
        /// The level `C` above the background.
        level: f32,
        background: f32,
        spread: f32,
        sigma: f32,
        seed: u64,
        /// The instrument's response if not the one configured.
        response: Option<crate::response::ResponseModel>,
        /// From the period `.0` on, a signal the model does not have: `C d cos 3Ω0I`,
        /// `d = .1` (none: `(usize::MAX, 0.0)`).
        distortion: (usize, f32),
    }

    impl Instrument {
        /// Level `C`, background, wavelength spread and noise `σ` per sample (fixed seed),
        /// through the configured response, with no distortion.
        fn new(level: f32, background: f32, spread: f32, sigma: f32, seed: u64) -> Self {
            Instrument {
                level,
                background,
                spread,
                sigma,
                seed,
                response: None,
                distortion: (usize::MAX, 0.0),
            }
        }

        fn gauss(&mut self) -> f32 {
            let mut u = || {
                self.seed = self
                    .seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((self.seed >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (a, b) = (u(), u());
            (libm::sqrt(-2.0 * libm::log(a)) * libm::cos(core::f64::consts::TAU * b)) as f32
        }

        fn run(
            &mut self,
            sr: &mut SpinRotator,
            periods: usize,
            a0: impl Fn(usize) -> f32,
            pol: impl Fn(usize) -> (f32, f32),
            mut each: impl FnMut(&SpinRotator, usize),
        ) {
            use core::cell::Cell;
            let n = sr.config.samples_per_period() as usize;
            let filter = self
                .response
                .or(sr.config.response)
                .unwrap_or(crate::response::ResponseModel::IDENTITY)
                .sampled_filter(sr.config.sample_rate_hz);
            // The commands by interval (the filter asks for interval i's level after the
            // reading that made command i).
            let commands: [Cell<f32>; 64] = core::array::from_fn(|_| Cell::new(0.0));
            let noise: [Cell<f32>; 64] = core::array::from_fn(|_| Cell::new(0.0));
            let sr = core::cell::RefCell::new(sr);
            let (b, s, c) = (
                self.background as f64,
                self.spread as f64,
                self.level as f64,
            );
            let distortion = self.distortion;
            let this = core::cell::RefCell::new(self);
            filter.run_with(
                periods * n,
                |i| {
                    let k = i / n;
                    let omega = core::f64::consts::PI / a0(k) as f64;
                    let (p, delta) = pol(k);
                    let phase = omega * commands[i % 64].get() as f64;
                    let env = libm::exp(-0.5 * s * s * phase * phase);
                    let d = if k >= distortion.0 {
                        distortion.1 as f64
                    } else {
                        0.0
                    };
                    b + c * (1.0 + env * p as f64 * libm::cos(phase - delta as f64))
                        + c * d * libm::cos(3.0 * phase)
                },
                |m, y| {
                    let mut sr = sr.borrow_mut();
                    let e = {
                        let mut t = this.borrow_mut();
                        if t.sigma > 0.0 {
                            t.sigma * t.gauss()
                        } else {
                            0.0
                        }
                    };
                    noise[m % 64].set(e);
                    let command = sr.step(y as f32 + e);
                    commands[m % 64].set(command);
                    if (m + 1) % n == 0 {
                        sr.finish_period();
                        each(&sr, (m + 1) / n - 1);
                    }
                },
            );
        }
    }

    /// With the configured response (delay and two poles), the wavelength spread's envelope
    /// and a background, all as the model has them (C = 1.7, b = 0.2), the noiseless loop
    /// locks and reads out the sample's |P| and δ: every one of the last 20 periods locked,
    /// with `A1 + iA2 = C P e^{iδ}`, the level reference C′ = C, and its
    /// read-out within
    /// 3e-4 of |P| and 5e-4 rad of δ, a/a0 within 1e-4 (measured worst over these four
    /// phases, 2026-12-18: 1.1e-4, 1.8e-4 rad and 2.1e-5: one period's read-out, with the
    /// model's approximations — the envelope's x-dependence and the transient's envelope
    /// left out — and f32 arithmetic; bounds 2.5–5× that).
    #[test]
    fn reads_out_through_the_response_envelope_and_background() {
        let s = SpinRotatorSettings::default();
        let i = InstrumentSettings {
            background_v: 0.2,
            ..Default::default()
        };
        let mut worst = [0.0f32; 3];
        for delta in [-2.6f32, -0.9, 0.4, 1.9] {
            let mut sr = SpinRotator::new(&s, &i, InputGuard::UNBOUNDED).unwrap();
            let mut inst = Instrument::new(1.7, 0.2, i.wavelength_spread_rel, 0.0, 1);
            let a0 = 0.5f32;
            let mut previous: Option<(f32, u32)> = None;
            inst.run(
                &mut sr,
                120,
                |_| a0,
                |_| (0.36, delta),
                |sr, k| {
                    if k >= 100 {
                        let r = sr.readout();
                        // The centre offset: ±0.25 a, its sign held 4 periods, the periods
                        // since it changed counted.
                        let c = r.centre_offset_a;
                        assert!((c.abs() - 0.25 * r.amplitude_a).abs() < 1e-6, "{r:?}");
                        let since = r.statistics.offset.periods_since_flip;
                        if let Some((c0, s0)) = previous {
                            if since == 0 {
                                assert!(c * c0 < 0.0 && s0 == 3, "period {k}: {r:?}");
                            } else {
                                assert!(c * c0 > 0.0 && since == s0 + 1, "period {k}: {r:?}");
                            }
                        }
                        previous = Some((c, since));
                        assert!(r.locked, "δ {delta} period {k}: {r:?}");
                        // A locked period goes to the window read-out.
                        assert!(r.statistics.usable, "{r:?}");
                        // A1 + iA2 = C P e^{iδ}.
                        let want = crate::complex::Cf32::from_polar(1.7 * 0.36, delta);
                        assert!((r.a - want).norm() < 1.7 * 1e-3, "{r:?}");
                        assert!((r.statistics.reference_level / 1.7 - 1.0).abs() < 1e-3);
                        let e = [
                            (r.polarisation - 0.36).abs(),
                            libm::remainderf(r.phase_rad - delta, core::f32::consts::TAU).abs(),
                            (r.amplitude_a / a0 - 1.0).abs(),
                        ];
                        for (w, e) in worst.iter_mut().zip(e) {
                            *w = w.max(e);
                        }
                    }
                },
            );
        }
        assert!(
            worst[0] < 3e-4 && worst[1] < 5e-4 && worst[2] < 1e-4,
            "{worst:?}"
        );
    }

    /// Without `correct_readout` the read-out is referred to the uncorrected 1f, as a
    /// lock-in behind the apparatus sees it: |P| |h(f)| and δ − arg h(f) (`h` the sampled
    /// response at f), while the loop still locks on the corrected statistics.
    #[test]
    fn uncorrected_readout_is_referred_to_the_response() {
        let s = SpinRotatorSettings {
            correct_readout: false,
            ..Default::default()
        };
        let i = InstrumentSettings::default();
        let h = crate::response::ResponseModel {
            tau_s: i.response_tau_s,
            f1_hz: i.response_f1_hz,
            f2_hz: i.response_f2_hz,
        }
        .eval_sampled(5.0, 1000.0);
        let mut sr = SpinRotator::new(&s, &i, InputGuard::UNBOUNDED).unwrap();
        let mut inst = Instrument::new(1.0, 0.0, i.wavelength_spread_rel, 0.0, 1);
        let delta = 0.4f32;
        inst.run(
            &mut sr,
            110,
            |_| 0.5,
            |_| (0.36, delta),
            |sr, k| {
                if k >= 100 {
                    let r = sr.readout();
                    assert!(r.locked, "{r:?}");
                    // The bounds of the corrected read-out (see above).
                    assert!(
                        (r.polarisation - 0.36 * h.norm()).abs() < 3e-4,
                        "{r:?} {h:?}"
                    );
                    let dd =
                        libm::remainderf(r.phase_rad - (delta - h.arg()), core::f32::consts::TAU);
                    assert!(dd.abs() < 5e-4, "{r:?} {h:?}");
                    // A1 + iA2 referred the same way: C P h*(f) (C = 1).
                    let want = crate::complex::Cf32::from_polar(0.36 * h.norm(), delta - h.arg());
                    assert!((r.a - want).norm() < 5e-4, "{r:?} {h:?}");
                }
            },
        );
        // The response is not a trivial one here.
        assert!(h.norm() < 0.97 && h.arg().abs() > 0.3, "{h:?}");
    }

    /// The low-pass lock-ins (their outputs averaged over each period), on the ideal
    /// instrument: after 150 periods the loop is locked, without a centre offset, and reads
    /// out C, |P| and δ within 1e-5, 1e-5 and 2e-5 rad, a/a0 within 1e-4 (measured
    /// 2026-12-18 over these phases: 1.2e-6, 1.1e-6, 2.4e-6 rad and 1.3e-5; f32 arithmetic).
    #[test]
    fn locks_and_reads_out_with_low_pass_lockins() {
        let s = SpinRotatorSettings {
            averaging: Averaging::Lowpass,
            acquisition_bandwidth_hz: 0.3,
            ..ideal_settings()
        };
        for delta in [-2.0f32, 0.4, 2.9] {
            let r = run_ideal(&s, 0.5, delta, 200 * 150);
            assert!(r.locked && r.centre_offset_a == 0.0, "{r:?}");
            assert!((r.offset - 1.0).abs() < 1e-5, "{r:?}");
            assert!((r.polarisation - 0.36).abs() < 1e-5, "{r:?}");
            let dd = libm::remainderf(r.phase_rad - delta, core::f32::consts::TAU);
            assert!(dd.abs() < 2e-5, "{r:?}");
            assert!((r.amplitude_a / 0.5 - 1.0).abs() < 1e-4, "{r:?}");
        }
    }

    /// The low-pass lanes give a period's statistics as the boxcar does: with a 4f term in
    /// the signal (`0.05 cos(4 π I/a0 + 0.7)`, I the coil current; no centre offset, so that
    /// every period sees the same), both amplitudes within 1 % of a0, the 4f statistic of
    /// both agrees to 5 % of that term (their amplitudes differ by up to 0.1 %, which turns
    /// the 4f by 4π × 0.1 %), and it is there.
    #[test]
    fn low_pass_statistics_match_the_boxcar_s() {
        let a0 = 0.5f32;
        let run = |averaging: Averaging| {
            let s = SpinRotatorSettings {
                averaging,
                acquisition_bandwidth_hz: 0.3,
                centre_offset_rel: 0.0,
                ..ideal_settings()
            };
            let mut sr = controller(&s);
            let omega = core::f32::consts::PI / a0;
            let mut y = 1.0;
            for _ in 0..200 * 150 {
                let i = sr.step(y);
                let half_step = sr.readout().amplitude_a / sr.config.samples_per_period();
                let current = i + half_step;
                y = 1.0
                    + 0.36 * libm::cosf(omega * current - 0.4)
                    + 0.05 * libm::cosf(4.0 * omega * current + 0.7);
            }
            let r = *sr.readout();
            assert!(
                (r.amplitude_a / a0 - 1.0).abs() < 0.01,
                "{averaging:?}: {r:?}"
            );
            r.statistics.harmonics
        };
        let boxcar = run(Averaging::Boxcar);
        let lowpass = run(Averaging::Lowpass);
        assert!(boxcar.z[3].norm() > 0.04, "{boxcar:?}");
        let d = (boxcar.z[3] - lowpass.z[3]).norm();
        assert!(d < 0.05 * 0.05, "4f: {boxcar:?} vs {lowpass:?}");
    }

    /// The flight part of the response's delay scales with 1/a0 (a0 ∝ the beam speed): with
    /// the delay configured at a reference amplitude of 0.6 A and a0 = 0.5 A, the instrument's
    /// delay is `fixed + (τ − fixed) · 0.6/0.5`; the controller, following the time of flight,
    /// reads δ as well as with the right delay configured (measured 1.9e-4 rad); without
    /// following it is off by about `2π f Δτ` = 33 mrad.
    #[test]
    fn follows_the_time_of_flight() {
        let a0 = 0.5f32;
        let (tau, fixed, reference) = (6.328e-3f32, 1.0e-3f32, 0.6f32);
        let i = InstrumentSettings {
            response_reference_amplitude_a: reference,
            response_fixed_delay_s: fixed,
            ..Default::default()
        };
        let true_tau = fixed + (tau - fixed) * reference / a0;
        let instrument = crate::response::ResponseModel {
            tau_s: true_tau,
            f1_hz: i.response_f1_hz,
            f2_hz: i.response_f2_hz,
        };
        // Known answers: each harmonic's correction is `1/conj(h(n f))` of the sampled
        // response at the configured delay, then at the followed one (the followed
        // corrections turn the configured ones by the change of delay, exact for the
        // continuous response; for the sampled one the aliased terms' change is left out:
        // 1.3e-5 at 3f for this 0.9-ms change, measured), and the error detector's lag
        // `h(f)/h(2f)` with them.
        use crate::complex::Cf32;
        let check = |corr: &[Cf32; 4], lag: Cf32, tau_s: f32, what: &str| {
            let r = crate::response::ResponseModel {
                tau_s,
                f1_hz: i.response_f1_hz,
                f2_hz: i.response_f2_hz,
            };
            let h: [Cf32; 4] =
                core::array::from_fn(|k| r.eval_sampled((k + 1) as f32 * 5.0, i.sample_rate_hz));
            for k in 0..4 {
                let one = corr[k] * h[k].conj();
                assert!(
                    (one - Cf32::ONE).norm() < 5e-5,
                    "{what}: harmonic {}: {one:?}",
                    k + 1
                );
            }
            let l = lag * h[1] / h[0];
            assert!((l - Cf32::ONE).norm() < 5e-5, "{what}: lag {l:?}");
        };
        for follow in [true, false] {
            let s = SpinRotatorSettings {
                follow_time_of_flight: follow,
                ..Default::default()
            };
            let mut sr = SpinRotator::new(&s, &i, InputGuard::UNBOUNDED).unwrap();
            check(
                &sr.config.harmonic_correction,
                sr.config.lag_compensation,
                tau,
                "configured",
            );
            let mut inst = Instrument {
                response: Some(instrument),
                ..Instrument::new(1.0, 0.0, i.wavelength_spread_rel, 0.0, 1)
            };
            let delta = 0.4f32;
            let mut worst = 0.0f32;
            inst.run(
                &mut sr,
                120,
                |_| a0,
                |_| (0.36, delta),
                |sr, k| {
                    if k >= 100 {
                        let r = sr.readout();
                        let dd = libm::remainderf(r.phase_rad - delta, core::f32::consts::TAU);
                        worst = worst.max(dd.abs());
                    }
                },
            );
            let expected_miss = core::f32::consts::TAU * 5.0 * (true_tau - tau);
            if follow {
                // As `reads_out_through_the_response_envelope_and_background`.
                assert!(worst < 5e-4, "{worst}");
                let st = &sr.state;
                let followed = fixed + (tau - fixed) * reference / st.response_amplitude_a;
                assert!((st.response_amplitude_a / a0 - 1.0).abs() < 3e-3);
                check(
                    &st.harmonic_correction,
                    st.detector.lag_compensation,
                    followed,
                    "followed",
                );
            } else {
                assert!(worst > 0.5 * expected_miss, "{worst} vs {expected_miss}");
            }
        }
    }

    /// A noisy run (σ = 0.02 per sample, C = 1, a background of 0.2, the envelope; no
    /// response, so that the noise of the statistics is white): the loop locks, estimates
    /// the variance of a harmonic's component, `2σ²/N`, and reads out |P| without bias;
    /// then the sample changes (|P| 0.36 → 0.12, δ 0.4 → −1.0), which restarts the
    /// polarisation reference and leaves the loop tracking; then a0 steps by +8 % (a
    /// beam-energy step), which returns the loop to acquisition at once and locks it again
    /// at the new a0.
    #[test]
    fn noise_sample_change_and_energy_step() {
        let s = SpinRotatorSettings {
            response: ResponseSource::None,
            ..Default::default()
        };
        let i = InstrumentSettings {
            background_v: 0.2,
            ..Default::default()
        };
        let mut sr = SpinRotator::new(&s, &i, InputGuard::UNBOUNDED).unwrap();
        let sigma = 0.02f32;
        let mut inst = Instrument {
            level: 1.0,
            background: 0.2,
            spread: i.wavelength_spread_rel,
            sigma,
            seed: 3,
            response: None,
            distortion: (usize::MAX, 0.0),
        };
        let (step_pol, step_a0, end) = (150usize, 260usize, 360usize);
        let a0 = |k: usize| if k < step_a0 { 0.5f32 } else { 0.54 };
        let pol = |k: usize| {
            if k < step_pol {
                (0.36f32, 0.4f32)
            } else {
                (0.12, -1.0)
            }
        };
        let mut noise = (0.0f64, 0, 0.0f64);
        let mut p_sums = [(0.0f64, 0.0f64, 0usize); 2];
        let mut unlocked_at = None;
        let mut tracking_through_the_change = true;
        let mut locked = [(0usize, 0usize); 3];
        let bands = [
            (60..step_pol),
            (step_pol + 10..step_a0),
            (step_a0 + 40..end),
        ];
        let mut last = *sr.readout();
        let mut restarts = 0;
        let mut p_ref_n = 0;
        inst.run(&mut sr, end, a0, pol, |sr, k| {
            let r = *sr.readout();
            // The polarisation reference is not restarted while the sample stays as it is
            // (a false alarm about once in 10⁷ periods; its CUSUM compares each period
            // with the reference's variance `σ²(1 + 1/n)` of their difference).
            let n = sr.state.p_ref_n;
            let steady = (60..step_pol).contains(&k) || (step_pol + 4..step_a0).contains(&k);
            if steady && n < p_ref_n {
                restarts += 1;
            }
            p_ref_n = n;
            if (80..step_pol).contains(&k) {
                let v = r.statistics.noise_variance as f64;
                noise.0 += v;
                noise.1 += 1;
                noise.2 += v * v;
            }
            for (sums, range) in p_sums.iter_mut().zip([(100..step_pol), (200..step_a0)]) {
                if range.contains(&k) {
                    sums.0 += r.polarisation as f64;
                    sums.1 += (r.polarisation as f64).powi(2);
                    sums.2 += 1;
                }
            }
            if (step_pol..step_a0).contains(&k) && !r.tracking {
                tracking_through_the_change = false;
            }
            if k >= step_a0 && unlocked_at.is_none() && !r.tracking {
                unlocked_at = Some(k);
                // That period's own read-out, at the old amplitude (7 % off) and at the
                // centre phase ±π/4 it ran at, which is removed: δ within 0.3 rad (read
                // 0.097 off; not removed, or removed twice, it would be π/4 off more).
                assert!(r.centre_offset_a != 0.0, "{r:?}");
                let dd = libm::remainderf(r.phase_rad + 1.0, core::f32::consts::TAU);
                assert!(dd.abs() < 0.3, "{r:?}");
            }
            for (l, b) in locked.iter_mut().zip(bands.clone()) {
                if b.contains(&k) {
                    l.0 += r.locked as usize;
                    l.1 += 1;
                }
            }
            last = r;
        });
        // The noise estimate: the running mean of χ²₅/5 (relative error √(2/5) a period)
        // over ~100 periods, 6 %; 20 % is 3 of its errors.
        let want = 2.0 * (sigma * sigma) as f64 / 200.0;
        let got = noise.0 / noise.1 as f64;
        assert!((got / want - 1.0).abs() < 0.2, "noise {got} vs {want}");
        // It averages 32 periods: its scatter over these 70 periods is at most √(2/5/32) =
        // 11 % of it (measured 5.4 %; one period's estimate alone scatters by √(2/5) = 63 %).
        let scatter = libm::sqrt(noise.2 / noise.1 as f64 - got * got) / got;
        assert!(scatter < 0.25, "{scatter}");
        // |P| unbiased to 4 standard errors of the periods' mean, before and after the change.
        for ((sum, sum2, n), p) in p_sums.into_iter().zip([0.36f64, 0.12]) {
            let mean = sum / n as f64;
            let se = libm::sqrt((sum2 / n as f64 - mean * mean) / n as f64);
            assert!((mean - p).abs() < 4.0 * se, "|P| {mean} vs {p} (se {se})");
        }
        assert!(tracking_through_the_change);
        assert_eq!(restarts, 0);
        for l in locked {
            assert_eq!(l.0, l.1, "{locked:?}");
        }
        // The step is found within its first processed periods (a period's update acts two
        // periods on; the period of the step and the next run at the old amplitude).
        let at = unlocked_at.unwrap();
        assert!(at <= step_a0 + 4, "{at}");
        let off = last.amplitude_estimate_a / 0.54 - 1.0;
        assert!(
            off.abs() < 4.0 * last.amplitude_uncertainty_rel,
            "{off} {last:?}"
        );
    }

    /// A polarisation that drops to almost nothing (0.36 → 0.003, with noise: the period's
    /// information on the amplitude 10⁴ times less) makes the loop hold: a period's gain
    /// would be below a tenth of the steady state's for its own noise (`q R > 100 P⁻²`).
    /// Before the drop it does not hold.
    #[test]
    fn a_weak_polarisation_holds() {
        let s = SpinRotatorSettings {
            response: ResponseSource::None,
            ..Default::default()
        };
        let i = InstrumentSettings::default();
        let mut sr = SpinRotator::new(&s, &i, InputGuard::UNBOUNDED).unwrap();
        let mut inst = Instrument::new(1.0, 0.0, i.wavelength_spread_rel, 0.02, 5);
        let drop = 100usize;
        let mut held = [0usize; 2];
        inst.run(
            &mut sr,
            160,
            |_| 0.5,
            |k| if k < drop { (0.36, 0.4) } else { (0.003, 0.4) },
            |sr, k| {
                let r = sr.readout();
                if (60..drop).contains(&k) {
                    held[0] += r.holding as usize;
                }
                if (drop + 10..160).contains(&k) {
                    held[1] += r.holding as usize;
                }
            },
        );
        assert_eq!(held, [0, 50]);
    }

    /// A signal the model does not have (a third harmonic of the spin phase, 5 % of C,
    /// from period 100) fails the residual's CUSUM in its first period: the loop returns to
    /// acquisition at once (without that test the loop unlocks two periods later).
    #[test]
    fn a_signal_the_model_lacks_fails_the_residual_test() {
        let s = SpinRotatorSettings {
            response: ResponseSource::None,
            ..Default::default()
        };
        let i = InstrumentSettings::default();
        let mut sr = SpinRotator::new(&s, &i, InputGuard::UNBOUNDED).unwrap();
        let at = 100usize;
        let mut inst = Instrument {
            distortion: (at, 0.05),
            ..Instrument::new(1.0, 0.0, i.wavelength_spread_rel, 0.02, 5)
        };
        let mut first = None;
        inst.run(
            &mut sr,
            at + 5,
            |_| 0.5,
            |_| (0.36, 0.4),
            |sr, k| {
                let r = sr.readout();
                if k == at - 1 {
                    assert!(r.locked, "{r:?}");
                }
                if k >= at && first.is_none() && !r.tracking {
                    first = Some(k);
                }
            },
        );
        assert_eq!(first, Some(at));
    }

    /// A step to a quarter of the beam energy halves a0: the amplitude is then two
    /// rotations off, where the period's linearised fit no longer holds. The loop returns
    /// to acquisition within the step's first processed periods and locks again at the new
    /// a0.
    #[test]
    fn a_step_to_a_quarter_of_the_energy_relocks() {
        let s = SpinRotatorSettings {
            response: ResponseSource::None,
            ..Default::default()
        };
        let i = InstrumentSettings::default();
        let mut sr = SpinRotator::new(&s, &i, InputGuard::UNBOUNDED).unwrap();
        let mut inst = Instrument::new(1.0, 0.0, i.wavelength_spread_rel, 0.02, 11);
        let step = 100usize;
        let mut unlocked_at = None;
        let mut last = *sr.readout();
        inst.run(
            &mut sr,
            200,
            |k| if k < step { 0.5 } else { 0.25 },
            |_| (0.36, 0.4),
            |sr, k| {
                let r = *sr.readout();
                if k == step - 1 {
                    assert!(r.locked, "{r:?}");
                }
                if k >= step && unlocked_at.is_none() && !r.tracking {
                    unlocked_at = Some(k);
                }
                last = r;
            },
        );
        let at = unlocked_at.unwrap();
        assert!(at <= step + 4, "{at}");
        assert!(last.locked, "{last:?}");
        let off = last.amplitude_estimate_a / 0.25 - 1.0;
        assert!(
            off.abs() < 4.0 * last.amplitude_uncertainty_rel,
            "{off} {last:?}"
        );
    }

    #[test]
    fn nan_and_saturated_samples_do_not_corrupt_the_state() {
        let mut sr = SpinRotator::new(
            &ideal_settings(),
            &InstrumentSettings::default(),
            InputGuard { min: 0.0, max: 5.0 },
        )
        .unwrap();
        let a0 = 0.5f32;
        let omega = core::f32::consts::PI / a0;
        let mut y = 1.0;
        for k in 0..200 * 60 {
            let i = sr.step(y);
            assert!(i.is_finite());
            y = ideal_sample(&sr, i, omega, 0.36, 0.4);
            if k % 997 == 0 {
                y = f32::NAN;
            } else if k % 1231 == 0 {
                y = 5.0;
            }
        }
        let r = sr.readout();
        assert!(r.invalid_samples > 10);
        assert!((r.amplitude_a / a0 - 1.0).abs() < 5e-3, "{}", r.amplitude_a);
        assert!(r.polarisation.is_finite() && r.error.is_finite());
    }

    /// A retune that needs a new model (here the envelope correction turned on) keeps the
    /// centre phase the periods run at: while acquiring, 0 (not the configured π/4), so that
    /// `model()` stays the model of the last period processed.
    #[test]
    fn retune_keeps_the_model_at_the_running_centre_phase() {
        let mut sr = controller(&ideal_settings());
        let omega = core::f32::consts::PI / 0.5;
        let mut y = 1.0;
        for _ in 0..200 * 3 {
            let i = sr.step(y);
            sr.finish_period();
            y = ideal_sample(&sr, i, omega, 0.36, 0.4);
        }
        assert!(!sr.readout().tracking);
        assert_eq!(sr.model().centre_phase_rad(), 0.0);
        let new = SpinRotatorConfig::new(
            &SpinRotatorSettings {
                envelope_correction: true,
                ..ideal_settings()
            },
            &InstrumentSettings::default(),
            InputGuard::UNBOUNDED,
        )
        .unwrap();
        sr.retune(new);
        assert!(sr.model().is_for(200.0, 0.0105));
        assert_eq!(sr.model().centre_phase_rad(), 0.0);
    }

    /// Without any polarisation from the start there is nothing to acquire: no harmonic
    /// dominates (all are zero), the amplitude stays at its start, and the read-out |P| is 0.
    #[test]
    fn no_polarisation_from_the_start_keeps_the_amplitude() {
        let mut sr = controller(&ideal_settings());
        let omega = core::f32::consts::PI / 0.5;
        let mut y = 1.0;
        for _ in 0..200 * 30 {
            let i = sr.step(y);
            y = ideal_sample(&sr, i, omega, 0.0, 0.4);
            let r = sr.readout();
            assert!((r.amplitude_a / 0.6 - 1.0).abs() < 1e-6, "{r:?}");
            assert!(r.polarisation.abs() < 1e-5 && !r.locked, "{r:?}");
        }
    }

    /// A period with an invalid sample is not a measurement: while tracking it leaves the
    /// estimate and the references as they were (the prediction only), and says so.
    #[test]
    fn an_invalid_period_is_not_a_measurement() {
        let mut sr = controller(&ideal_settings());
        let a0 = 0.5f32;
        let omega = core::f32::consts::PI / a0;
        let mut y = 1.0;
        let mut before = None;
        for k in 0..200 * 52 {
            if k == 200 * 50 + 50 {
                assert!(sr.readout().locked && sr.readout().valid);
                before = Some(sr.state);
            }
            let i = sr.step(if k == 200 * 50 + 100 { f32::NAN } else { y });
            sr.finish_period();
            // Between the invalid period's processing and the next one's.
            if k == 200 * 51 + 50 {
                let b = before.unwrap();
                let r = sr.readout();
                assert!(!r.valid && r.tracking, "{r:?}");
                assert_eq!(sr.state.tracker.state, b.tracker.state);
                assert_eq!(sr.state.p_ref, b.p_ref);
                assert_eq!(sr.state.noise_var, b.noise_var);
                assert!(sr.state.tracker.variance() > b.tracker.variance());
            }
            y = ideal_sample(&sr, i, omega, 0.36, 0.4);
        }
    }

    /// While |P| = 0 the amplitude stays where it was (the measurements carry no
    /// information and the estimator says so), and the loop is locked again within two
    /// periods of the polarisation's return.
    #[test]
    fn holds_while_polarisation_is_absent() {
        let mut sr = controller(&ideal_settings());
        let a0 = 0.5f32;
        let omega = core::f32::consts::PI / a0;
        let mut y = 1.0;
        let mut held_amplitude = 0.0;
        let mut relocked_at = None;
        for k in 0..200 * 120 {
            let i = sr.step(y);
            sr.finish_period();
            let p = if (200 * 40..200 * 80).contains(&k) {
                0.0
            } else {
                0.36
            };
            y = ideal_sample(&sr, i, omega, p, 0.4);
            if k == 200 * 40 {
                assert!(sr.readout().locked);
                held_amplitude = sr.readout().amplitude_a;
            }
            if (200 * 41..200 * 80).contains(&k) {
                let drift = sr.readout().amplitude_a / held_amplitude - 1.0;
                assert!(drift.abs() < 1e-3, "{k}: {drift}");
            }
            // Once the absence is seen (a period processed a period after its end), the
            // loop says it holds, and a hold is not a lock.
            if (200 * 43..200 * 80).contains(&k) {
                let r = sr.readout();
                assert!(r.tracking && r.holding && !r.locked, "{k}: {r:?}");
            }
            if k >= 200 * 80 && relocked_at.is_none() && sr.readout().locked {
                relocked_at = Some(k);
            }
        }
        // The read-out of a period lags its end by up to a period (it is processed
        // afterwards): two periods of polarisation, plus that.
        assert!(
            relocked_at.unwrap() <= 200 * 80 + 3 * 200,
            "{relocked_at:?}"
        );
        assert!((sr.readout().amplitude_a / a0 - 1.0).abs() < 2e-3);
    }
}
