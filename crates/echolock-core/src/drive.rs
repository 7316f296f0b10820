//! Open-loop sawtooth drive of the phase coil: the sawtooth generator times an amplitude,
//! with the optional pre-compensation of the coil's L/R lag ([`crate::coil_lag`]) and of an
//! AC-coupled driver ([`crate::pre_emphasis`]), applied in the reverse of the physical order
//! (DAC → AC coupling → coil): the wanted staircase is first un-lagged, then pre-emphasised.
//! The ramp may be centred on an offset current (the spin-rotator's centre offset). The
//! spin-rotator uses it; open-loop measurements (harmonic sweeps, `fig:figure3`) use it
//! alone.

use crate::coil_lag::{CoilLag, CoilLagState};
use crate::pre_emphasis::{PreEmphasis, PreEmphasisState};
use crate::process::Process;
use crate::sawtooth::{Sawtooth, SawtoothState, SawtoothTick};
use crate::settings::SettingError;

/// Drive configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SawtoothDrive {
    /// The sawtooth generator.
    pub sawtooth: Sawtooth,
    pre_emphasis: PreEmphasis,
    coil_lag: CoilLag,
}

/// Drive state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SawtoothDriveState {
    /// Sawtooth phase.
    pub sawtooth: SawtoothState,
    pre_emphasis: PreEmphasisState,
    coil_lag: CoilLagState,
}

impl SawtoothDrive {
    /// A drive at `frequency_hz`, sampled at `sample_rate_hz`; `whole_period` demands a whole
    /// number of samples per period; `ac_corner_hz > 0` pre-compensates an AC coupling of
    /// that corner.
    pub fn new(
        frequency_hz: f32,
        sample_rate_hz: f32,
        whole_period: bool,
        ac_corner_hz: f32,
    ) -> Result<Self, SettingError> {
        let sawtooth = Sawtooth::new(frequency_hz, sample_rate_hz, whole_period)?;
        if !(ac_corner_hz.is_finite() && ac_corner_hz >= 0.0) {
            return Err(SettingError::new(
                "ac_corner_hz",
                ac_corner_hz,
                "must be ≥ 0 (Hz)",
            ));
        }
        if ac_corner_hz > 0.1 * frequency_hz {
            return Err(SettingError::new(
                "ac_corner_hz",
                ac_corner_hz,
                "must be below a tenth of the sawtooth frequency",
            )
            .with_limit(0.1 * frequency_hz));
        }
        Ok(SawtoothDrive {
            sawtooth,
            pre_emphasis: PreEmphasis::new(ac_corner_hz, sample_rate_hz)?,
            coil_lag: CoilLag::new(0.0, sample_rate_hz)?,
        })
    }

    /// The same drive, compensating a coil of L/R time constant `coil_time_constant_s`
    /// (0: none); `sample_rate_hz` as given to [`Self::new`].
    pub fn with_coil_lag(
        self,
        coil_time_constant_s: f32,
        sample_rate_hz: f32,
    ) -> Result<Self, SettingError> {
        Ok(SawtoothDrive {
            coil_lag: CoilLag::new(coil_time_constant_s, sample_rate_hz)?,
            ..self
        })
    }

    /// Largest |command| per ampere of amplitude from the L/R compensation (1 without).
    pub fn lag_headroom(&self) -> f32 {
        self.coil_lag.headroom()
    }

    /// Pre-emphasis gain per sample (0 without AC compensation).
    pub fn ac_gain(&self) -> f32 {
        self.pre_emphasis.gain()
    }

    /// The next sample's tick. The caller latches the amplitude at `tick.period_start`, then
    /// asks for the command (the [`Process`] implementation: tick and amplitude in, command
    /// out).
    #[inline]
    pub fn tick(&self, state: &mut SawtoothDriveState) -> SawtoothTick {
        self.sawtooth.process(&mut state.sawtooth, ())
    }
}

impl Process<(SawtoothTick, f32, f32), f32, SawtoothDriveState> for SawtoothDrive {
    /// Command (A) for the ramp value of `tick` at `amplitude_a` about the centre
    /// `offset_a`, pre-emphasised.
    #[inline]
    fn process(
        &self,
        state: &mut SawtoothDriveState,
        (tick, amplitude_a, offset_a): (SawtoothTick, f32, f32),
    ) -> f32 {
        let wanted = self
            .coil_lag
            .process(&mut state.coil_lag, amplitude_a * tick.ramp + offset_a);
        self.pre_emphasis.process(&mut state.pre_emphasis, wanted)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exact high-pass of the pre-emphasised command, averaged over each interval, is the
    /// plain staircase.
    #[test]
    fn pre_emphasis_undoes_the_high_pass() {
        let fc = 0.1f32;
        let fs = 1000.0f32;
        let d = SawtoothDrive::new(5.0, fs, true, fc).unwrap();
        let mut st = SawtoothDriveState::default();
        let w = core::f64::consts::TAU * fc as f64 / fs as f64;
        let decay = libm::exp(-w);
        let mut z = 0.0f64; // high-pass internal low-pass state
        let mut worst = 0.0f64;
        for _ in 0..20_000 {
            let t = d.tick(&mut st);
            let u = d.process(&mut st, (t, 0.7, 0.0)) as f64;
            let avg = (u - z) * (1.0 - decay) / w; // mean output over the interval
            worst = worst.max((avg - 0.7 * t.ramp as f64).abs());
            z = u + (z - u) * decay;
        }
        assert!(worst < 2e-5, "{worst}");
    }

    /// `with_coil_lag` installs the L/R compensation: the drive's headroom becomes the lag's
    /// own `(1 + α)/(1 − α)`, above 1; without it, 1.
    #[test]
    fn with_coil_lag_installs_the_compensation() {
        let fs = 1000.0f32;
        let d = SawtoothDrive::new(5.0, fs, true, 0.0).unwrap();
        assert_eq!(d.lag_headroom(), 1.0);
        let lagged = d.with_coil_lag(1e-4, fs).unwrap();
        let lag = CoilLag::new(1e-4, fs).unwrap();
        assert_eq!(lagged.lag_headroom(), lag.headroom());
        assert!(lagged.lag_headroom() > 1.0, "{}", lagged.lag_headroom());
    }
}
