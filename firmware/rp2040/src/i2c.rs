//! I²C0 as a bus controller with every wait bounded and every transfer checked for an abort.
//!
//! rp2040-hal 0.12's blocking writes look for an abort only while the 16-byte transmit FIFO
//! is full, so a 2- or 3-byte MCP4725 write that is not acknowledged returns `Ok` and leaves
//! the abort flagged, and its waits have no time limit. Here the HAL only configures the block
//! and the pins (its driver is kept, unused, to own them); the transfers drive the registers
//! (RP2040 datasheet §4.3.10): queue the bytes, then wait, at most [`TIMEOUT_US`], for the
//! STOP or the abort; an abort's source is read and cleared (`IC_CLR_TX_ABRT`) after every
//! transfer, so a NAK is an error every time and never leaks into the next transfer.

use embedded_hal::i2c::{ErrorKind, ErrorType, I2c, NoAcknowledgeSource, Operation};
use rp2040_hal::pac;

/// Longest a transfer may take (µs): 8 bytes at 400 kHz are 180 µs.
pub const TIMEOUT_US: u32 = 1_000;

/// Abort source bit: the address was not acknowledged (7-bit addressing).
const ABRT_7B_ADDR_NOACK: u32 = 1 << 0;
/// Abort source bit: a data byte was not acknowledged.
const ABRT_TXDATA_NOACK: u32 = 1 << 3;

/// Why a transfer failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Error {
    /// The controller aborted the transfer; the abort source register (`IC_TX_ABRT_SOURCE`).
    Abort(u32),
    /// No STOP and no abort within [`TIMEOUT_US`] (the bus is held, or the block is wedged);
    /// the transfer was aborted.
    Timeout,
    /// An empty transfer (nothing to send or receive).
    Empty,
}

impl embedded_hal::i2c::Error for Error {
    fn kind(&self) -> ErrorKind {
        match *self {
            Error::Abort(s) if s & ABRT_7B_ADDR_NOACK != 0 => {
                ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address)
            }
            Error::Abort(s) if s & ABRT_TXDATA_NOACK != 0 => {
                ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data)
            }
            Error::Abort(_) => ErrorKind::Bus,
            Error::Timeout | Error::Empty => ErrorKind::Other,
        }
    }
}

fn regs() -> &'static pac::i2c0::RegisterBlock {
    // SAFETY: I²C0's registers, owned by the `Bus` that calls this (through the HAL driver
    // it holds) or, after a panic, by nobody else any more.
    #[allow(unsafe_code)]
    unsafe {
        &*pac::I2C0::ptr()
    }
}

/// The timer's free-running microsecond counter (low word; reads have no side effect).
pub fn now_us() -> u32 {
    // SAFETY: TIMERAWL is a read-only counter; reading it changes nothing.
    #[allow(unsafe_code)]
    let t = unsafe { &*pac::TIMER::ptr() };
    t.timerawl().read().bits()
}

/// Set the target address (the block must be disabled to change it). Bounded: disabling
/// takes effect within a few I²C clock periods, waited for at most [`TIMEOUT_US`].
fn set_target(address: u8) -> Result<(), Error> {
    let r = regs();
    if r.ic_tar().read().ic_tar().bits() == address as u16
        && r.ic_enable().read().enable().bit_is_set()
    {
        return Ok(());
    }
    r.ic_enable().write(|w| w.enable().disabled());
    let t0 = now_us();
    while r.ic_enable_status().read().ic_en().bit_is_set() {
        if now_us().wrapping_sub(t0) > TIMEOUT_US {
            return Err(Error::Timeout);
        }
    }
    // SAFETY: any 10-bit value is a valid target address; the top bits stay 0 (7-bit).
    #[allow(unsafe_code)]
    r.ic_tar()
        .write(|w| unsafe { w.ic_tar().bits(address as u16) });
    r.ic_enable().write(|w| w.enable().enabled());
    Ok(())
}

/// Abort a transfer that did not finish, bounded, and clear what it left.
fn abort() {
    let r = regs();
    r.ic_enable().modify(|_, w| w.abort().set_bit());
    let t0 = now_us();
    while r.ic_enable().read().abort().bit_is_set() && now_us().wrapping_sub(t0) <= TIMEOUT_US {}
    r.ic_clr_tx_abrt().read();
    r.ic_clr_stop_det().read();
}

/// Wait for the end of a transfer (STOP detected, or an abort), at most [`TIMEOUT_US`] from
/// `t0`; read and clear the abort source.
fn finish(t0: u32) -> Result<(), Error> {
    let r = regs();
    loop {
        let raw = r.ic_raw_intr_stat().read();
        if raw.tx_abrt().bit_is_set() {
            let source = r.ic_tx_abrt_source().read().bits();
            r.ic_clr_tx_abrt().read();
            // The controller sends a STOP after an abort; wait for it (bounded) and clear it.
            while r.ic_raw_intr_stat().read().stop_det().bit_is_clear()
                && now_us().wrapping_sub(t0) <= TIMEOUT_US
            {}
            r.ic_clr_stop_det().read();
            return Err(Error::Abort(source));
        }
        if raw.stop_det().bit_is_set() {
            r.ic_clr_stop_det().read();
            return Ok(());
        }
        if now_us().wrapping_sub(t0) > TIMEOUT_US {
            abort();
            return Err(Error::Timeout);
        }
    }
}

