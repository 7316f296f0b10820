//! The Pico's side of the board: pins, converters and limits. Edit here for other wiring.
//!
//! | signal | pin |
//! |---|---|
//! | electrometer output → ADC0 | GP26 (0 … 3.3 V) |
//! | MCP4725 SDA / SCL (I²C0, 400 kHz) | GP4 / GP5 |
//! | host link | USB (CDC-ACM serial) |

use echolock_board::Hardware;
use echolock_core::SettingError;
use echolock_core::coil::{CoilDac, DetectorAdc};

/// Crystal of the Pico (Hz).
pub const XTAL_FREQ_HZ: u32 = 12_000_000;
/// I²C clock for the DAC (Hz): fast mode, 29 bit times per 2-byte fast write (73 µs).
pub const I2C_FREQ_HZ: u32 = 400_000;
/// The DAC's I²C address (A0 low).
pub const DAC_ADDRESS: u8 = echolock_board::mcp4725::DEFAULT_ADDRESS;
/// The MCP4725's supply, which is its full scale (V): 3.3 V, the Pico's, so that its I²C
/// levels and pull-ups are the RP2040's (GP4/GP5 are not 5 V tolerant).
pub const DAC_FULL_SCALE_V: f32 = 3.3;
/// Transconductance of the coil current amplifier (A/V): the paper's 0.428 A/V with a 5 V
/// DAC, scaled by 5/3.3 for the 3.3 V DAC so that the current range (±1.07 A) stays the same.
pub const AMPS_PER_VOLT: f32 = 0.65;
/// The RP2040 ADC: 12 bits over 3.3 V (what the simulated instrument's `adc_bits` must be).
pub const ADC_BITS: u32 = 12;
/// Bits of the detector code the board gets: the E11-corrected sum of four 12-bit
/// conversions (`adc.rs`, `echolock_board::hardware::rp2040_adc`).
pub const DETECTOR_CODE_BITS: u32 = echolock_board::hardware::rp2040_adc::SUM_BITS;
const _: () = assert!(DETECTOR_CODE_BITS == ADC_BITS + 2);
/// ADC reference (V).
pub const ADC_FULL_SCALE_V: f32 = 3.3;
/// Highest sample rate accepted (Hz). Measured on the emulated RP2040 (firmware/README.md,
/// "Measured on the emulated RP2040"): the sample interrupt, with its four ADC conversions,
/// costs ≈ 15 000 cycles on average and 23 500 at worst (a telemetry frame; 0.19 ms at
/// 125 MHz), 38 % of a 0.5-ms interval; a period's end, in the main loop, ≈ 0.7 M cycles at
/// worst (the QEMU Cortex-M0's 0.35 M instructions), a few per cent of a 0.2-s period. The
/// emulator test `two_khz_locks_closed_loop` runs the image at 2 kHz closed loop.
pub const MAX_SAMPLE_RATE_HZ: f32 = 2_000.0;

/// The board's converters and limits.
pub fn hardware() -> Result<Hardware, SettingError> {
    Ok(Hardware {
        dac: CoilDac::new(12, DAC_FULL_SCALE_V, AMPS_PER_VOLT)?,
        // The code is the mean of the corrected conversions in quarters of a 12-bit LSB:
        // a 14-bit code over the same 3.3 V, so that `DetectorAdc::volts` reads its level.
        adc: DetectorAdc::new(DETECTOR_CODE_BITS, ADC_FULL_SCALE_V)?,
        name: "rp2040",
        max_sample_rate_hz: MAX_SAMPLE_RATE_HZ,
        // The DAC gets each code at the start of the next sample (`main.rs`, `tick`).
        output_delay_samples: 1,
    })
}
