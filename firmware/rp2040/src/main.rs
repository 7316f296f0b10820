//! echolock board firmware for the Raspberry Pi Pico (RP2040, Cortex-M0+ at 125 MHz, no FPU).
//!
//! * A fixed-rate loop on the timer's alarm 0 interrupt (the highest priority): at each tick
//!   the ADC converts the electrometer's output four times ([`adc`]: corrected for erratum
//!   RP2040-E11 and summed), the MCP4725 gets the code the previous tick computed by an I²C
//!   fast write ([`i2c`]: every wait bounded, every NAK counted in the telemetry's
//!   `hardware_errors`), at the same point of every sample, and
//!   [`echolock_board::Board::sample`] runs the method (the spin-rotator) for the next code:
//!   a fixed one-sample output delay, part of the method's response model. The next alarm is
//!   due at an absolute time (nanosecond bookkeeping, so the mean rate is exact); a tick that
//!   comes too late is skipped and counted in the telemetry's `overruns`. The tick feeds the
//!   watchdog (1 s): a hang resets the chip, and the boot sets the DAC to mid-scale (zero
//!   current) again; a panic sets it to mid-scale first, then waits for the watchdog.
//! * The DAC is looked for at boot on 0x60 … 0x67 (a read-back confirms it); without one the
//!   board runs on, counting a hardware error every sample, and looks again every second.
//! * A period's end (the least-squares fit, the filter, the references) runs in the main loop
//!   on a copy of the method while the interrupt goes on sampling
//!   ([`echolock_board::Board::period_work`]); the copy is stepped with the samples taken
//!   meanwhile and swapped in.
//! * USB (CDC-ACM serial) is served by its own interrupt, of lower priority than the tick's
//!   (which preempts it), never by the main loop: it moves telemetry from the board's queue
//!   to the host (the tick makes it run when output waits), decodes commands, validates them
//!   *outside* the critical section ([`echolock_board::plan_deferred`]), accepts the result
//!   inside it, stores the settings in flash and queues the reply. So the main loop's long
//!   work — a period's end, the method rebuilt after a `set` (0.3–0.8 s) — holds up neither
//!   answers nor telemetry, and USB enumerates at boot while the method is first built.
//! * The main loop does only that long work, and sleeps otherwise.
//! * The settings live in the last flash sector ([`flash`]) and are read back at reset.
//!
//! Pins and converters: [`hardware`].
#![no_std]
#![no_main]

mod adc;
mod flash;
mod hardware;
mod i2c;

use core::cell::{Cell, RefCell};
use core::sync::atomic::{AtomicU8, Ordering};
use critical_section::Mutex;
use echolock_board::mcp4725::{Mcp4725, PowerDown};
use echolock_board::wire::{Frame, FrameDecoder, Outcome};
use echolock_board::{
    Board, Controller, Method, MethodConfig, PeriodWork, Plan, default_settings, plan_deferred,
    store,
};
use hal::Clock;
use hal::fugit::ExtU32;
use hal::fugit::RateExtU32;
use hal::gpio::bank0::{Gpio4, Gpio5, Gpio26};
use hal::gpio::{FunctionI2C, FunctionSioInput, Pin, PullNone};
use hal::pac;
use hal::pac::interrupt;
use hal::timer::{Alarm, Alarm0, Instant};
use rp2040_hal as hal;
use usb_device::UsbError;
use usb_device::class_prelude::UsbBusAllocator;
use usb_device::prelude::{StringDescriptors, UsbDevice, UsbDeviceBuilder, UsbVidPid};
use usbd_serial::SerialPort;

/// Second-stage boot loader for the Pico's W25Q080-compatible flash.
#[allow(unsafe_code)] // the boot ROM finds boot2 by its section; `#[used]` keeps it
#[unsafe(link_section = ".boot2")]
#[used]
pub static BOOT2_FIRMWARE: [u8; 256] = rp2040_boot2::BOOT_LOADER_W25Q080;

/// I²C0 on GP4/GP5 with the pads' pull-ups off: the bus needs external 2.2–4.7 kΩ pull-ups
/// to 3.3 V (the internal 50–80 kΩ are far too weak for 400 kHz).
type HalI2c = hal::I2C<
    pac::I2C0,
    (
        Pin<Gpio4, FunctionI2C, PullNone>,
        Pin<Gpio5, FunctionI2C, PullNone>,
    ),
