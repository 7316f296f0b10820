//! The measurement methods the board can run, behind one interface: one detector sample in,
//! one coil command out, and a common status for telemetry. The spin-rotator is here; the
//! four-point sequencer (issue 4) becomes a second variant of [`Method`] with its own
//! [`Controller`] implementation and a case in [`Method::build`].

use crate::hardware::Hardware;
use crate::settings::{BoardSettings, MethodKind, refusal};
use echolock_core::{InputGuard, SpinRotator, SpinRotatorConfig};
use echolock_protocol::Refusal;

/// What every method reports (telemetry).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MethodStatus {
    /// Coil-current amplitude the method is driving (A).
    pub amplitude_a: f32,
    /// The method's error signal (spin-rotator: ≈ −(a/a0 − 1)).
    pub error: f32,
    /// Latest |P|.
    pub polarisation: f32,
    /// Latest δ (rad).
    pub phase_rad: f32,
    /// Latest DC level C (V at the ADC).
    pub offset_v: f32,
    /// Locked (spin-rotator) or settled (four-point).
    pub locked: bool,
    /// The latest measurement carried almost no information on the amplitude (the
    /// spin-rotator's estimate holds).
    pub holding: bool,
    /// The latest measurement had no invalid sample.
    pub valid: bool,
    /// Completed measurement cycles (sawtooth periods, four-point sequences).
    pub periods: u32,
    /// Invalid samples so far.
    pub invalid_samples: u32,
}

/// A method: one sample in (V at the ADC; NaN for a failed conversion), the coil current to
/// command over the next interval out (A).
pub trait Controller {
    /// One sample.
    fn step(&mut self, detector_v: f32) -> f32;
    /// The latest read-outs.
    fn status(&self) -> MethodStatus;
    /// Work that may run outside the sample interrupt (the spin-rotator's period end);
    /// returns whether there was any. The results do not depend on when it runs.
    fn idle(&mut self) -> bool {
        false
    }
    /// Whether work waits for [`Self::idle`].
    fn period_pending(&self) -> bool {
        false
    }
}

impl Controller for SpinRotator {
    #[inline]
    fn step(&mut self, detector_v: f32) -> f32 {
        SpinRotator::step(self, detector_v)
    }

    fn idle(&mut self) -> bool {
        self.finish_period()
    }

    fn period_pending(&self) -> bool {
        SpinRotator::period_pending(self)
    }

    fn status(&self) -> MethodStatus {
        let r = self.readout();
        MethodStatus {
            amplitude_a: r.amplitude_a,
            error: r.error,
            polarisation: r.polarisation,
            phase_rad: r.phase_rad,
            offset_v: r.offset,
            locked: r.locked,
            holding: r.holding,
            valid: r.valid,
            periods: r.periods,
            invalid_samples: r.invalid_samples,
        }
    }
}

/// The method running on the board (enum dispatch: no allocation, no trait objects).
#[derive(Clone, Copy, Debug, PartialEq)]
#[allow(clippy::large_enum_variant)] // one variant today; the board holds exactly one
pub enum Method {
    /// The spin-rotator.
    SpinRotator(SpinRotator),
}

/// A method's coefficients, validated, without its run-time state: what checking a change of
/// settings needs (cheap), apart from what running it needs (building the state, the
/// statistics' model, is the costly part: ≈ 0.8 s on the RP2040).
#[derive(Clone, Copy, Debug, PartialEq)]
#[allow(clippy::large_enum_variant)] // one variant today
pub enum MethodConfig {
    /// The spin-rotator's.
    SpinRotator(SpinRotatorConfig),
}

impl Method {
    /// Validate `b` for `hw` and build its method in its initial state.
    pub fn build(b: &BoardSettings, hw: &Hardware) -> Result<Method, Refusal> {
        Ok(Self::from_config(&Self::configure(b, hw)?))
    }

    /// The method of `config` in its initial state (the costly part of [`Self::build`]).
    pub fn from_config(config: &MethodConfig) -> Method {
        match *config {
            MethodConfig::SpinRotator(config) => Method::SpinRotator(SpinRotator {
                config,
                state: echolock_core::SpinRotatorState::new(&config),
            }),
        }
    }

    /// Validate `b` for `hw` and derive the method's coefficients (every check of
    /// [`Self::build`], none of its cost).
    pub fn configure(b: &BoardSettings, hw: &Hardware) -> Result<MethodConfig, Refusal> {
        match b.board.method {
            MethodKind::SpinRotator => {
                // The detector's valid range is the ADC's: its rails are saturation.
                let guard = InputGuard {
                    min: hw.adc.min_volts(),
                    max: hw.adc.max_volts(),
                };
                // The board's own output delay is part of the response the method models.
                let mut instrument = b.instrument;
                if hw.output_delay_samples > 0 {
                    let d = hw.output_delay_samples as f32 / instrument.sample_rate_hz;
                    instrument.response_tau_s += d;
                    instrument.response_fixed_delay_s += d;
                }
                let config = SpinRotatorConfig::new(&b.controller, &instrument, guard)
                    .map_err(|e| refusal(&e))?;
                let dac_max = config.dac_limited_max_amplitude_a(&hw.dac);
                let max = b.controller.max_amplitude_a;
                if !(max <= dac_max) {
                    let mut r = Refusal::formatted(
                        "max_amplitude_a",
                        format_args!(
                            "`max_amplitude_a` = {max}: must be ≤ {dac_max} (A), the largest sawtooth the DAC can command"
                        ),
                    );
                    r.limit = Some(dac_max);
                    return Err(r);
                }
                Ok(MethodConfig::SpinRotator(config))
            }
            MethodKind::FourPoint => Err(Refusal::new(
                "method",
                "`method` = four-point: not available in this firmware yet (issue 4); allowed: spin-rotator",
            )),
        }
    }

    /// Which method this is.
    pub fn kind(&self) -> MethodKind {
        match self {
            Method::SpinRotator(_) => MethodKind::SpinRotator,
        }
    }

    /// Take over `new`'s coefficients but keep this method's run-time state (same kind and
    /// same sampling, see [`BoardSettings::needs_restart`]). Returns false, changing nothing,
    /// if the kinds differ.
    pub fn retune(&mut self, new: &Method) -> bool {
        match new {
            Method::SpinRotator(n) => self.retune_config(&MethodConfig::SpinRotator(n.config)),
        }
    }

    /// [`Self::retune`] from the coefficients alone.
    pub fn retune_config(&mut self, new: &MethodConfig) -> bool {
        match (self, new) {
            (Method::SpinRotator(old), MethodConfig::SpinRotator(n)) => {
                old.retune(*n);
                true
            }
        }
    }
}

impl Controller for Method {
    #[inline]
    fn step(&mut self, detector_v: f32) -> f32 {
        match self {
            Method::SpinRotator(m) => Controller::step(m, detector_v),
        }
    }

    fn status(&self) -> MethodStatus {
        match self {
            Method::SpinRotator(m) => Controller::status(m),
        }
    }

    fn idle(&mut self) -> bool {
        match self {
            Method::SpinRotator(m) => Controller::idle(m),
        }
    }

    fn period_pending(&self) -> bool {
        match self {
            Method::SpinRotator(m) => Controller::period_pending(m),
        }
    }
}
