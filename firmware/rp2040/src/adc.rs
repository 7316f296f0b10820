//! The RP2040's ADC as the board's detector input: per sample, [`CONVERSIONS`] conversions
//! back to back (free-running into the ADC's FIFO, 96 ADC clocks = 2 µs each), each
//! corrected for erratum RP2040-E11 and summed ([`rp2040_adc::sum`], a pure function with its
//! tests in `echolock-board`, where the choice of correction and its references are written
//! down): one 14-bit code, `0 … 16383` over 0 … 3.3 V, which the board's `DetectorAdc`
//! (`hardware.rs`) describes.
//!
//! The conversions are started at the top of the sample ([`PicoAdc::start`]) and collected
//! ([`PicoAdc::finish`]) after the DAC write has been queued, so that the ≈ 8 µs they take
//! overlap that work instead of being waited for. Every wait is bounded.
//!
//! Not the HAL's `Adc::read`: it converts once and waits for the result without a limit.

use echolock_board::DetectorInput;
use echolock_board::hardware::rp2040_adc::{self, CONVERSIONS};
use rp2040_hal::adc::AdcChannel;
use rp2040_hal::pac;

/// Polls of the FIFO's level before a conversion is given up. A conversion takes 2 µs
/// (250 cycles at 125 MHz); a poll (an APB read, a test, a branch) takes at least 6 cycles,
/// so this waits ≥ 24 µs (12× a conversion) and, at ≈ 12 cycles a poll, ≈ 50 µs at most.
const POLLS_PER_CONVERSION: u32 = 500;
/// Polls of the reset and ready flags at start-up (each is set within a few ADC clocks).
const POLLS_AT_START: u32 = 10_000;

/// Why a sample could not be converted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Error {
    /// The ADC did not leave reset, or did not become ready, at start-up.
    NotReady,
    /// A conversion did not arrive in its time ([`POLLS_PER_CONVERSION`]).
    Timeout,
    /// A conversion reported an error (its FIFO entry's `ERR` flag).
    Conversion,
}

/// The ADC, converting one channel.
pub struct PicoAdc<P> {
    adc: pac::ADC,
    /// The input pin, configured for the ADC (its digital input disabled); held so that
    /// nothing else reconfigures it.
    _pin: P,
    /// Conversions are running (started by [`Self::start`], not yet collected).
    running: bool,
}

impl<P: AdcChannel> PicoAdc<P> {
    /// Bring the ADC out of reset, enable it, select `pin`'s channel and set up the FIFO
    /// (each entry with its conversion's error flag in bit 15).
    pub fn new(adc: pac::ADC, resets: &mut pac::RESETS, pin: P) -> Result<Self, Error> {
        resets.reset().modify(|_, w| w.adc().set_bit());
        resets.reset().modify(|_, w| w.adc().clear_bit());
        wait(POLLS_AT_START, || {
            resets.reset_done().read().adc().bit_is_set()
        })
        .ok_or(Error::NotReady)?;
        let channel = pin.channel();
        // SAFETY: AINSEL takes 0 … 4 (the four GPIO inputs and the temperature sensor);
        // `channel` is that of an `AdcChannel`, which the HAL only makes for GP26 … GP29 (0 … 3).
        #[allow(unsafe_code)]
        adc.cs()
            .write(|w| unsafe { w.ainsel().bits(channel) }.en().set_bit());
        wait(POLLS_AT_START, || adc.cs().read().ready().bit_is_set()).ok_or(Error::NotReady)?;
        // DIV 0: conversions back to back (96 ADC clocks each) in free-running mode.
        adc.div().write(|w| w);
        adc.fcs().write(|w| w.en().set_bit().err().set_bit());
        Ok(PicoAdc {
            adc,
            _pin: pin,
            running: false,
        })
    }

    /// Start the sample's conversions (free-running: START_MANY), after emptying the FIFO of
    /// what the previous sample's stop let through (at most one conversion, completed since).
    #[inline]
    pub fn start(&mut self) {
        for _ in 0..8 {
            if self.adc.fcs().read().level().bits() == 0 {
                break;
            }
            let _ = self.adc.fifo().read();
        }
        // Clear the sticky flags (written as ones): an overflow of the previous sample's
        // extra conversions means nothing.
        self.adc
            .fcs()
            .modify(|_, w| w.over().clear_bit_by_one().under().clear_bit_by_one());
        self.adc.cs().modify(|_, w| w.start_many().set_bit());
        self.running = true;
    }

    /// Collect the [`CONVERSIONS`] conversions [`Self::start`] started, stop the ADC, and
    /// return their E11-corrected sum. Bounded: at most [`POLLS_PER_CONVERSION`] polls for
    /// the first conversion still missing (a stuck ADC is given up on at once).
    #[inline]
    pub fn finish(&mut self) -> Result<u16, Error> {
        if !self.running {
            self.start();
        }
        let mut raw = [0u16; CONVERSIONS];
        let mut result = Ok(());
        for r in raw.iter_mut() {
            if wait(POLLS_PER_CONVERSION, || {
                self.adc.fcs().read().level().bits() > 0
            })
            .is_none()
            {
                result = Err(Error::Timeout);
                break;
            }
            let e = self.adc.fifo().read();
            if e.err().bit_is_set() {
                result = Err(Error::Conversion);
            }
            *r = e.val().bits();
        }
        // Stop: the conversion under way completes into the FIFO, emptied at the next start.
        self.adc.cs().modify(|_, w| w.start_many().clear_bit());
        self.running = false;
        result.map(|()| rp2040_adc::sum(&raw))
    }
}

impl<P: AdcChannel> DetectorInput for PicoAdc<P> {
    type Error = Error;

    fn read_code(&mut self) -> Result<u16, Error> {
        self.start();
        self.finish()
    }
}

/// Poll `done` at most `polls` times; `Some(())` once it holds.
#[inline]
fn wait(polls: u32, mut done: impl FnMut() -> bool) -> Option<()> {
    for _ in 0..polls {
        if done() {
            return Some(());
        }
    }
    None
}
