//! What the board logic needs from the hardware, as traits: the detector ADC, the coil DAC
//! and a place to keep the settings ([`crate::store::MemoryStore`] keeps them in RAM). The RP2040 firmware implements them with its ADC, an
//! MCP4725 on I²C ([`crate::mcp4725`]) and a flash sector; the virtual board with the
//! instrument simulator and a file; the tests with mocks.

use echolock_core::coil::{CoilDac, DetectorAdc};

/// The ADC that samples the electrometer's output.
pub trait DetectorInput {
    /// Why a conversion failed.
    type Error: core::fmt::Debug;
    /// One conversion (raw code, `0 … 2^bits − 1`).
    fn read_code(&mut self) -> Result<u16, Self::Error>;
}

/// The DAC that sets the phase-coil current amplifier's input.
pub trait CoilOutput {
    /// Why a write failed.
    type Error: core::fmt::Debug;
    /// Output `code` (`0 … 2^bits − 1`).
    fn write_code(&mut self, code: u16) -> Result<(), Self::Error>;
}

/// Non-volatile storage for the settings journal ([`crate::store`]): a flash sector, a file,
/// RAM in tests, with flash's rules (programming only clears bits; erasing sets them all).
pub trait SettingsStore {
    /// Why a read, program or erase failed.
    type Error: core::fmt::Debug;
    /// Bytes of the area (a multiple of [`crate::store::SLOT`]).
    fn capacity(&self) -> usize;
    /// Copy the bytes at `offset` into `buf` (an erased area reads as `0xFF`).
    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), Self::Error>;
    /// Program `bytes` at `offset` (within one slot, into erased bytes).
    fn program(&mut self, offset: usize, bytes: &[u8]) -> Result<(), Self::Error>;
    /// Erase the whole area.
    fn erase(&mut self) -> Result<(), Self::Error>;
}

/// The fixed facts of a board: its converters, its name, and the fastest sample rate its
/// loop sustains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hardware {
    /// Coil DAC and current amplifier.
    pub dac: CoilDac,
    /// Detector ADC.
    pub adc: DetectorAdc,
    /// Name reported to the host (`rp2040`, `virtual`).
    pub name: &'static str,
    /// Highest `sample_rate_hz` accepted (Hz).
    pub max_sample_rate_hz: f32,
    /// Sample intervals from the sample that computes a DAC code to the one at whose start
    /// it is written: 0, written at once (the virtual board); 1, written at the start of the
    /// next sample, at the same point of every sample whatever the computation took (the
    /// RP2040 firmware). The method's response model adds it to the instrument's delays
    /// (`response_tau_s`, `response_fixed_delay_s`, which are the instrument's, from the
    /// DAC's output on); the settings reported stay as given.
    pub output_delay_samples: u8,
}

