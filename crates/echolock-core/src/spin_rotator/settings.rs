//! The spin-rotator's settings, each defined once (units in the names, defaults and ranges
//! beside them): [`SpinRotatorSettings`], the controller's own choices (the `[controller]`
//! section of a configuration file, the board's keys), and [`InstrumentSettings`], what the
//! controller is told about the instrument it drives (the board's keys; the simulator
//! derives them from its instrument model). Rules between settings and the coefficients
//! derived from them are in [`super::SpinRotatorConfig::new`].

use crate::error_detector::ErrorDetectorKind;
use crate::response::ResponseSource;

crate::choice! {
    /// How the lock-in products are averaged (setting `averaging`).
    pub enum Averaging {
        /// Boxcar over exactly one sawtooth period (default; needs a whole number of samples
        /// per period). Removes every harmonic exactly.
        Boxcar = "boxcar",
        /// The paper's first-order low-pass `1/(T s + 1)` of time constant
        /// `lowpass_time_constant_s`; its outputs are averaged over each period before use,
        /// so that the ripple it leaves at f, 2f, … cannot bias the loop.
        Lowpass = "lowpass",
    }
}

crate::settings! {
    /// The spin-rotator controller's settings (paper's instrument by default).
    pub struct SpinRotatorSettings {
        /// Sawtooth frequency f (Hz); at most a tenth of the sample rate.
        sawtooth_frequency_hz: f32 = 5.0, "Hz", positive, restart;
        /// Lock-in averaging: `boxcar` (default) or `lowpass`.
        averaging: Averaging = Averaging::Boxcar, "", any, restart;
        /// Low-pass time constant T (s), used with `averaging = lowpass` (a change restarts
        /// the controller only then).
        lowpass_time_constant_s: f32 = 1.0, "s", positive;
        /// Error detector of the acquisition: `phase-referenced` (default) or `paper`.
        error_detector: ErrorDetectorKind = ErrorDetectorKind::PhaseReferenced, "", any;
        /// Divide the phase-referenced error by its phase-dependent slope (acquisition).
        normalise_slope: bool = true, "", any;
        /// Sawtooth amplitude at start (A).
        initial_amplitude_a: f32 = 0.6, "A", positive;
        /// Lower clamp of the amplitude (A).
        min_amplitude_a: f32 = 0.02, "A", positive, restart;
        /// Largest coil current the drive commands (A): the sawtooth's peak, amplitude plus
        /// centre offset, stays within it; at most what the DAC can command.
        max_amplitude_a: f32 = 1.0, "A", positive, restart;
        /// Gain of the acquisition, as a loop bandwidth (Hz): the fraction `2π B/f` of each
        /// period's Newton step that is taken.
        acquisition_bandwidth_hz: f32 = 0.65, "Hz", positive;
        /// The tracking estimator's bandwidth at a per-period amplitude noise of 1 % (Hz):
        /// its process noise is `q = (2π B/f · 1 %)²` per period, and its bandwidth scales
        /// with the square root of the information (faster at high |P|, frozen at |P| = 0).
        tracking_bandwidth_hz: f32 = 0.01, "Hz", positive;
        /// |e| (relative amplitude error) below which an acquisition period counts towards
        /// handing over to the tracking estimator.
        lock_tolerance: f32 = 0.05, "relative amplitude error", open_closed(0, 1);
        /// Consecutive acquisition periods within tolerance that hand over to tracking.
        lock_periods: u32 = 2, "periods", int(1, 10000);
        /// The tracking estimator's uncertainty of a0 at and below which the loop reports lock
        /// (relative; with the period's amplitude within 1 % of the estimate).
        lock_uncertainty_rel: f32 = 0.0033, "relative", open_closed(0, 0.1);
        /// Largest offset of the sawtooth's centre, as a fraction of the amplitude, that the
        /// controller may use to move the spin phase at the ramp centre to where the counts
        /// carry the most information on |P| and δ (0: no offset).
        centre_offset_rel: f32 = 0.25, "of the amplitude", closed(0, 0.5);
        /// Periods the centre offset keeps its sign before it changes (1: it alternates every
        /// period). Each change leaves a transient in the detector's response at the start of
        /// the next period, which costs information on |P| and δ (docs/physics-notes.md §1);
        /// an AC-coupled driver needs the sign to change (its pre-emphasis integrates a held
        /// offset, which takes command range).
        centre_offset_periods: u32 = 4, "periods", int(1, 64);
        /// Compensate the apparatus response (the 1f → 2f lag of the error detector and,
        /// with `correct_readout`, the read-out): `configured` (default) or `none`.
        response: ResponseSource = ResponseSource::Configured, "", any;
        /// Correct |P| and δ for the apparatus response at f.
        correct_readout: bool = true, "", any;
        /// Once locked, rescale the time-of-flight part of the response delay with the
        /// locked amplitude (which measures the beam speed: a0 = π v / (γ B_p)), so that the
        /// read-out stays corrected when the beam energy drifts.
        follow_time_of_flight: bool = true, "", any;
        /// Pre-compensate the coil driver's AC coupling (`ac_corner_hz`).
        ac_compensation: bool = true, "", any, restart;
        /// Pre-compensate the phase coil's L/R lag (`coil_time_constant_s`), so that the mean
        /// coil current over each sample interval is the wanted staircase even across the
        /// flyback.
        coil_lag_compensation: bool = true, "", any, restart;
        /// Correct the read-out for the Gaussian envelope (`wavelength_spread_rel`).
        envelope_correction: bool = true, "", any;
    }
}