>;
type Dac = Mcp4725<i2c::Bus<HalI2c>>;
type Detector = adc::PicoAdc<hal::adc::AdcPin<Pin<Gpio26, FunctionSioInput, PullNone>>>;

/// Earliest an alarm may be set ahead of the present (ns).
const LEAD_NS: u64 = 5_000;

/// The watchdog's period (µs): fed at every sample, so only a loop stopped for a second
/// (a hang, a panic) lets it reset the chip. The longest legitimate pause, a flash sector
/// erase with interrupts off, takes 45 ms typically and 400 ms at most.
const WATCHDOG_US: u32 = 1_000_000;

/// The DAC's address once found (0: none), for the panic handler.
static DAC_FOUND: AtomicU8 = AtomicU8::new(0);
/// Mid-scale (zero coil current) of the 12-bit DAC.
const DAC_MID: u16 = 2048;

/// Samples between two searches for a missing DAC (about a second at 1 kHz).
const PROBE_EVERY_SAMPLES: u32 = 1_000;

/// Samples the main loop's period work can lag behind the interrupt (their ADC codes are
/// kept for it to replay); longer than any period the firmware accepts.
const REPLAY_CAPACITY: usize = 4096;

/// Samples the replay steps inside the critical section at its end (with the sample tick
/// held off): at most this many, each a controller step of a few thousand cycles.
const REPLAY_TAIL: usize = 2;

/// ADC codes taken while a period's end is processed in the main loop.
struct ReplayLog {
    active: bool,
    overflow: bool,
    len: usize,
    codes: [u16; REPLAY_CAPACITY],
}

/// A failed conversion in the log.
const NO_CODE: u16 = u16::MAX;

/// Everything the sample interrupt touches.
struct SampleLoop {
    board: Board,
    detector: Detector,
    dac: Dac,
    dac_present: bool,
    /// The DAC code computed at the last sample, written at the start of the next.
    next_code: u16,
    /// A DAC write is queued on the bus.
    dac_busy: bool,
    since_probe: u32,
    alarm: Alarm0,
    timer: hal::Timer,
    watchdog: hal::Watchdog,
    next_ns: u64,
    period_ns: u64,
    log: ReplayLog,
}

/// Look for an MCP4725 on 0x60 … 0x67: one that answers a read, takes mid-scale and reads it
/// back. Bounded: each address costs one failed or one good transfer (≤ 1 ms).
fn probe(dac: &mut Dac) -> Option<u8> {
    for address in 0x60..=0x67u8 {
        dac.set_address(address);
        if dac.read_status().is_err() {
            continue;
        }
        if dac.write_dac(DAC_MID, PowerDown::Normal).is_err() {
            continue;
        }
        if let Ok(s) = dac.read_status()
            && s.code == DAC_MID
        {
            return Some(address);
        }
    }
    None
}

static LOOP: Mutex<RefCell<Option<SampleLoop>>> = Mutex::new(RefCell::new(None));

fn period_ns(sample_rate_hz: f32) -> u64 {
    (1.0e9f64 / sample_rate_hz as f64 + 0.5) as u64
}

impl SampleLoop {
    fn now_ns(&self) -> u64 {
        self.timer.get_counter().ticks() * 1000
    }

