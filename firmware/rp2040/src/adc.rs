//! The RP2040's ADC as the board's detector input.

use echolock_board::DetectorInput;
use rp2040_hal::Adc;
use rp2040_hal::adc::{AdcChannel, Error};

/// One ADC channel, converted on demand (a single conversion takes 96 ADC clocks: 2 µs at
/// 48 MHz).
pub struct PicoAdc<P> {
    adc: Adc,
    pin: P,
}

impl<P: AdcChannel> PicoAdc<P> {
    /// The ADC reading `pin` (an `AdcPin` on GP26 … GP29).
    pub fn new(adc: Adc, pin: P) -> Self {
        PicoAdc { adc, pin }
    }
}

impl<P: AdcChannel> DetectorInput for PicoAdc<P> {
    type Error = Error;

    fn read_code(&mut self) -> Result<u16, Error> {
        self.adc.read(&mut self.pin)
    }
}
