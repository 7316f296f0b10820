//! The settings record in the last 4 kB sector of the Pico's flash, written through the
//! RP2040 boot ROM's flash routines (datasheet §2.8.3.1.3).
//!
//! While the flash is erased and programmed it cannot be read, so nothing may run from it:
//! interrupts are off (the control loop pauses: a sector erase takes 45 ms typically, up to
//! 400 ms, and the missed samples are counted as overruns), the routine that drives the ROM
//! calls runs from RAM, and at the end the second-stage boot loader (copied to RAM first)
//! restores fast XIP. This follows the `rp2040-flash` crate and the Pico SDK's
//! `flash_range_erase` / `flash_range_program`.

use echolock_board::SettingsStore;
use echolock_board::store::RECORD_CAPACITY;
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

const _: () = assert!(RECORD_CAPACITY <= PAGE);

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

/// Erase the settings sector and program `page` at its start. Runs from RAM; everything it
/// touches is in RAM or ROM.
///
/// # Safety
/// Interrupts must be off, core 1 must not run from flash, no DMA may read flash.
#[allow(unsafe_code)] // calls ROM routines through pointers while XIP is off
#[inline(never)]
#[unsafe(link_section = ".data.ram_func")]
unsafe fn erase_and_program_in_ram(f: &FlashFunctions, offset: u32, page: *const u8) {
    // SAFETY: the pointers come from the ROM's function table (or the RAM copy of boot2);
    // the caller guarantees that nothing reads flash meanwhile.
    unsafe {
        (f.connect_internal_flash)();
        (f.flash_exit_xip)();
        // 1 << 31 with command 0: no block erase, sector erases only.
        (f.flash_range_erase)(offset, SECTOR as usize, 1 << 31, 0);
        (f.flash_range_program)(offset, page, PAGE);
        (f.flash_flush_cache)();
        (f.enter_xip)();
    }
}

/// The settings sector.
pub struct FlashStore;

/// A record too long for the sector's first page.
#[derive(Debug)]
pub struct RecordTooLong;

impl SettingsStore for FlashStore {
    type Error = RecordTooLong;

    fn read(&mut self, buf: &mut [u8]) -> Result<(), RecordTooLong> {
        let base = (XIP_BASE + SETTINGS_OFFSET) as *const u8;
        for (i, b) in buf.iter_mut().enumerate().take(SECTOR as usize) {
            // SAFETY: the sector is mapped read-only by XIP, inside the flash, and reserved
            // for this record in memory.x.
            #[allow(unsafe_code)]
            unsafe {
                *b = core::ptr::read_volatile(base.add(i));
            }
        }
        Ok(())
    }

    fn write(&mut self, record: &[u8]) -> Result<(), RecordTooLong> {
        if record.len() > PAGE {
            return Err(RecordTooLong);
        }
        let mut page = [0xFFu8; PAGE];
        page[..record.len()].copy_from_slice(record);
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
        cortex_m::interrupt::free(|_| {
            // SAFETY: interrupts are off; core 1 sleeps in the ROM; the firmware uses no DMA.
            #[allow(unsafe_code)]
            unsafe {
                erase_and_program_in_ram(&f, SETTINGS_OFFSET, page.as_ptr());
            }
        });
        Ok(())
    }
}