    /// One tick: convert, write, step, feed the watchdog, and set the next alarm.
    fn tick(&mut self) {
        self.alarm.clear_interrupt();
        // The sample's conversions first (they sample the input from here on, ≈ 8 µs), then
        // the DAC's write is queued while they run, then they are collected. The DAC's
        // output changes only when the write's last byte is acknowledged, ≈ 73 µs from
        // here: after the conversions.
        self.detector.start();
        self.watchdog.feed();
        // How the previous sample's DAC write ended (it had a whole interval; one still
        // running is stuck and given up).
        if self.dac_busy {
            self.dac_busy = false;
            match i2c::poll_write() {
                Some(Ok(())) => {}
                Some(Err(_)) => self.board.note_hardware_error(),
                None => {
                    i2c::cancel_write();
                    self.board.note_hardware_error();
                }
            }
        }
        // The code the previous sample computed, written here, at the same point of every
        // sample (while the conversions run), whatever the computation takes: a fixed
        // one-sample output delay, which the method's model includes
        // (`Hardware::output_delay_samples`).
        let out = self.next_code;
        if self.dac_present {
            // Queued, not waited for: the bus sends it while the loop goes on.
            match self.dac.fast_write_bytes(out) {
                Ok(bytes) if i2c::start_write(self.dac.address(), &bytes).is_ok() => {
                    self.dac_busy = true;
                }
                _ => self.board.note_hardware_error(),
            }
        } else {
            // No DAC: every sample it is missing is a hardware error; look again now and
            // then (a bounded search, ≤ 8 failed transfers).
            self.board.note_hardware_error();
            self.since_probe += 1;
            if self.since_probe >= PROBE_EVERY_SAMPLES {
                self.since_probe = 0;
                if let Some(a) = probe(&mut self.dac) {
                    DAC_FOUND.store(a, Ordering::Relaxed);
                    self.dac_present = true;
                }
            }
        }
        let code = self.detector.finish().ok();
        if self.log.active {
            if self.log.len < REPLAY_CAPACITY {
                self.log.codes[self.log.len] = code.unwrap_or(NO_CODE);
                self.log.len += 1;
            } else {
                self.log.overflow = true;
            }
        }
        self.next_code = self.board.sample(code);
        // Output waiting (telemetry, a reply): the USB interrupt runs once this one returns
        // (it is of lower priority) and hands it to the host.
        if self.board.output_pending() > 0 {
            force_usb_interrupt(true);
        }
        self.next_ns += self.period_ns;
        let now = self.now_ns();
        if self.next_ns < now + LEAD_NS {
            let missed = (now + LEAD_NS - self.next_ns) / self.period_ns + 1;
            self.board.note_overruns(missed.min(u32::MAX as u64) as u32);
            self.next_ns += missed * self.period_ns;
        }
        self.schedule();
    }

    fn schedule(&mut self) {
        let at = Instant::from_ticks(self.next_ns / 1000);
        if self.alarm.schedule_at(at).is_err() {
            self.board.note_hardware_error();
        }
    }

    /// After new settings: a new sample rate takes effect from the next tick.
    fn retime(&mut self) {
        let p = period_ns(self.board.settings().instrument.sample_rate_hz);
        if p != self.period_ns {
            self.period_ns = p;
            self.next_ns = self.now_ns() + p;
            self.schedule();
        }
    }
}

#[interrupt]
fn TIMER_IRQ_0() {
    critical_section::with(|cs| {
        if let Some(l) = LOOP.borrow_ref_mut(cs).as_mut() {
            l.tick();
        }
    });
}

fn with_loop<R>(f: impl FnOnce(&mut SampleLoop) -> R) -> Option<R> {
    critical_section::with(|cs| LOOP.borrow_ref_mut(cs).as_mut().map(f))
}

/// Nothing sensible is left to do (the hardware could not be brought up): stop here; the
/// DAC was set to mid-scale first if it was found, and the watchdog, if it runs, resets.
fn halt() -> ! {
    loop {
        cortex_m::asm::wfi();
    }
}

/// A panic: the DAC to mid-scale (zero coil current) first, with interrupts off and a bounded
/// I²C write, then wait for the watchdog (which the sample tick no longer feeds) to reset
/// the chip.
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    cortex_m::interrupt::disable();
    let address = DAC_FOUND.load(Ordering::Relaxed);
    if address != 0 {
        let _ = i2c::write(
            address,
            &[0x40, (DAC_MID >> 4) as u8, ((DAC_MID & 0x0F) << 4) as u8],
        );
    }
    loop {
        cortex_m::asm::nop();
    }
}

/// Step `method`, a copy of the running one taken when the replay log started, with every
/// sample the interrupt has taken since (outside the critical section until few are left),
/// then hand it to `finish` inside the critical section, where no sample can come between.
/// `None` if the log overflowed (the copy fell too far behind).
fn replay<F: FnOnce(&mut Board, Method) -> bool>(mut method: Method, finish: F) -> Option<bool> {
    let adc = with_loop(|l| l.board.hardware().adc)?;
    let mut done = 0usize;
    let mut chunk = [0u16; 64];
    let mut finish = Some(finish);
    loop {
        let got = with_loop(|l| {
            if l.log.overflow {
                l.log.active = false;
                return None;
            }
            if l.log.len - done <= REPLAY_TAIL {
                // Few left: finish inside, so that none is taken meanwhile (few, so that
                // the sample tick, held off meanwhile, is not missed at 2 kHz).
                for &c in &l.log.codes[done..l.log.len] {
                    method.step(if c == NO_CODE { f32::NAN } else { adc.volts(c) });
                }
                l.log.active = false;
                let f = finish.take()?;
                return Some((0, f(&mut l.board, method)));
            }
            let n = (l.log.len - done).min(chunk.len());
            chunk[..n].copy_from_slice(&l.log.codes[done..done + n]);
            Some((n, false))
        })
        .flatten();
        match got {
            None => return None,
            Some((0, used)) => return Some(used),
            Some((n, _)) => {
                for &c in &chunk[..n] {
                    method.step(if c == NO_CODE { f32::NAN } else { adc.volts(c) });
                }
                done += n;
            }
        }
    }
}