/// The RP2040's ADC as the board's detector: several conversions per sample, each corrected
/// for erratum RP2040-E11, summed into one code of `SUM_BITS` (14) bits.
///
/// **The erratum.** RP2040 datasheet, errata, RP2040-E11 (and §4.9.3): the ADC's differential
/// non-linearity is below 1 LSB except at four places, named there by the codes 512, 1536,
/// 2560 and 3584, where it peaks at several LSB. Measured transfer curves (kitanokitsune,
/// `github.com/kitanokitsune/rp2040adc_correction`, five Picos; A. Cooke,
/// `acooke.org/cute/RaspberryP1.html`, who reads the spikes off the datasheet's DNL plot as
/// 7.3 … 9 LSB) show which code is wide: the one just *below* each of them, 0x1FF, 0x5FF,
/// 0x9FF, 0xDFF, covers ≈ 9–10 LSB of input (the readout jumps by 9 … 10 across it), and the
/// codes above are shifted down by that much, so that the 4096 codes span
/// 4096 + 4 × `WIDE_EXTRA_LSB` ordinary code widths.
///
/// **The correction chosen** (the datasheet names no workaround beyond averaging; this is the
/// community's approach, the spikes' mean width, not a per-chip calibration): every raw code
/// is mapped to the centre of its input bin in ordinary code widths — shifted up by
/// `WIDE_EXTRA_LSB` for each wide code below it, and, for a wide code itself, to the middle
/// of its wide bin; the sum of those centres is rescaled so that the raw codes 0 … 4095 span
/// 0 … 3.3 V (the end points kept, as Cooke's correction keeps them). One fixed width
/// (9 LSB: between the datasheet plot's 7.3 … 9 and the five Picos' 9 … 10) for all four:
/// it is a chip-to-chip spread of ± 1 LSB that only a calibration of the chip would remove;
/// the offset and gain of a given chip (± 15 LSB in the measurements) are not corrected here.
/// Averaging does not restore what a wide code loses (an input anywhere in its 10-LSB bin
/// reads the same), but with the detector's noise spread over several codes it averages out.
///
/// **The code** it makes (what `DetectorAdc::new(SUM_BITS, 3.3)` describes and the
/// telemetry's `adc_code` carries on the RP2040 board): the mean of the corrected
/// conversions in units of 1/4 of an ideal 12-bit LSB (3.3 V / 16384), `0 … 16383`, so that
/// `DetectorAdc::volts` (the bin's centre) reads their mean level in volts. The rails keep
/// their meaning for the input guard: if any conversion reads 0 or 4095 (the input at or past
/// a rail, which would bias the mean) the sum is `0` or `16383`, and no other input gives
/// those two codes.
pub mod rp2040_adc {
    /// Conversions per sample (back to back, 2 µs each at the ADC's 48 MHz).
    pub const CONVERSIONS: usize = 4;
    /// Bits of the code [`sum`] returns (12 bits, times [`CONVERSIONS`]).
    pub const SUM_BITS: u32 = 14;
    /// The largest code [`sum`] returns: a conversion at the upper rail.
    pub const SUM_MAX: u16 = (1 << SUM_BITS) - 1;
    /// Extra width of each of the four wide codes (0x1FF, 0x5FF, 0x9FF, 0xDFF), in ordinary
    /// code widths (LSB): the spikes' typical height (see the module's text).
    pub const WIDE_EXTRA_LSB: u32 = 9;
    /// The raw code at the upper rail.
    const RAW_MAX: u16 = 4095;
    /// Ordinary code widths in the input range: 4096 plus the four wide codes' extra.
    const SPAN_LSB: u32 = 4096 + 4 * WIDE_EXTRA_LSB;

    /// `2048 / SPAN_LSB` scaled by 2^32 and rounded up: for every sum of four bin centres
    /// (< 2^16) the product's top word is the exact floor of `twice × 2048 / SPAN_LSB` (the
    /// excess, < 2^16 / 2^32, never reaches the next multiple of 1 / SPAN_LSB).
    const RECIPROCAL: u64 = (2048u64 << 32).div_ceil(SPAN_LSB as u64);

    /// Twice the centre of the input bin of `raw`, in ordinary code widths from the bottom of
    /// the range (twice, so that a wide bin's centre, half-way through an odd width, stays an
    /// integer): `2 (raw + wide codes below it × WIDE_EXTRA_LSB) + 1`, and for a wide code
    /// `2 (start of its bin) + 1 + WIDE_EXTRA_LSB`.
    #[inline]
    pub fn twice_bin_centre_lsb(raw: u16) -> u32 {
        let raw = u32::from(raw.min(RAW_MAX));
        // Wide codes below `raw`: 0x1FF lies below 0x200 … 0x5FF, 0x5FF below 0x600 … 0x9FF, ….
        let wide_below = (raw + 0x200) >> 10;
        let start = raw + wide_below * WIDE_EXTRA_LSB;
        let wide = raw & 0x3FF == 0x1FF;
        2 * start + 1 + if wide { WIDE_EXTRA_LSB } else { 0 }
    }

