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