crate::settings! {
    /// What the spin-rotator is told about the instrument: its sample rate, the detector's
    /// background, the apparatus response, the beam's wavelength spread and the coil
    /// chain's AC coupling and L/R. Detector levels are in detector units (volts at the ADC,
    /// on the board and in the simulator). The paper's instrument by default.
    pub struct InstrumentSettings {
        /// Controller sample rate (Hz).
        sample_rate_hz: f32 = 1000.0, "Hz", positive, restart;
        /// Detector background (detector units, V at the ADC), subtracted from C.
        background_v: f32 = 0.0, "V", finite;
        /// Apparatus delay τ from the coil command to the detector (s), including the time
        /// of flight and the coil's L/R.
        response_tau_s: f32 = 6.328e-3, "s", non_negative;
        /// First detector pole (Hz).
        response_f1_hz: f32 = 14.61, "Hz", pole;
        /// Second detector pole (Hz).
        response_f2_hz: f32 = 84.6, "Hz", pole;
        /// Amplitude (A) at which `response_tau_s` holds, i.e. π/Ω0 at the beam energy of
        /// the response; 0 keeps the response fixed. Once locked, the flight part of the
        /// delay is rescaled by it over the amplitude (`1/v ∝ 1/a0`).
        response_reference_amplitude_a: f32 = 0.0, "A", non_negative;
        /// Part of `response_tau_s` that does not scale with the time of flight
        /// (electronics, the coil's L/R) (s).
        response_fixed_delay_s: f32 = 0.0, "s", non_negative;
        /// Relative wavelength spread σλ/λ0, for the envelope correction.
        wavelength_spread_rel: f32 = 0.0105, "σλ/λ0", closed(0, 0.5);
        /// Corner of the coil driver's AC coupling (Hz; 0: DC-coupled).
        ac_corner_hz: f32 = 0.0, "Hz", non_negative, restart;
        /// L/R time constant of the phase coil (s; 0: an ideal coil). The response is taken
        /// as measured from the command to the detector, so it includes the coil's lag,
        /// which acts at f as a delay of L/R; with the compensation on, the controller
        /// removes that delay from `response_tau_s` (and from `response_fixed_delay_s`).
        coil_time_constant_s: f32 = 0.0, "s", non_negative, restart;
    }
}

impl SpinRotatorSettings {
    /// Whether going from `self` to `new` changes how samples are taken or the state's
    /// meaning, so that the controller must restart from its initial state; otherwise it
    /// keeps its state (amplitude, lock, averages) and only its coefficients change.
    pub fn needs_restart(&self, new: &SpinRotatorSettings) -> bool {
        self.restarts(new)
            || (new.averaging == Averaging::Lowpass
                && self.lowpass_time_constant_s != new.lowpass_time_constant_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_unique_across_both_tables() {
        let all = SpinRotatorSettings::KEYS
            .iter()
            .chain(InstrumentSettings::KEYS.iter());
        for (i, a) in all.clone().enumerate() {
            for b in all.clone().skip(i + 1) {
                assert_ne!(a.name, b.name);
            }
        }
        assert!(SpinRotatorSettings::default().validate().is_ok());
        assert!(InstrumentSettings::default().validate().is_ok());
    }

    #[test]
    fn the_low_pass_time_constant_restarts_only_the_low_pass() {
        let a = SpinRotatorSettings::default();
        let b = SpinRotatorSettings {
            lowpass_time_constant_s: 0.5,
            ..a
        };
        assert!(!a.needs_restart(&b));
        let a = SpinRotatorSettings {
            averaging: Averaging::Lowpass,
            ..a
        };
        let b = SpinRotatorSettings {
            averaging: Averaging::Lowpass,
            ..b
        };
        assert!(a.needs_restart(&b));
        assert!(a.needs_restart(&SpinRotatorSettings {
            max_amplitude_a: 0.9,
            ..a
        }));
        assert!(!a.needs_restart(&SpinRotatorSettings {
            centre_offset_rel: 0.1,
            ..a
        }));
    }
}
