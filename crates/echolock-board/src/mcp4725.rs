//! Driver for the Microchip MCP4725 12-bit DAC on I²C, over `embedded-hal` 1.0 (datasheet
//! DS22039D, §6 "Serial communications"). The control loop uses the 2-byte *fast write*;
//! the 3-byte *write DAC register* and *write DAC register and EEPROM* commands and the
//! 5-byte read-back are there for start-up, power-down and diagnostics.
//!
//! | command | bytes after the address byte |
//! |---|---|
//! | fast write | `0 0 PD1 PD0 D11 D10 D9 D8`, `D7 … D0` |
//! | write DAC register | `0 1 0 x x PD1 PD0 x`, `D11 … D4`, `D3 D2 D1 D0 x x x x` |
//! | write DAC register and EEPROM | `0 1 1 x x PD1 PD0 x`, `D11 … D4`, `D3 D2 D1 D0 x x x x` |
//! | read (5 bytes back) | status `RDY POR x x x PD1 PD0 x`, `D11 … D4`, `D3 … D0 x x x x`, EEPROM `x PD1 PD0 x D11 … D8`, `D7 … D0` |

use crate::hardware::CoilOutput;
use embedded_hal::i2c::I2c;

/// Address with the A0 pin low (parts marked `A0`: 0x60; other factory options 0x62 …).
pub const DEFAULT_ADDRESS: u8 = 0x60;
/// Largest DAC code (12 bits).
pub const MAX_CODE: u16 = 0x0FFF;

/// Output state (datasheet Table 5-2). In the power-down modes the output is disconnected
/// from the amplifier and pulled to ground through the resistor named.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PowerDown {
    /// Normal operation: the output drives `VDD · code / 4096`.
    Normal = 0,
    /// Powered down, output pulled down with 1 kΩ.
    Pulldown1k = 1,
    /// Powered down, output pulled down with 100 kΩ.
    Pulldown100k = 2,
    /// Powered down, output pulled down with 500 kΩ.
    Pulldown500k = 3,
}

impl PowerDown {
    fn from_bits(bits: u8) -> PowerDown {
        match bits & 3 {
            0 => PowerDown::Normal,
            1 => PowerDown::Pulldown1k,
            2 => PowerDown::Pulldown100k,
            _ => PowerDown::Pulldown500k,
        }
    }
}

/// What went wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Error<E> {
    /// The I²C transfer failed (no acknowledge, arbitration lost, bus error, …).
    I2c(E),
    /// The code does not fit 12 bits (0 … 4095); nothing was sent.
    CodeOutOfRange {
        /// The code refused.
        code: u16,
    },
}

/// The read-back of the device's registers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Status {
    /// An EEPROM write is in progress (RDY/BSY low).
    pub eeprom_busy: bool,
    /// Power-on reset flag.
    pub power_on_reset: bool,
    /// Power-down mode of the DAC register.
    pub power_down: PowerDown,
    /// DAC register code.
    pub code: u16,
    /// Power-down mode stored in EEPROM (used at power-up).
    pub eeprom_power_down: PowerDown,
    /// Code stored in EEPROM (used at power-up).
    pub eeprom_code: u16,
}

/// An MCP4725 at an I²C address.
#[derive(Debug)]
pub struct Mcp4725<I2C> {
    i2c: I2C,
    address: u8,
    power_down: PowerDown,
}

impl<I2C: I2c> Mcp4725<I2C> {
    /// The device at `address` (7-bit) on `i2c`. Nothing is sent.
    pub fn new(i2c: I2C, address: u8) -> Self {
        Mcp4725 {
            i2c,
            address,
            power_down: PowerDown::Normal,
        }
    }

    fn check(code: u16) -> Result<(), Error<I2C::Error>> {
        if code > MAX_CODE {
            Err(Error::CodeOutOfRange { code })
        } else {
            Ok(())
        }
    }

    /// The two bytes of a fast write of `code` in the current power-down mode (for a caller
    /// that queues them on the bus itself, without waiting).
    pub fn fast_write_bytes(&self, code: u16) -> Result<[u8; 2], Error<I2C::Error>> {
        Self::check(code)?;
        Ok([
            ((self.power_down as u8) << 4) | (code >> 8) as u8,
            (code & 0xFF) as u8,
        ])
    }

