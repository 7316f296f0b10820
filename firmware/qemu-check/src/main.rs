//! The board logic's deterministic test vector ([`echolock_board::vector`]) on an emulated
//! Cortex-M0: `qemu-system-arm -machine microbit -global nrf51-soc.sram-size=32768 -icount
//! shift=0 -semihosting-config
//! enable=on,target=native -nographic -kernel <this ELF>` prints the vector's text over
//! semihosting, then the per-sample cost in SysTick ticks and a calibration of ticks against
//! instructions. The host test `crates/echolock-board/tests/qemu.rs` compares the text with
//! the host build's, bit for bit.
//!
//! Built for `thumbv6m-none-eabi` like the RP2040 firmware, with the same soft-float
//! routines (compiler-builtins) and the same profile.
#![no_std]
#![no_main]

use core::fmt::Write;
use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::{debug, hio};
use echolock_board::vector::{Clock, STANDARD_SAMPLES, run};

/// SysTick as a free-running up-counter, extended past its 24 bits by counting its wraps in
/// its exception (a single measurement may take more than 2²⁴ ticks: a period's work once
/// did, and would then have read as its remainder).
struct SysTickClock {
    syst: cortex_m::peripheral::SYST,
}

const RELOAD: u32 = 0x00FF_FFFF;

/// SysTick wraps, counted by its exception.
static WRAPS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    WRAPS.store(
        WRAPS.load(Ordering::Relaxed).wrapping_add(1),
        Ordering::Relaxed,
    );
}

impl SysTickClock {
    fn new(mut syst: cortex_m::peripheral::SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(RELOAD);
        syst.clear_current();
        syst.enable_interrupt();
        syst.enable_counter();
        SysTickClock { syst }
    }
}

impl Clock for SysTickClock {
    /// Ticks since the start, modulo 2³² (callers take differences).
    #[inline(never)]
    fn now(&mut self) -> u32 {
        let _ = &self.syst;
        loop {
            let w = WRAPS.load(Ordering::Relaxed);
            let current = cortex_m::peripheral::SYST::get_current();
            if WRAPS.load(Ordering::Relaxed) == w {
                return (w << 24).wrapping_add(RELOAD - current);
            }
        }
    }
}

/// Exactly `2 n` instructions (`subs` + `bne`, `n` times): the calibration of the clock.
#[inline(never)]
fn spin(n: u32) {
    // SAFETY: a register-only countdown loop; no memory access, no stack, no flags left
    // that the compiler relies on.
    #[allow(unsafe_code)]
    unsafe {
        core::arch::asm!(
            "2:",
            "subs {0}, #1",
            "bne 2b",
            inout(reg) n.max(1) => _,
            options(nomem, nostack),
        );
    }
}

fn measure_spin(clock: &mut SysTickClock, n: u32) -> u32 {
    let t0 = clock.now();
    spin(n);
    clock.now().wrapping_sub(t0)
}

fn report(out: &mut hio::HostStream, clock: &mut SysTickClock) -> Result<(), core::fmt::Error> {
    let cost = run(STANDARD_SAMPLES, out, clock)?;
    writeln!(
        out,
        "cost samples={} total_ticks={} min_ticks={} max_ticks={} telemetry_samples={} telemetry_ticks={} idle_calls={} idle_total_ticks={} idle_max_ticks={}",
        cost.samples,
        cost.total_ticks,
        cost.min_ticks,
        cost.max_ticks,
        cost.telemetry_samples,
        cost.telemetry_ticks,
        cost.idle_calls,
        cost.idle_total_ticks,
        cost.idle_max_ticks
    )?;
    let small = measure_spin(clock, 1_000);
    let large = measure_spin(clock, 101_000);
    writeln!(
        out,
        "calibration instructions={} ticks={}",
        2 * (101_000 - 1_000),
        large.wrapping_sub(small)
    )?;
    Ok(())
}

#[entry]
fn main() -> ! {
    let code = match (cortex_m::Peripherals::take(), hio::hstdout()) {
        (Some(p), Ok(mut out)) => {
            let mut clock = SysTickClock::new(p.SYST);
            match report(&mut out, &mut clock) {
                Ok(()) => debug::EXIT_SUCCESS,
                Err(_) => debug::EXIT_FAILURE,
            }
        }
        _ => debug::EXIT_FAILURE,
    };
    debug::exit(code);
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    if let Ok(mut out) = hio::hstderr() {
        let _ = writeln!(out, "panic: {info}");
    }
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
