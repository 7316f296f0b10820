//! The apparatus-response measurement (paper, section "Apparatus Response Function"): a square
//! wave of phase-coil current between `I_op − ΔI/2` and `I_op + ΔI/2`, with the coil current
//! and the detector signal recorded at a uniform rate.
//!
//! # What a row of the trace holds
//!
//! Row `n` is the sampling instant `t_n = n/fs` (from the start of the recording):
//!
//! * `detector_v`: the electrometer output at `t_n` (V) = detector current ×
//!   `[detector] electrometer_v_per_a`, with the simulator's noise, before the ADC. The DC
//!   gain G of a fit to such a trace is therefore in V/A.
//! * `coil_a`: the coil current at `t_n` (A). The simulator holds the current constant within
//!   a step (its average over the step, L/R included) and changes it at step boundaries,
//!   which are the sampling instants; the value at the instant itself is taken as the mean of
//!   the steps either side, `(ī[n−1] + ī[n])/2` — at an edge, half way. With this pairing the
//!   ratio of the two spectra is `H(f) · tan(πf/fs)/(πf/fs)` exactly (up to the aliases of
//!   the detector signal, below 1e-5): the phase, hence the delay τ, is exact, and the gain is
//!   high by `(πf/fs)²/3` (0.2 % at fs/40, the highest frequency the analysis uses by
//!   default). Pairing either neighbouring step alone would shift the delay by half a sample.
//!
//! # What the DC gain is
//!
//! The square wave toggles the coil between two currents, so the detector signal toggles
//! between `n(I_lo)` and `n(I_hi)` (PHYSICS.md §2 and §5): the measured G is the secant slope
//! `g_e [n(I_hi) − n(I_lo)]/ΔI` (`g_e` the electrometer gain). For the spin-echo signal
//! `n ∝ cos(Ω0 I − δ)` this is the tangent slope `g_e dn/dI` at `I_op` times
//! `sin(h)/h`, `h = Ω0 ΔI/2`: 0.2 % low for ΔI = 0.05 A at 8 meV. [`SquareWaveSummary`]
//! reports both. A static non-linearity cannot change f1, f2 or τ, because a two-level
//! signal through it stays a two-level signal.
//!
//! An AC-coupled coil driver (`[coil_driver] ac_corner_hz` > 0) cannot hold a DC operating
//! point; such a configuration must use `operating_point_a = 0` (the square wave then droops
//! between edges, which the analysis does not mind: it divides by the recorded coil current).

pub use crate::config::ResponseMeasurementConfig;
use crate::config::{Config, ConfigError};
use echolock_physics::ApparatusResponse;
use echolock_sim::Instrument;

/// The automatic settling time (s): ten times the detector's own response time
/// (τ + 1/2πf1 + 1/2πf2), ten coil L/R time constants, and seven AC-coupling time constants
/// (`1/2π f_ac`, residual e⁻⁷ ≈ 1e-3 of the droop transient) when the driver is AC-coupled.
pub fn auto_settle_s(config: &Config, delay_s: f64) -> f64 {
    let pole = |f: f64| {
        if f.is_finite() {
            1.0 / (core::f64::consts::TAU * f)
        } else {
            0.0
        }
    };
    let detector = 10.0 * (delay_s + pole(config.detector.f1_hz) + pole(config.detector.f2_hz));
    let coil = 10.0 * config.phase_coil.time_constant_s;
    let ac = if config.coil_driver.ac_corner_hz > 0.0 {
        7.0 / (core::f64::consts::TAU * config.coil_driver.ac_corner_hz)
    } else {
        0.0
    };
    detector + coil + ac
}

/// One row of the recording.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SquareWaveSample {
    /// Sampling instant from the start of the recording (s).
    pub t_s: f64,
    /// Coil current at the instant (A).
    pub coil_a: f64,
    /// Electrometer output at the instant (V).
    pub detector_v: f64,
}