/// Start the replay log (inside the critical section, with the copy taken there).
fn start_log(l: &mut SampleLoop) {
    l.log.active = true;
    l.log.overflow = false;
    l.log.len = 0;
}

/// The period's end, in the main loop: process a copy of the method while the interrupt
/// samples on, replay the samples it took meanwhile, and swap the copy in (refused if the
/// interrupt processed the period itself, having come to the next period's end first).
/// Returns whether a period was processed here.
fn period_work() -> bool {
    let Some(mut work) = with_loop(|l| {
        let w = l.board.period_work()?;
        start_log(l);
        Some(w)
    })
    .flatten() else {
        return false;
    };
    work.method.idle();
    replay(work.method, move |board, method| {
        let mut w: PeriodWork = work;
        w.method = method;
        board.finish_period_work(w)
    })
    .unwrap_or(false)
}

/// Settings accepted and answered, whose method is still to be built (a restart) or
/// retuned: done in the main loop, outside the critical section (building the method's state
/// takes ≈ 0.8 s; the sample interrupt runs on with the previous method meanwhile, and the
/// USB interrupt answers the host).
#[derive(Clone, Copy)]
struct Rebuild {
    config: MethodConfig,
    restart: bool,
}

/// The rebuild the main loop is to do next, handed over by the USB interrupt ([`handle`]).
#[derive(Clone, Copy)]
struct Jobs {
    next: Option<Rebuild>,
    /// A restart was accepted and its new method is not in place yet (the board holds the
    /// coil current at zero meanwhile): every later job must be a restart too, since the
    /// running method is still the one from before it, whatever the later change.
    restart_owed: bool,
}

static JOBS: Mutex<Cell<Jobs>> = Mutex::new(Cell::new(Jobs {
    next: None,
    restart_owed: false,
}));

/// Build or retune the method for `job` and swap it in (if no newer settings came meanwhile).
fn rebuild(job: Rebuild) {
    if job.restart {
        let method = Method::from_config(&job.config);
        let Some((_, generation)) = with_loop(|l| l.board.method_copy()) else {
            return;
        };
        critical_section::with(|cs| {
            let used = LOOP
                .borrow_ref_mut(cs)
                .as_mut()
                .is_some_and(|l| l.board.finish_rebuild(method, generation));
            if used {
                // In place, and no settings accepted since (same critical section).
                let jobs = JOBS.borrow(cs);
                jobs.set(Jobs {
                    restart_owed: false,
                    ..jobs.get()
                });
            }
        });
        return;
    }
    let Some((mut method, generation)) = with_loop(|l| {
        let c = l.board.method_copy();
        start_log(l);
        c
    }) else {
        return;
    };
    method.retune_config(&job.config);
    let _ = replay(method, move |board, m| board.finish_rebuild(m, generation));
}

/// Answer one received frame (in the USB interrupt): validate outside the critical section
/// (cheap: the method's coefficients only), accept the settings inside it, store them, reply
/// — at once; the method itself is rebuilt afterwards by the main loop ([`rebuild`]).
fn handle(received: Result<Frame, echolock_protocol::DecodeError>, flash: &mut flash::FlashStore) {
    let Some((settings, hw, info)) = with_loop(|l| {
        (
            *l.board.settings(),
            *l.board.hardware(),
            l.board.info().clone(),
        )
    }) else {
        return;
    };
    match plan_deferred(&settings, &hw, &info, received) {
        Plan::Answer { to_seq, outcome } => {
            with_loop(|l| l.board.reply(to_seq, outcome));
        }
        Plan::Accept {
            to_seq,
            settings: next,
            config,
        } => {
            let unchanged = next == settings;
            let restarted = critical_section::with(|cs| {
                let restarted = LOOP.borrow_ref_mut(cs).as_mut().is_some_and(|l| {
                    let r = l.board.accept(next);
                    l.retime();
                    r
                });
                // The job for the main loop, in the same critical section as the accept.
                if !unchanged || restarted {
                    let jobs = JOBS.borrow(cs);
                    let owed = jobs.get().restart_owed || restarted;
                    jobs.set(Jobs {
                        next: Some(Rebuild {
                            config,
                            restart: owed,
                        }),
                        restart_owed: owed,
                    });
                }
                restarted
            });
            // Unchanged settings write nothing (the journal keeps them already).
            let stored = store::save(flash, &next);
            with_loop(|l| {
                l.board.reply(
                    to_seq,
                    Outcome::Applied {
                        settings: next,
                        restarted,
                        stored,
                    },
                )
            });
        }
        Plan::Install { .. } | Plan::Ignore => {}
    }
}