    /// The sample's code from its [`CONVERSIONS`] raw conversions (12-bit codes; larger ones
    /// read as 4095): the E11-corrected mean in 1/4 of an ideal LSB (see the module's text),
    /// `0` or [`SUM_MAX`] if any conversion is at a rail.
    #[inline]
    pub fn sum(raw: &[u16; CONVERSIONS]) -> u16 {
        if raw.iter().any(|&c| c >= RAW_MAX) {
            return SUM_MAX;
        }
        if raw.contains(&0) {
            return 0;
        }
        let twice: u32 = raw.iter().map(|&c| twice_bin_centre_lsb(c)).sum();
        // The mean bin centre in ordinary widths is twice / 8; in units of 3.3 V / 16384 that
        // is twice / 8 × 16384 / SPAN_LSB = twice × 2048 / SPAN_LSB, and `DetectorAdc::volts`
        // adds half a unit, so the code is its floor ((x − 0.5) rounded). Exact through a
        // 32 × 32 → 64-bit product ([`RECIPROCAL`]), not a division, which the Cortex-M0+
        // lacks.
        let code = (u64::from(twice) * RECIPROCAL) >> 32;
        // Non-rail inputs give 5 … 16378: never a rail code.
        (code as u16).clamp(1, SUM_MAX - 1)
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use echolock_core::coil::DetectorAdc;

        /// The transfer the correction assumes (what `firmware/emulator/harness.js` gives the
        /// emulated chip): the raw code of an input level `x_lsb` in ordinary code widths.
        fn e11_raw(x_lsb: f64) -> u16 {
            let mut start = 0.0;
            let mut prev_end = 0u32;
            for j in 0..4u32 {
                let wide = 0x1FF + 0x400 * j;
                let wide_start = start + f64::from(wide - prev_end);
                if x_lsb < wide_start {
                    return (f64::from(prev_end) + (x_lsb - start).floor()) as u16;
                }
                if x_lsb < wide_start + 1.0 + f64::from(WIDE_EXTRA_LSB) {
                    return wide as u16;
                }
                start = wide_start + 1.0 + f64::from(WIDE_EXTRA_LSB);
                prev_end = wide + 1;
            }
            (f64::from(prev_end) + (x_lsb - start).floor()).min(4095.0) as u16
        }

        fn adc() -> DetectorAdc {
            DetectorAdc::new(SUM_BITS, 3.3).unwrap()
        }

        #[test]
        fn known_codes() {
            // Below the first wide code: 100 is the bin 100 … 101 of 4132 over 3.3 V.
            assert_eq!(twice_bin_centre_lsb(100), 201);
            assert_eq!(sum(&[100; 4]), 398); // floor(4 × 100.5 × 4096 / 4132) = floor(398.5)
            // The wide code 0x1FF: bin 511 … 521, centre 516.
            assert_eq!(twice_bin_centre_lsb(0x1FF), 2 * 516);
            assert_eq!(sum(&[0x1FF; 4]), 2046); // floor(4 × 516 × 4096 / 4132) = 2046.0
            // Above it: shifted by 9.
            assert_eq!(twice_bin_centre_lsb(0x200), 2 * 521 + 1);
            assert_eq!(twice_bin_centre_lsb(0x5FE), 2 * (0x5FE + 9) + 1);
            assert_eq!(twice_bin_centre_lsb(0x5FF), 2 * (0x5FF + 9) + 10);
            assert_eq!(twice_bin_centre_lsb(0x600), 2 * (0x600 + 18) + 1);
            assert_eq!(twice_bin_centre_lsb(0xDFF), 2 * (0xDFF + 27) + 10);
            assert_eq!(twice_bin_centre_lsb(4094), 2 * (4094 + 36) + 1);
            // Not wide: 0x3FF and 0x7FF (between the spikes).
            assert_eq!(twice_bin_centre_lsb(0x3FF), 2 * (0x3FF + 9) + 1);
            assert_eq!(twice_bin_centre_lsb(0x7FF), 2 * (0x7FF + 18) + 1);
            // Mixed: 511, 511, 512, 512 → (1032 + 1032 + 1043 + 1043) / 8 = 518.75 widths.
            assert_eq!(sum(&[0x1FF, 0x1FF, 0x200, 0x200]), 2056); // floor(4150 × 2048 / 4132)
            // Mid-scale stays mid-scale: 2048 is the bin centred on 2066.5 / 4132 of 3.3 V
            // (0.500121, an ideal ADC's 2048.5 / 4096 = 0.500122): 8193.98 units, code 8193.
            assert_eq!(sum(&[2048; 4]), 8193);
        }

        #[test]
        fn rails_stay_rails_and_nothing_else_reaches_them() {
            assert_eq!(sum(&[0; 4]), 0);
            assert_eq!(sum(&[0, 2000, 2000, 2000]), 0);
            assert_eq!(sum(&[4095; 4]), SUM_MAX);
            assert_eq!(sum(&[1, 4095, 1, 1]), SUM_MAX);
            assert_eq!(sum(&[u16::MAX; 4]), SUM_MAX);
            assert_eq!(sum(&[1; 4]), 5);
            assert_eq!(sum(&[4094; 4]), 16378);
            let a = adc();
            assert!(a.volts(sum(&[0; 4])) <= a.min_volts());
            assert!(a.volts(sum(&[4095; 4])) >= a.max_volts());
        }

        #[test]
        fn the_product_is_the_exact_floor() {
            // Every reachable `twice` (4 × 1 … 4 × 8263).
            for twice in 4u64..=4 * 8263 {
                assert_eq!(
                    (twice * RECIPROCAL) >> 32,
                    twice * 2048 / u64::from(SPAN_LSB),
                    "{twice}"
                );
            }
        }

        #[test]
        fn monotonic_with_the_wide_codes_as_the_big_steps() {
            let mut last = sum(&[1; 4]);
            for c in 2..4095u16 {
                let s = sum(&[c; 4]);
                let step = s - last;
                let wide_or_after = c & 0x3FF == 0x1FF || c & 0x3FF == 0x200;
                if wide_or_after {
                    // Half of the wide bin on either side: (1 + 9 + 1) / 2 widths ≈ 21.8 units.
                    assert!((21..=23).contains(&step), "{c}: {step}");
                } else {
                    assert!((3..=5).contains(&step), "{c}: {step}");
                }
                last = s;
            }
        }

        /// Through the transfer the correction assumes, the level read back is the input's
        /// within the quantisation: half an ordinary code width (plus the 14-bit rounding)
        /// outside the wide codes, half a wide bin in them; and unbiased over the range.
        #[test]
        fn inverts_the_assumed_transfer() {
            let a = adc();
            let (mut sum_err, mut n) = (0.0f64, 0.0f64);
            let lsb_v = 3.3 / f64::from(SPAN_LSB);
            let mut x = 1.01;
            while x < f64::from(SPAN_LSB) - 1.0 {
                let raw = e11_raw(x);
                let v = f64::from(a.volts(sum(&[raw; 4])));
                let err_lsb = v / lsb_v - x;
                let wide = raw & 0x3FF == 0x1FF;
                let bound = if wide { 5.0 } else { 0.5 } + 0.3;
                assert!(
                    err_lsb.abs() <= bound,
                    "x {x}: raw {raw}, error {err_lsb} LSB"
                );
                sum_err += err_lsb;
                n += 1.0;
                x += 0.137;
            }
            assert!((sum_err / n).abs() < 0.05, "mean error {} LSB", sum_err / n);
        }

        /// The uncorrected sum would be 36 LSB low at the top: what the correction removes.
        #[test]
        fn without_the_correction_the_top_is_four_spikes_low() {
            let x = 4100.3;
            let raw = e11_raw(x);
            assert_eq!(u32::from(raw), 4100 - 4 * WIDE_EXTRA_LSB);
        }
    }
}