/// What the simulator was asked to measure, and what a correct analysis should find.
#[derive(Clone, Debug, PartialEq)]
pub struct SquareWaveSummary {
    /// Low current `I_op − ΔI/2` (A).
    pub low_current_a: f64,
    /// High current `I_op + ΔI/2` (A).
    pub high_current_a: f64,
    /// Operating point I_op (A).
    pub operating_point_a: f64,
    /// Tangent slope of the static detector signal at I_op times the electrometer gain,
    /// `g_e dn/dI` (V/A): the DC gain G of PHYSICS.md §2.
    pub tangent_gain_v_per_a: f64,
    /// Secant slope over the square wave's two currents times the electrometer gain,
    /// `g_e [n(I_hi) − n(I_lo)]/(I_hi − I_lo)` (V/A): what a square wave measures.
    pub secant_gain_v_per_a: f64,
    /// The configured response: G = the tangent gain, the detector's poles, and τ = the time
    /// of flight plus `[detector] extra_delay_s` at the start of the recording.
    pub expected: ApparatusResponse,
    /// Mean detector signal at the operating point (V), noiseless.
    pub mean_detector_v: f64,
    /// Rows recorded.
    pub samples: u64,
    /// Sampling rate (Hz).
    pub sample_rate_hz: f64,
    /// Square-wave frequency (Hz).
    pub frequency_hz: f64,
    /// Cycles recorded.
    pub cycles: u32,
    /// Square wave run before recording (s).
    pub settle_s: f64,
}