/// The USB interrupt's priority (the NVIC's 2 bits, in the top of the byte): below the
/// sample tick's (0, the highest), so that the tick preempts it.
const USB_PRIORITY: u8 = 0x80;

/// Bytes from the host kept while the board is still being built at boot (its method takes
/// ≈ 0.8 s): handled once it exists. More are dropped (a damaged frame, which the host's
/// retry covers); a `set` or `get` is < 300 bytes.
const EARLY_CAPACITY: usize = 1024;

/// The host link: USB CDC-ACM, served by the USB interrupt ([`USBCTRL_IRQ`]), never by the
/// main loop, so that the main loop's long work (a period's end, a rebuild) does not hold it
/// up.
struct UsbLink {
    usb: UsbDevice<'static, hal::usb::UsbBus>,
    serial: SerialPort<'static, hal::usb::UsbBus>,
    decoder: FrameDecoder,
    flash: flash::FlashStore,
    /// Bytes taken from the board's output queue, not yet all accepted by the serial port.
    out: [u8; 64],
    out_pos: usize,
    out_len: usize,
    /// The board exists (the sample loop runs).
    board_up: bool,
    early: [u8; EARLY_CAPACITY],
    early_len: usize,
}

/// The link, until the USB interrupt first runs and takes it.
static USB_LINK: Mutex<RefCell<Option<UsbLink>>> = Mutex::new(RefCell::new(None));

impl UsbLink {
    /// One round of the link: the controller's events (enumeration, control requests,
    /// finished transfers), every byte the host sent (decoded and answered), and as much of
    /// the board's output as the serial port takes.
    fn serve(&mut self) {
        if !self.board_up && with_loop(|_| ()).is_some() {
            self.board_up = true;
            for i in 0..self.early_len {
                let b = self.early[i];
                if let Some(r) = self.decoder.push(b) {
                    handle(r, &mut self.flash);
                }
            }
            self.early_len = 0;
        }
        self.usb.poll(&mut [&mut self.serial]);
        // Read whatever arrived, even before the board exists: an OUT buffer left unread
        // keeps the interrupt asserted. Bounded: a few packets, the endpoint's buffers.
        for _ in 0..4 {
            let mut buf = [0u8; 64];
            let n = match self.serial.read(&mut buf) {
                Ok(n) if n > 0 => n,
                _ => break,
            };
            for &b in &buf[..n] {
                if !self.board_up {
                    if self.early_len < EARLY_CAPACITY {
                        self.early[self.early_len] = b;
                        self.early_len += 1;
                    }
                } else if let Some(r) = self.decoder.push(b) {
                    handle(r, &mut self.flash);
                }
            }
        }
        if !self.board_up {
            return;
        }
        // The board's output: bounded (a few 64-byte chunks; the serial port's buffer takes
        // 128 bytes, the rest waits for the next transfer's end, which runs this again).
        for _ in 0..4 {
            if self.out_pos == self.out_len {
                self.out_len = with_loop(|l| l.board.poll_output(&mut self.out)).unwrap_or(0);
                self.out_pos = 0;
            }
            if self.out_pos == self.out_len {
                break;
            }
            match self.serial.write(&self.out[self.out_pos..self.out_len]) {
                Ok(n) => self.out_pos += n,
                Err(UsbError::WouldBlock) => break,
                // No host: the bytes are dropped here and the board's queue keeps filling
                // until it drops whole frames, which the host sees as sequence gaps.
                Err(_) => self.out_pos = self.out_len,
            }
        }
    }
}