/// Write `bytes` to `address` (START, address, bytes, STOP), bounded, checked.
pub fn write(address: u8, bytes: &[u8]) -> Result<(), Error> {
    if bytes.is_empty() || bytes.len() > 16 {
        return Err(Error::Empty);
    }
    let r = regs();
    set_target(address)?;
    // Whatever an earlier transfer left flagged is not this one's.
    r.ic_clr_tx_abrt().read();
    r.ic_clr_stop_det().read();
    let t0 = now_us();
    let last = bytes.len() - 1;
    for (i, &b) in bytes.iter().enumerate() {
        // SAFETY: any byte is valid data.
        #[allow(unsafe_code)]
        r.ic_data_cmd().write(|w| {
            w.stop().bit(i == last);
            unsafe { w.dat().bits(b) }
        });
    }
    finish(t0)
}

/// Queue a write of `bytes` to `address` (START, address, bytes, STOP) and return at once,
/// for the sample loop, which must not wait the 70 µs of a DAC write: [`poll_write`] tells how
/// it ended.
pub fn start_write(address: u8, bytes: &[u8]) -> Result<(), Error> {
    if bytes.is_empty() || bytes.len() > 16 {
        return Err(Error::Empty);
    }
    let r = regs();
    // The previous transfer (and an abort's STOP) must be over: a few bit times at most.
    let t0 = now_us();
    while r.ic_status().read().activity().bit_is_set() {
        if now_us().wrapping_sub(t0) > TIMEOUT_US {
            abort();
            return Err(Error::Timeout);
        }
    }
    set_target(address)?;
    r.ic_clr_tx_abrt().read();
    r.ic_clr_stop_det().read();
    let last = bytes.len() - 1;
    for (i, &b) in bytes.iter().enumerate() {
        // SAFETY: any byte is valid data.
        #[allow(unsafe_code)]
        r.ic_data_cmd().write(|w| {
            w.stop().bit(i == last);
            unsafe { w.dat().bits(b) }
        });
    }
    Ok(())
}

/// How the write queued by [`start_write`] ended: `None` while it runs; an abort's source is
/// read and cleared.
pub fn poll_write() -> Option<Result<(), Error>> {
    let r = regs();
    let raw = r.ic_raw_intr_stat().read();
    if raw.tx_abrt().bit_is_set() {
        let source = r.ic_tx_abrt_source().read().bits();
        r.ic_clr_tx_abrt().read();
        return Some(Err(Error::Abort(source)));
    }
    if raw.stop_det().bit_is_set() {
        r.ic_clr_stop_det().read();
        return Some(Ok(()));
    }
    None
}

/// Give up a write that [`poll_write`] still finds running (bounded).
pub fn cancel_write() {
    abort();
}

/// Read `buf.len()` bytes from `address` (START, address, reads, STOP), bounded, checked.
pub fn read(address: u8, buf: &mut [u8]) -> Result<(), Error> {
    if buf.is_empty() || buf.len() > 16 {
        return Err(Error::Empty);
    }
    let r = regs();
    set_target(address)?;
    r.ic_clr_tx_abrt().read();
    r.ic_clr_stop_det().read();
    let t0 = now_us();
    let last = buf.len() - 1;
    for i in 0..buf.len() {
        r.ic_data_cmd().write(|w| {
            w.stop().bit(i == last);
            w.cmd().read()
        });
    }
    for b in buf.iter_mut() {
        loop {
            if r.ic_rxflr().read().bits() > 0 {
                *b = r.ic_data_cmd().read().dat().bits();
                break;
            }
            if r.ic_raw_intr_stat().read().tx_abrt().bit_is_set() {
                return finish(t0);
            }
            if now_us().wrapping_sub(t0) > TIMEOUT_US {
                abort();
                return Err(Error::Timeout);
            }
        }
    }
    finish(t0)
}

/// I²C0, configured by the HAL (`H`, kept to own the block and its pins), driven here.
pub struct Bus<H> {
    _hal: H,
}

impl<H> Bus<H> {
    /// The bus behind the HAL driver `hal` (I²C0, already configured).
    pub fn new(hal: H) -> Self {
        Bus { _hal: hal }
    }
}

impl<H> ErrorType for Bus<H> {
    type Error = Error;
}

impl<H> I2c for Bus<H> {
    fn transaction(&mut self, address: u8, operations: &mut [Operation<'_>]) -> Result<(), Error> {
        // The MCP4725 needs single writes and single reads only: each operation is a
        // transfer of its own.
        for op in operations {
            match op {
                Operation::Write(bytes) => write(address, bytes)?,
                Operation::Read(buf) => read(address, buf)?,
            }
        }
        Ok(())
    }
}