/// Run the square-wave measurement of `config.response` on the simulated instrument; every
/// row goes to `sink`, the fraction done to `progress`.
///
/// The instrument is simulated at `[response] sample_rate_hz` (its controller is not used),
/// through the physical interface: the square wave is applied as the coil driver's command
/// (as a function generator would), so the driver's AC coupling, clipping and the coil's L/R
/// act on it, and the noise is the configured noise.
pub fn run_square_wave(
    config: &Config,
    mut sink: impl FnMut(&SquareWaveSample),
    mut progress: impl FnMut(f64),
) -> Result<SquareWaveSummary, ConfigError> {
    config.validate()?;
    let m = &config.response;
    // The instrument alone, at the recording's rate (no controller runs).
    let mut model = config.instrument();
    model.sampling.sample_rate_hz = m.sample_rate_hz;
    let mut inst = Instrument::new(&model)?;
    let fs = m.sample_rate_hz;
    let dt = 1.0 / fs;
    let n = m.samples_per_cycle();
    let half = n / 2;
    let lo = m.operating_point_a - 0.5 * m.step_a;
    let hi = m.operating_point_a + 0.5 * m.step_a;

    let delay = inst.delay_s();
    let settle_s = m.settle_s.unwrap_or_else(|| auto_settle_s(config, delay));
    // At least one cycle: the first row pairs the detector with the step before it.
    let settle_cycles = ((settle_s * m.frequency_hz).ceil() as u64).max(1);
    let settle_steps = settle_cycles * n;
    let rows = m.cycles as u64 * n;
    let total = settle_steps + rows;

    let g_e = inst.electrometer_v_per_a();
    let level = |k: u64| if k % n < half { hi } else { lo };
    let mut prev_coil = 0.0;
    let mut prev_det = 0.0;
    let every = (total / 100).max(1);
    for step in 0..total {
        let y = inst.step_physical(level(step));
        let coil = inst.probe().coil_current_a;
        crate::finite::sample("response measurement", step as f64 * dt, y, coil)?;
        // Row of the boundary `step` (time step·dt): detector sampled there (end of the
        // previous step), coil = mean of the steps either side.
        if step >= settle_steps {
            let row = step - settle_steps;
            sink(&SquareWaveSample {
                t_s: row as f64 * dt,
                coil_a: 0.5 * (prev_coil + coil),
                detector_v: prev_det * g_e,
            });
        }
        prev_coil = coil;
        prev_det = y;
        if step % every == 0 {
            progress(step as f64 / total as f64);
        }
    }
    progress(1.0);

    let w = |i: f64| inst.noiseless_intensity_a(i);
    let h = 1e-5;
    let op = m.operating_point_a;
    let tangent = g_e * (w(op + h) - w(op - h)) / (2.0 * h);
    let secant = g_e * (w(hi) - w(lo)) / (hi - lo);
    Ok(SquareWaveSummary {
        low_current_a: lo,
        high_current_a: hi,
        operating_point_a: op,
        tangent_gain_v_per_a: tangent,
        secant_gain_v_per_a: secant,
        expected: ApparatusResponse {
            dc_gain: tangent,
            f1_hz: config.detector.f1_hz.min(config.detector.f2_hz),
            f2_hz: config.detector.f1_hz.max(config.detector.f2_hz),
            tau_s: delay,
        },
        mean_detector_v: g_e * w(op),
        samples: rows,
        sample_rate_hz: fs,
        frequency_hz: m.frequency_hz,
        cycles: m.cycles,
        settle_s: settle_cycles as f64 / m.frequency_hz,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> Config {
        let mut c = Config::default();
        c.noise.enabled = false;
        c.coil_driver.ac_corner_hz = 0.0;
        c.response.cycles = 4;
        c.response.settle_s = Some(1.0);
        c
    }

    #[test]
    fn records_whole_cycles_with_the_documented_pairing() {
        let c = quiet();
        let mut rows = Vec::new();
        let s = run_square_wave(&c, |r| rows.push(*r), |_| {}).unwrap();
        let n = c.response.samples_per_cycle() as usize;
        assert_eq!(rows.len(), 4 * n);
        assert_eq!(s.samples as usize, rows.len());
        assert_eq!(rows[0].t_s, 0.0);
        assert!((rows[1].t_s - 2e-4).abs() < 1e-15);
        // The recording starts at a rising edge: half way between the two currents there,
        // then at the high level (the L/R of 0.1 ms is half a step at 5 kHz).
        let (lo, hi) = (s.low_current_a, s.high_current_a);
        assert!(rows[0].coil_a > lo && rows[0].coil_a < hi);
        assert!((rows[n / 4].coil_a - hi).abs() < 1e-9 * hi.abs().max(1e-3));
        assert!((rows[3 * n / 4].coil_a - lo).abs() < 1e-6);
        // Default preset: zero operating point; δ = 0.4 gives a positive slope there.
        assert!(s.tangent_gain_v_per_a > 0.0);
        let rel = s.secant_gain_v_per_a / s.tangent_gain_v_per_a;
        let h = c.response.step_a.abs() / 2.0 * 4.2733;
        assert!((rel - h.sin() / h).abs() < 1e-4, "{rel}");
        assert!((s.expected.tau_s - 4.7 / 715.4).abs() < 2e-6);
    }

    #[test]
    fn errors_name_the_key() {
        let mut c = Config::default();
        c.response.operating_point_a = 0.3;
        assert_eq!(c.validate().unwrap_err().key, "response.operating_point_a");
        c.coil_driver.ac_corner_hz = 0.0;
        c.validate().unwrap();
        c.response.frequency_hz = 3.0;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "response.frequency_hz");
        assert!(e.allowed.contains("1666.6"), "{e}");
        c.response.frequency_hz = 5.0;
        c.response.step_a = 1.5;
        assert_eq!(c.validate().unwrap_err().key, "response.step_a");
        c.response.step_a = 0.0;
        assert_eq!(c.validate().unwrap_err().key, "response.step_a");
        c.response.step_a = 0.05;
        c.response.cycles = 1;
        assert_eq!(c.validate().unwrap_err().key, "response.cycles");
        c.response.cycles = 10;
        c.response.settle_s = Some(-1.0);
        assert_eq!(c.validate().unwrap_err().key, "response.settle_s");
    }
}