/// Make the USB interrupt run (the sample tick, when the board has output): USBCTRL's
/// interrupt-force register, DEV_SOF (a start-of-frame event, which the USB driver ignores),
/// cleared by the interrupt itself. A real host raises USB interrupts only for transfers,
/// and with no IN transfer armed there is none to tell the firmware that telemetry waits.
fn force_usb_interrupt(on: bool) {
    // SAFETY: INTF is written only here; the HAL's USB driver, which owns the rest of
    // USBCTRL_REGS, never touches it, and the write is a single 32-bit store.
    #[allow(unsafe_code)]
    let regs = unsafe { &*pac::USBCTRL_REGS::ptr() };
    regs.intf().write(|w| w.dev_sof().bit(on));
}

#[interrupt]
fn USBCTRL_IRQ() {
    // Only this interrupt touches the link once it has it (cortex-m-rt makes this `static
    // mut` a `&mut` local of the handler, which cannot run twice at once).
    static mut LINK: Option<UsbLink> = None;
    force_usb_interrupt(false);
    if LINK.is_none() {
        *LINK = critical_section::with(|cs| USB_LINK.borrow_ref_mut(cs).take());
    }
    if let Some(link) = LINK.as_mut() {
        link.serve();
    }
}

#[hal::entry]
fn main() -> ! {
    let Some(mut pac) = pac::Peripherals::take() else {
        halt()
    };
    let Some(mut core) = pac::CorePeripherals::take() else {
        halt()
    };
    let mut watchdog = hal::Watchdog::new(pac.WATCHDOG);
    let Ok(clocks) = hal::clocks::init_clocks_and_plls(
        hardware::XTAL_FREQ_HZ,
        pac.XOSC,
        pac.CLOCKS,
        pac.PLL_SYS,
        pac.PLL_USB,
        &mut pac.RESETS,
        &mut watchdog,
    ) else {
        halt()
    };
    let sio = hal::Sio::new(pac.SIO);
    let pins = hal::gpio::Pins::new(
        pac.IO_BANK0,
        pac.PADS_BANK0,
        sio.gpio_bank0,
        &mut pac.RESETS,
    );
    let mut timer = hal::Timer::new(pac.TIMER, &mut pac.RESETS, &clocks);

    // The DAC on I²C0, at mid-scale (zero coil current) before the loop starts.
    let sda: Pin<Gpio4, FunctionI2C, PullNone> = pins.gpio4.reconfigure();
    let scl: Pin<Gpio5, FunctionI2C, PullNone> = pins.gpio5.reconfigure();
    let i2c = hal::I2C::i2c0_with_external_pull_up(
        pac.I2C0,
        sda,
        scl,
        hardware::I2C_FREQ_HZ.Hz(),
        &mut pac.RESETS,
        clocks.system_clock.freq(),
    );
    let mut dac = Mcp4725::new(i2c::Bus::new(i2c), hardware::DAC_ADDRESS);
    let Ok(hw) = hardware::hardware() else { halt() };
    // A DAC that does not answer is reported in the telemetry (hardware_errors, every
    // sample) and looked for again every second.
    let found = probe(&mut dac);
    if let Some(a) = found {
        DAC_FOUND.store(a, Ordering::Relaxed);
    } else {
        dac.set_address(hardware::DAC_ADDRESS);
    }

    let Ok(adc_pin) = hal::adc::AdcPin::new(pins.gpio26.into_floating_input()) else {
        halt()
    };
    let Ok(detector) = adc::PicoAdc::new(pac.ADC, &mut pac.RESETS, adc_pin) else {
        halt()
    };

    // USB CDC-ACM, the host link, before the board is built: it enumerates (served by its
    // interrupt) while the method's state is computed (≈ 0.8 s).
    let Some(usb_bus) = cortex_m::singleton!(: UsbBusAllocator<hal::usb::UsbBus> =
    UsbBusAllocator::new(hal::usb::UsbBus::new(
        pac.USBCTRL_REGS,
        pac.USBCTRL_DPRAM,
        clocks.usb_clock,
        true,
        &mut pac.RESETS,
    ))) else {
        halt()
    };
    let usb_bus: &'static UsbBusAllocator<hal::usb::UsbBus> = usb_bus;
    let serial = SerialPort::new(usb_bus);
    // The serial number: the flash chip's unique ID in hex, so that boards on one host differ
    // (read with interrupts off, before the USB interrupt is unmasked).
    let id = flash::unique_id();
    let Some(serial_text) = cortex_m::singleton!(: [u8; 16] = [0; 16]) else {
        halt()
    };
    for (i, b) in id.iter().enumerate() {
        const HEX: &[u8; 16] = b"0123456789ABCDEF";
        serial_text[2 * i] = HEX[(b >> 4) as usize];
        serial_text[2 * i + 1] = HEX[(b & 0xF) as usize];
    }
    let serial_text: &'static [u8; 16] = serial_text;
    let serial_number = core::str::from_utf8(serial_text).unwrap_or("rp2040");
    let strings = [StringDescriptors::default()
        .manufacturer("echolock")
        .product("echolock board")
        .serial_number(serial_number)];
    let Ok(builder) = UsbDeviceBuilder::new(usb_bus, UsbVidPid(0x16c0, 0x27dd)).strings(&strings)
    else {
        halt()
    };
    // 64-byte control packets, as the Pico SDK uses (the emulator's USB host reads a
    // descriptor in one packet).
    let Ok(builder) = builder.max_packet_size_0(64) else {
        halt()
    };
    let usb = builder.device_class(usbd_serial::USB_CLASS_CDC).build();
    critical_section::with(|cs| {
        USB_LINK.borrow(cs).replace(Some(UsbLink {
            usb,
            serial,
            decoder: FrameDecoder::new(),
            flash: flash::FlashStore,
            out: [0; 64],
            out_pos: 0,
            out_len: 0,
            board_up: false,
            early: [0; EARLY_CAPACITY],
            early_len: 0,
        }))
    });
    // SAFETY: priorities matter to no critical section here (every shared state is behind
    // `critical_section`, which masks all interrupts); the USB interrupt's handler touches
    // only `USB_LINK` (initialised just above) and the board through critical sections.
    #[allow(unsafe_code)]
    unsafe {
        core.NVIC.set_priority(pac::Interrupt::TIMER_IRQ_0, 0);
        core.NVIC
            .set_priority(pac::Interrupt::USBCTRL_IRQ, USB_PRIORITY);
        pac::NVIC::unmask(pac::Interrupt::USBCTRL_IRQ);
    }

    let mut flash = flash::FlashStore;
    let Ok(board) = Board::start(hw, &mut flash, &default_settings()) else {
        halt()
    };

    let Some(mut alarm) = timer.alarm_0() else {
        halt()
    };
    alarm.enable_interrupt();
    let period = period_ns(board.settings().instrument.sample_rate_hz);
    watchdog.pause_on_debug(true);
    watchdog.start(WATCHDOG_US.micros());
    let mut sample_loop = SampleLoop {
        board,
        detector,
        dac,
        dac_present: found.is_some(),
        next_code: DAC_MID,
        dac_busy: false,
        since_probe: 0,
        alarm,
        timer,
        watchdog,
        next_ns: 0,
        period_ns: period,
        log: ReplayLog {
            active: false,
            overflow: false,
            len: 0,
            codes: [0; REPLAY_CAPACITY],
        },
    };
    sample_loop.next_ns = sample_loop.now_ns() + period;
    sample_loop.schedule();
    critical_section::with(|cs| LOOP.borrow(cs).replace(Some(sample_loop)));
    // SAFETY: the handler only touches `LOOP`, which is initialised just above, through a
    // critical section.
    #[allow(unsafe_code)]
    unsafe {
        pac::NVIC::unmask(pac::Interrupt::TIMER_IRQ_0);
    }
    // The board's `Hello` (queued by `Board::start`) and anything the host sent meanwhile.
    force_usb_interrupt(true);

    // The main loop does only the long work; USB is served by its interrupt, the samples by
    // theirs.
    loop {
        // The period's end first; a retune starts right after one (it takes ≈ 0.3 s, and
        // must be swapped in before the period after next ends, or that period's end falls
        // into the sample interrupt); a restart at once (the method is paused meanwhile).
        let processed = period_work();
        let job = critical_section::with(|cs| {
            let cell = JOBS.borrow(cs);
            let mut jobs = cell.get();
            let j = jobs.next.filter(|j| j.restart || processed)?;
            jobs.next = None;
            cell.set(jobs);
            Some(j)
        });
        if let Some(j) = job {
            rebuild(j);
        } else if !processed {
            // Sleep until the next interrupt (the sample tick, at the latest).
            cortex_m::asm::wfi();
        }
    }
}
