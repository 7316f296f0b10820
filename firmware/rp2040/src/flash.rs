//! The settings journal in the last 4 kB sector of the Pico's flash
//! ([`echolock_board::store`]: 16 slots of one page), written through the RP2040 boot ROM's
//! flash routines (datasheet §2.8.3.1.3).
//!
//! While the flash is erased or programmed it cannot be read, so nothing may run from it:
//! interrupts are off (the control loop pauses: a page program takes 0.4 ms typically, up to
//! 3 ms; a sector erase, needed every 16th change, 45 ms typically and up to 400 ms; missed
//! samples are counted as overruns), the routine that drives the ROM calls runs from RAM,
//! and at the end the second-stage boot loader (copied to RAM first) restores fast XIP. This
//! follows the `rp2040-flash` crate and the Pico SDK's `flash_range_erase` /
//! `flash_range_program`.

use echolock_board::SettingsStore;
use echolock_board::store::{JOURNAL_BYTES, SLOT};
use rp2040_hal::rom_data;

/// Flash size of the Pico (bytes).
const FLASH_SIZE: u32 = 2 * 1024 * 1024;
/// Sector erase unit (bytes).
const SECTOR: u32 = 4096;
/// Program unit (bytes).
const PAGE: usize = 256;
/// Offset of the settings sector from the start of flash (reserved in memory.x).
pub const SETTINGS_OFFSET: u32 = FLASH_SIZE - SECTOR;
/// Where the flash appears in the address space (XIP).
const XIP_BASE: u32 = 0x1000_0000;

const _: () = assert!(SLOT == PAGE && JOURNAL_BYTES == SECTOR as usize);

/// The ROM's flash functions and the routine that restores XIP.
#[repr(C)]
struct FlashFunctions {
    connect_internal_flash: unsafe extern "C" fn(),
    flash_exit_xip: unsafe extern "C" fn(),
    flash_range_erase: unsafe extern "C" fn(u32, usize, u32, u8),
    flash_range_program: unsafe extern "C" fn(u32, *const u8, usize),
    flash_flush_cache: unsafe extern "C" fn(),
    enter_xip: unsafe extern "C" fn(),
}

/// Erase the settings sector (`page` null) or program `page` at `offset`. Runs from RAM;
/// everything it touches is in RAM or ROM.
///
/// # Safety
/// Interrupts must be off, core 1 must not run from flash, no DMA may read flash.
#[allow(unsafe_code)] // calls ROM routines through pointers while XIP is off
#[inline(never)]
#[unsafe(link_section = ".data.ram_func")]
unsafe fn erase_or_program_in_ram(f: &FlashFunctions, offset: u32, page: *const u8) {
    // SAFETY: the pointers come from the ROM's function table (or the RAM copy of boot2);
    // the caller guarantees that nothing reads flash meanwhile.
    unsafe {
        (f.connect_internal_flash)();
        (f.flash_exit_xip)();
        if page.is_null() {
            // 1 << 31 with command 0: no block erase, sector erases only.
            (f.flash_range_erase)(offset, SECTOR as usize, 1 << 31, 0);
        } else {
            (f.flash_range_program)(offset, page, PAGE);
        }
        (f.flash_flush_cache)();
        (f.enter_xip)();
    }
}

/// Read the flash chip's 64-bit unique ID (command 4Bh: four dummy bytes, then the ID) with
/// chip select forced low, as the Pico SDK's `flash_get_unique_id` does. Runs from RAM,
/// touching only SSI and IO_QSPI registers, ROM routines and RAM.
///
/// # Safety
/// As [`erase_or_program_in_ram`].
#[allow(unsafe_code)] // raw SSI registers and ROM calls while XIP is off
#[inline(never)]
#[unsafe(link_section = ".data.ram_func")]
unsafe fn unique_id_in_ram(f: &FlashFunctions, id: &mut [u8; 8]) {
    const SSI_SR: *mut u32 = 0x1800_0028 as *mut u32;
    const SSI_DR0: *mut u32 = 0x1800_0060 as *mut u32;
    /// IO_QSPI GPIO_QSPI_SS_CTRL: OUTOVER (bits 8–9) 2 drives CSn low, 3 high.
    const SS_CTRL: *mut u32 = 0x4001_800c as *mut u32;
    const SR_TFNF: u32 = 1 << 1;
    const SR_RFNE: u32 = 1 << 3;
    const N: usize = 1 + 4 + 8;
    // SAFETY: the caller guarantees that nothing reads flash meanwhile; the addresses are the
    // RP2040's SSI and IO_QSPI registers (datasheet §4.10.13, §2.19.6.2).
    unsafe {
        (f.connect_internal_flash)();
        (f.flash_exit_xip)();
        let ctrl = core::ptr::read_volatile(SS_CTRL) & !(3 << 8);
        core::ptr::write_volatile(SS_CTRL, ctrl | (2 << 8));
        let (mut tx, mut rx) = (0usize, 0usize);
        // At most 14 bytes in flight (the FIFOs hold 16), as the SDK's `flash_do_cmd`.
        while tx < N || rx < N {
            let sr = core::ptr::read_volatile(SSI_SR);
            if sr & SR_TFNF != 0 && tx < N && tx - rx < 14 {
                core::ptr::write_volatile(SSI_DR0, if tx == 0 { 0x4B } else { 0 });
                tx += 1;
            }
            if sr & SR_RFNE != 0 && rx < N {
                let b = core::ptr::read_volatile(SSI_DR0) as u8;
                if rx >= 5 {
                    id[rx - 5] = b;
                }
                rx += 1;
            }
        }
        core::ptr::write_volatile(SS_CTRL, ctrl | (3 << 8));
        // Also releases the chip-select override (the ROM's flash_flush_cache).
        (f.flash_flush_cache)();
        (f.enter_xip)();
    }
}