    /// Fast write of `code` (2 bytes; ≈ 29 bit times of the bus, 73 µs at 400 kHz) in the
    /// current power-down mode.
    pub fn fast_write(&mut self, code: u16) -> Result<(), Error<I2C::Error>> {
        let bytes = self.fast_write_bytes(code)?;
        self.i2c.write(self.address, &bytes).map_err(Error::I2c)
    }

    fn write_command(
        &mut self,
        command: u8,
        code: u16,
        power_down: PowerDown,
    ) -> Result<(), Error<I2C::Error>> {
        Self::check(code)?;
        let bytes = [
            command | ((power_down as u8) << 1),
            (code >> 4) as u8,
            ((code & 0x0F) << 4) as u8,
        ];
        self.i2c.write(self.address, &bytes).map_err(Error::I2c)?;
        self.power_down = power_down;
        Ok(())
    }

    /// Write the DAC register with `code` and `power_down` (3 bytes).
    pub fn write_dac(&mut self, code: u16, power_down: PowerDown) -> Result<(), Error<I2C::Error>> {
        self.write_command(0x40, code, power_down)
    }

    /// Write the DAC register and the EEPROM (the power-up state): the EEPROM write takes
    /// up to 50 ms, during which [`Status::eeprom_busy`] reads true.
    pub fn write_dac_and_eeprom(
        &mut self,
        code: u16,
        power_down: PowerDown,
    ) -> Result<(), Error<I2C::Error>> {
        self.write_command(0x60, code, power_down)
    }

    /// Enter a power-down mode (or leave it with [`PowerDown::Normal`]) with a fast write of
    /// `code`.
    pub fn set_power_down(
        &mut self,
        power_down: PowerDown,
        code: u16,
    ) -> Result<(), Error<I2C::Error>> {
        Self::check(code)?;
        let previous = core::mem::replace(&mut self.power_down, power_down);
        let r = self.fast_write(code);
        if r.is_err() {
            self.power_down = previous;
        }
        r
    }

    /// Talk to the device at `address` from now on (a search of the bus at start-up).
    pub fn set_address(&mut self, address: u8) {
        self.address = address;
    }

    /// The address the driver writes to.
    pub fn address(&self) -> u8 {
        self.address
    }

    /// The power-down mode the driver writes with.
    pub fn power_down(&self) -> PowerDown {
        self.power_down
    }

    /// Read the registers back (5 bytes).
    pub fn read_status(&mut self) -> Result<Status, Error<I2C::Error>> {
        let mut b = [0u8; 5];
        self.i2c.read(self.address, &mut b).map_err(Error::I2c)?;
        Ok(Status {
            eeprom_busy: b[0] & 0x80 == 0,
            power_on_reset: b[0] & 0x40 != 0,
            power_down: PowerDown::from_bits(b[0] >> 1),
            code: ((b[1] as u16) << 4) | (b[2] >> 4) as u16,
            eeprom_power_down: PowerDown::from_bits(b[3] >> 5),
            eeprom_code: (((b[3] & 0x0F) as u16) << 8) | b[4] as u16,
        })
    }

    /// Give the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }
}

impl<I2C: I2c> CoilOutput for Mcp4725<I2C> {
    type Error = Error<I2C::Error>;

    fn write_code(&mut self, code: u16) -> Result<(), Self::Error> {
        self.fast_write(code)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal::i2c::ErrorKind;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction};

    #[test]
    fn fast_write_sends_two_bytes() {
        let expectations = [
            Transaction::write(0x60, vec![0x0A, 0xBC]),
            Transaction::write(0x60, vec![0x0F, 0xFF]),
            Transaction::write(0x60, vec![0x00, 0x00]),
        ];
        let mut i2c = Mock::new(&expectations);
        let mut dac = Mcp4725::new(i2c.clone(), DEFAULT_ADDRESS);
        dac.fast_write(0x0ABC).unwrap();
        dac.fast_write(4095).unwrap();
        dac.write_code(0).unwrap();
        i2c.done();
    }

