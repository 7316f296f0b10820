//! Converters between physical values and the raw codes a microcontroller handles: the DAC
//! that drives the phase-coil current amplifier and the ADC that reads the electrometer.
//!
//! DAC: `code = round(mid + I / (gain · V_per_LSB))`, clamped to `0 … 2^bits − 1`, with
//! `mid = 2^(bits−1)` the code of zero current (the driver is AC-coupled, so only changes
//! matter). ADC: `V = (code + ½) · V_per_LSB`, the centre of the code's bin.

use crate::settings::{SettingError, positive};

/// Phase-coil DAC plus current amplifier.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoilDac {
    amps_per_code: f32,
    codes_per_amp: f32,
    mid: f32,
    max_code: u16,
}

impl CoilDac {
    /// A DAC of `bits` bits over `full_scale_v` driving an amplifier of `amps_per_volt`
    /// (paper: 12 bit, 5 V, 0.428 A/V).
    pub fn new(bits: u32, full_scale_v: f32, amps_per_volt: f32) -> Result<Self, SettingError> {
        if !(1..=16).contains(&bits) {
            return Err(SettingError::new("dac_bits", bits as f32, "must be 1 … 16"));
        }
        positive("dac_full_scale_v", full_scale_v, "must be > 0 (V)")?;
        if !(amps_per_volt.is_finite() && amps_per_volt != 0.0) {
            return Err(SettingError::new(
                "amps_per_volt",
                amps_per_volt,
                "must be finite and non-zero (A/V)",
            ));
        }
        let levels = (1u32 << bits) as f32;
        let amps_per_code = amps_per_volt * full_scale_v / levels;
        Ok(CoilDac {
            amps_per_code,
            codes_per_amp: 1.0 / amps_per_code,
            mid: (1u32 << (bits - 1)) as f32,
            max_code: ((1u32 << bits) - 1) as u16,
        })
    }

    /// Code commanding `current_a` (relative to the mid-scale code), rounded and clamped.
    #[inline]
    pub fn code(&self, current_a: f32) -> u16 {
        // Round half up; NaN or out-of-range values end at a clamp.
        let x = self.mid + current_a * self.codes_per_amp + 0.5;
        let c = if x.abs() < 1.0e9 {
            crate::trig::floor_small(x)
        } else {
            x
        };
        if c >= self.max_code as f32 {
            self.max_code
        } else if c > 0.0 {
            c as u16
        } else {
            0
        }
    }

    /// Current (relative to mid-scale) that `code` commands.
    #[inline]
    pub fn current_a(&self, code: u16) -> f32 {
        (code as f32 - self.mid) * self.amps_per_code
    }

    /// Largest current magnitude the DAC can command either side of mid-scale.
    pub fn max_current_a(&self) -> f32 {
        self.mid * self.amps_per_code.abs()
    }

    /// A per code.
    pub fn amps_per_code(&self) -> f32 {
        self.amps_per_code
    }

    /// Largest code.
    pub fn max_code(&self) -> u16 {
        self.max_code
    }
}

/// Detector ADC.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectorAdc {
    volts_per_code: f32,
    max_code: u16,
}

impl DetectorAdc {
    /// An ADC of `bits` bits over `full_scale_v` (paper: 10 bit, 5 V).
    pub fn new(bits: u32, full_scale_v: f32) -> Result<Self, SettingError> {
        if !(1..=16).contains(&bits) {
            return Err(SettingError::new("adc_bits", bits as f32, "must be 1 … 16"));
        }
        positive("adc_full_scale_v", full_scale_v, "must be > 0 (V)")?;
        Ok(DetectorAdc {
            volts_per_code: full_scale_v / (1u32 << bits) as f32,
            max_code: ((1u32 << bits) - 1) as u16,
        })
    }

    /// Centre of the bin of `code` (V). Codes above the largest one read as the largest.
    #[inline]
    pub fn volts(&self, code: u16) -> f32 {
        (code.min(self.max_code) as f32 + 0.5) * self.volts_per_code
    }

    /// Code of the lower rail (0) as volts: the centre of the lowest bin.
    pub fn min_volts(&self) -> f32 {
        self.volts(0)
    }

    /// Centre of the highest bin (V).
    pub fn max_volts(&self) -> f32 {
        self.volts(self.max_code)
    }

    /// Volts per code.
    pub fn volts_per_code(&self) -> f32 {
        self.volts_per_code
    }

    /// Largest code.
    pub fn max_code(&self) -> u16 {
        self.max_code
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_dac() {
        let d = CoilDac::new(12, 5.0, 0.428).unwrap();
        assert_eq!(d.code(0.0), 2048);
        assert!((d.max_current_a() - 1.07).abs() < 1e-6);
        assert_eq!(d.code(5.0), 4095);
        assert_eq!(d.code(-5.0), 0);
        assert_eq!(d.code(f32::NAN), 0);
        for &i in &[-0.9f32, -0.3, 0.0, 0.2, 0.735] {
            let back = d.current_a(d.code(i));
            assert!((back - i).abs() <= 0.5 * d.amps_per_code() + 1e-6);
        }
    }

    #[test]
    fn paper_adc() {
        let a = DetectorAdc::new(10, 5.0).unwrap();
        assert_eq!(a.max_code(), 1023);
        assert!((a.volts(0) - 5.0 / 2048.0).abs() < 1e-9);
        assert!(DetectorAdc::new(0, 5.0).is_err());
        assert!(CoilDac::new(12, 5.0, 0.0).is_err());
    }

    /// The paper's ADC (10 bit over 5 V): 4.883 mV per code; the rails read as the centres
    /// of the end bins, ½ and 1023½ codes; codes above the largest read as the largest.
    #[test]
    fn paper_adc_rails() {
        let a = DetectorAdc::new(10, 5.0).unwrap();
        assert_eq!(a.volts_per_code(), 5.0 / 1024.0);
        assert_eq!(a.min_volts(), 0.5 * 5.0 / 1024.0);
        assert_eq!(a.max_volts(), 1023.5 * 5.0 / 1024.0);
        assert_eq!(a.volts(4000), a.max_volts());
    }
}