/// The flash chip's 64-bit unique ID: the board's USB serial number (interrupts are off
/// meanwhile; call it at boot).
pub fn unique_id() -> [u8; 8] {
    let mut id = [0u8; 8];
    with_flash_functions(|f| {
        // SAFETY: interrupts are off (`with_flash_functions`); core 1 sleeps in the ROM; the
        // firmware uses no DMA.
        #[allow(unsafe_code)]
        unsafe {
            unique_id_in_ram(f, &mut id)
        }
    });
    id
}

/// The settings sector.
pub struct FlashStore;

/// An access outside the sector, or a program across a page.
#[derive(Debug)]
pub struct OutOfSector;

/// Run `op` with the ROM's flash functions and the RAM copy of boot2, interrupts off.
fn with_flash_functions(op: impl FnOnce(&FlashFunctions)) {
    // The second-stage boot loader, copied while XIP still works; calling it at the end
    // puts the flash back into fast quad-SPI XIP (the ROM's own `flash_enter_cmd_xip`
    // would leave the slow 03h read mode).
    let mut boot2 = [0u32; 64];
    #[allow(unsafe_code)]
    // SAFETY: the first 256 bytes of flash (boot2) are readable through XIP here.
    unsafe {
        core::ptr::copy_nonoverlapping(XIP_BASE as *const u32, boot2.as_mut_ptr(), 64);
    }
    #[allow(unsafe_code)]
    // SAFETY: boot2 is position-independent Thumb code that returns to its caller when
    // called with a non-zero LR; the address gets the Thumb bit.
    let enter_xip = unsafe {
        core::mem::transmute::<usize, unsafe extern "C" fn()>(boot2.as_ptr() as usize | 1)
    };
    let f = FlashFunctions {
        connect_internal_flash: rom_data::connect_internal_flash::ptr(),
        flash_exit_xip: rom_data::flash_exit_xip::ptr(),
        flash_range_erase: rom_data::flash_range_erase::ptr(),
        flash_range_program: rom_data::flash_range_program::ptr(),
        flash_flush_cache: rom_data::flash_flush_cache::ptr(),
        enter_xip,
    };
    cortex_m::interrupt::free(|_| op(&f));
}

/// Run the ROM routine: erase the sector (`page` null) or program one page at `offset`
/// within it.
fn flash_op(offset: u32, page: *const u8) {
    with_flash_functions(|f| {
        // SAFETY: interrupts are off (`with_flash_functions`); core 1 sleeps in the ROM; the
        // firmware uses no DMA.
        #[allow(unsafe_code)]
        unsafe {
            erase_or_program_in_ram(f, offset, page);
        }
    });
}

impl SettingsStore for FlashStore {
    type Error = OutOfSector;

    fn capacity(&self) -> usize {
        JOURNAL_BYTES
    }

    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), OutOfSector> {
        if offset + buf.len() > SECTOR as usize {
            return Err(OutOfSector);
        }
        let base = (XIP_BASE + SETTINGS_OFFSET) as *const u8;
        for (i, b) in buf.iter_mut().enumerate() {
            // SAFETY: inside the sector (checked above), mapped read-only by XIP, reserved
            // for the journal in memory.x.
            #[allow(unsafe_code)]
            unsafe {
                *b = core::ptr::read_volatile(base.add(offset + i));
            }
        }
        Ok(())
    }

    fn program(&mut self, offset: usize, record: &[u8]) -> Result<(), OutOfSector> {
        let start = offset % PAGE;
        if offset + record.len() > SECTOR as usize || start + record.len() > PAGE {
            return Err(OutOfSector);
        }
        // A whole page: 0xFF leaves the bytes around the record as they are.
        let mut page = [0xFFu8; PAGE];
        page[start..start + record.len()].copy_from_slice(record);
        flash_op(SETTINGS_OFFSET + (offset - start) as u32, page.as_ptr());
        Ok(())
    }

    fn erase(&mut self) -> Result<(), OutOfSector> {
        flash_op(SETTINGS_OFFSET, core::ptr::null());
        Ok(())
    }
}