    #[test]
    fn register_and_eeprom_writes_send_three_bytes() {
        let expectations = [
            Transaction::write(0x62, vec![0x40, 0xAB, 0xC0]),
            Transaction::write(0x62, vec![0x60 | (2 << 1), 0x80, 0x00]),
        ];
        let mut i2c = Mock::new(&expectations);
        let mut dac = Mcp4725::new(i2c.clone(), 0x62);
        dac.write_dac(0x0ABC, PowerDown::Normal).unwrap();
        dac.write_dac_and_eeprom(0x800, PowerDown::Pulldown100k)
            .unwrap();
        assert_eq!(dac.power_down(), PowerDown::Pulldown100k);
        i2c.done();
    }

    #[test]
    fn power_down_bits_go_into_fast_writes() {
        let expectations = [
            Transaction::write(0x60, vec![0x10, 0x00]),
            Transaction::write(0x60, vec![0x31, 0x23]),
            Transaction::write(0x60, vec![0x08, 0x00]),
        ];
        let mut i2c = Mock::new(&expectations);
        let mut dac = Mcp4725::new(i2c.clone(), DEFAULT_ADDRESS);
        dac.set_power_down(PowerDown::Pulldown1k, 0).unwrap();
        dac.set_power_down(PowerDown::Pulldown500k, 0x123).unwrap();
        dac.set_power_down(PowerDown::Normal, 0x800).unwrap();
        i2c.done();
    }

    #[test]
    fn out_of_range_codes_send_nothing() {
        let mut i2c = Mock::new(&[]);
        let mut dac = Mcp4725::new(i2c.clone(), DEFAULT_ADDRESS);
        assert_eq!(
            dac.fast_write(4096),
            Err(Error::CodeOutOfRange { code: 4096 })
        );
        assert_eq!(
            dac.write_dac(0xFFFF, PowerDown::Normal),
            Err(Error::CodeOutOfRange { code: 0xFFFF })
        );
        assert_eq!(
            dac.set_power_down(PowerDown::Pulldown1k, 5000),
            Err(Error::CodeOutOfRange { code: 5000 })
        );
        assert_eq!(dac.power_down(), PowerDown::Normal);
        i2c.done();
    }

    #[test]
    fn bus_errors_are_returned_and_keep_the_mode() {
        let expectations = [
            Transaction::write(0x60, vec![0x00, 0x01]).with_error(ErrorKind::NoAcknowledge(
                embedded_hal::i2c::NoAcknowledgeSource::Address,
            )),
            Transaction::write(0x60, vec![0x20, 0x00]).with_error(ErrorKind::Bus),
        ];
        let mut i2c = Mock::new(&expectations);
        let mut dac = Mcp4725::new(i2c.clone(), DEFAULT_ADDRESS);
        assert!(matches!(
            dac.fast_write(1),
            Err(Error::I2c(ErrorKind::NoAcknowledge(_)))
        ));
        assert_eq!(
            dac.set_power_down(PowerDown::Pulldown100k, 0),
            Err(Error::I2c(ErrorKind::Bus))
        );
        assert_eq!(dac.power_down(), PowerDown::Normal);
        i2c.done();
    }

    #[test]
    fn status_is_parsed() {
        // Ready, POR set, DAC PD = 100k, code 0xABC; EEPROM PD = 1k, code 0x123.
        let expectations = [Transaction::read(
            0x60,
            vec![0x80 | 0x40 | (2 << 1), 0xAB, 0xC0, 1 << 5 | 0x01, 0x23],
        )];
        let mut i2c = Mock::new(&expectations);
        let mut dac = Mcp4725::new(i2c.clone(), DEFAULT_ADDRESS);
        let s = dac.read_status().unwrap();
        assert_eq!(
            s,
            Status {
                eeprom_busy: false,
                power_on_reset: true,
                power_down: PowerDown::Pulldown100k,
                code: 0xABC,
                eeprom_power_down: PowerDown::Pulldown1k,
                eeprom_code: 0x123,
            }
        );
        let _ = dac.release();
        i2c.done();
    }
}
