//! Where the controller's main-loop work goes on the emulated Cortex-M0: the instructions
//! (SysTick ticks under `-icount shift=0`) of building a controller and of each period's end
//! in a closed loop, printed over semihosting. Run with the same QEMU command as the check:
//! `qemu-system-arm -machine microbit -global nrf51-soc.sram-size=32768 -icount shift=0
//! -semihosting-config enable=on,target=native -nographic -kernel <this ELF>`.
#![no_std]
#![no_main]

use core::fmt::Write;
use core::hint::black_box;
use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::{debug, hio};
use echolock_core::sawtooth_model::SawtoothModel;
use echolock_core::spin_rotator::SpinRotatorState;
use echolock_core::{
    Cf32, InputGuard, InstrumentSettings, ResponseModel, SpinRotator, SpinRotatorConfig,
    SpinRotatorSettings,
};

const RELOAD: u32 = 0x00FF_FFFF;

/// SysTick wraps, counted by its exception (a piece of work may take more than 2²⁴ ticks).
static WRAPS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    WRAPS.store(WRAPS.load(Ordering::Relaxed) + 1, Ordering::Relaxed);
}

struct Clock;

impl Clock {
    /// Ticks since start (64 bits: wraps × 2²⁴ + the down-counter's progress).
    #[inline(never)]
    fn now(&mut self) -> u64 {
        loop {
            let w = WRAPS.load(Ordering::Relaxed);
            let current = cortex_m::peripheral::SYST::get_current();
            if WRAPS.load(Ordering::Relaxed) == w {
                return ((w as u64) << 24) + (RELOAD - current) as u64;
            }
        }
    }
}

/// Instructions (ticks) of `f`, whose inputs must go through `black_box` inside it so that
/// the compiler cannot move the work across the clock's reads.
fn timed<T>(clock: &mut Clock, f: impl FnOnce() -> T) -> (T, u64) {
    let t0 = clock.now();
    black_box(());
    let r = f();
    black_box(&r);
    let t1 = clock.now();
    (r, t1 - t0)
}

fn run(out: &mut hio::HostStream, clock: &mut Clock, spread: f32) -> core::fmt::Result {
    let settings = SpinRotatorSettings::default();
    let instrument = InstrumentSettings {
        response_f1_hz: 15.0,
        response_f2_hz: f32::INFINITY,
        response_tau_s: 0.006,
        response_reference_amplitude_a: 0.55,
        wavelength_spread_rel: spread,
        ..InstrumentSettings::default()
    };
    let (config, t_config) = timed(clock, || {
        SpinRotatorConfig::new(
            black_box(&settings),
            black_box(&instrument),
            InputGuard::UNBOUNDED,
        )
    });
    let Ok(config) = config else {
        return Err(core::fmt::Error);
    };
    let (state, t_state) = timed(clock, || SpinRotatorState::new(black_box(&config)));
    let mut sr = SpinRotator { config, state };
    writeln!(
        out,
        "spread {spread}: SpinRotatorConfig::new {t_config} SpinRotatorState::new {t_state}"
    )?;
    let filter = ResponseModel {
        tau_s: 0.006,
        f1_hz: 15.0,
        f2_hz: f32::INFINITY,
    }
    .sampled_filter(1000.0);
    let (model, t_new) = timed(clock, || {
        SawtoothModel::new(black_box(200.0), black_box(spread), black_box(0.785))
    });
    let (_, t_phase) = timed(clock, || {
        let mut m = black_box(model);
        m.set_centre_phase(black_box(0.3));
        m
    });
    let (_, t_transient) = timed(clock, || {
        let mut m = black_box(model);
        m.set_transient(black_box(&filter), black_box(&[Cf32::ONE; 4]));
        m
    });
    writeln!(
        out,
        "spread {spread}: SawtoothModel::new {t_new} set_centre_phase {t_phase} set_transient {t_transient}"
    )?;
    // Closed loop on an ideal instrument with the configured one pole and delay.
    let fs = instrument.sample_rate_hz;
    let pole = 1.0 - libm::expf(-core::f32::consts::TAU * 15.0 / fs);
    let mut delay = [1.0f32; 6];
    let mut at = 0usize;
    let mut filtered = 1.0f32;
    let mut y = 1.0f32;
    let mut total = 0u64;
    let mut calls = 0u32;
    let mut max = 0u64;
    for k in 0..200 * 150u32 {
        let a0 = if k < 200 * 80 { 0.55 } else { 0.58 };
        let i = sr.step(y);
        let t0 = clock.now();
        let worked = sr.finish_period();
        let dt = clock.now() - t0;
        if worked {
            calls += 1;
            total += dt;
            max = max.max(dt);
            if dt > 1_000_000 {
                let r = sr.readout();
                writeln!(
                    out,
                    "  period {} ({k}): {dt} ticks tracking={} locked={}",
                    r.periods, r.tracking, r.locked
                )?;
            }
        }
        let level = 1.0 + 0.36 * libm::cosf(core::f32::consts::PI / a0 * i - 0.7);
        delay[at] = level;
        at = (at + 1) % delay.len();
        filtered += pole * (delay[at] - filtered);
        y = filtered;
    }
    writeln!(
        out,
        "spread {spread}: {calls} periods, mean {} max {max} ticks; locked={}",
        total / calls.max(1) as u64,
        sr.readout().locked
    )
}

#[entry]
fn main() -> ! {
    let code = match (cortex_m::Peripherals::take(), hio::hstdout()) {
        (Some(mut p), Ok(mut out)) => {
            p.SYST.set_clock_source(SystClkSource::Core);
            p.SYST.set_reload(RELOAD);
            p.SYST.clear_current();
            p.SYST.enable_interrupt();
            p.SYST.enable_counter();
            let mut clock = Clock;
            match run(&mut out, &mut clock, 0.0).and_then(|()| run(&mut out, &mut clock, 0.0105)) {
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
