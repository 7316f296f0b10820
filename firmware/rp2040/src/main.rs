//! echolock board firmware for the Raspberry Pi Pico (RP2040, Cortex-M0+ at 125 MHz, no FPU).
//!
//! * A fixed-rate loop on the timer's alarm 0 interrupt: at each tick the ADC converts the
//!   electrometer's output, [`echolock_board::Board::sample`] runs the method (the
//!   spin-rotator) and the MCP4725 gets the new code by an I²C fast write. The next alarm is
//!   due at an absolute time (nanosecond bookkeeping, so the mean rate is exact); a tick that
//!   comes too late is skipped and counted in the telemetry's `overruns`.
//! * The main loop serves USB (CDC-ACM serial): it moves telemetry from the board's queue to
//!   the host, decodes commands, validates them *outside* the critical section
//!   ([`echolock_board::plan`]), swaps the result in inside it, stores the settings in flash
//!   and queues the reply.
//! * The settings live in the last flash sector ([`flash`]) and are read back at reset.
//!
//! Pins and converters: [`hardware`].
#![no_std]
#![no_main]

mod adc;
mod flash;
mod hardware;

use core::cell::RefCell;
use critical_section::Mutex;
use echolock_board::mcp4725::{Mcp4725, PowerDown};
use echolock_board::wire::{Frame, FrameDecoder, Outcome};
use echolock_board::{Board, Plan, default_settings, plan, store};
use hal::Clock;
use hal::fugit::RateExtU32;
use hal::gpio::bank0::{Gpio4, Gpio5, Gpio26};
use hal::gpio::{FunctionI2C, FunctionSioInput, Pin, PullNone, PullUp};
use hal::pac;
use hal::pac::interrupt;
use hal::timer::{Alarm, Alarm0, Instant};
use panic_halt as _;
use rp2040_hal as hal;
use usb_device::UsbError;
use usb_device::class_prelude::UsbBusAllocator;
use usb_device::prelude::{StringDescriptors, UsbDeviceBuilder, UsbVidPid};
use usbd_serial::SerialPort;

/// Second-stage boot loader for the Pico's W25Q080-compatible flash.
#[allow(unsafe_code)] // the boot ROM finds boot2 by its section; `#[used]` keeps it
#[unsafe(link_section = ".boot2")]
#[used]
pub static BOOT2_FIRMWARE: [u8; 256] = rp2040_boot2::BOOT_LOADER_W25Q080;

type I2cBus = hal::I2C<
    pac::I2C0,
    (
        Pin<Gpio4, FunctionI2C, PullUp>,
        Pin<Gpio5, FunctionI2C, PullUp>,
    ),
>;
type Dac = Mcp4725<I2cBus>;
type Detector = adc::PicoAdc<hal::adc::AdcPin<Pin<Gpio26, FunctionSioInput, PullNone>>>;

/// Earliest an alarm may be set ahead of the present (ns).
const LEAD_NS: u64 = 5_000;

/// Everything the sample interrupt touches.
struct SampleLoop {
    board: Board,
    detector: Detector,
    dac: Dac,
    alarm: Alarm0,
    timer: hal::Timer,
    next_ns: u64,
    period_ns: u64,
}

static LOOP: Mutex<RefCell<Option<SampleLoop>>> = Mutex::new(RefCell::new(None));

fn period_ns(sample_rate_hz: f32) -> u64 {
    (1.0e9f64 / sample_rate_hz as f64 + 0.5) as u64
}

impl SampleLoop {
    fn now_ns(&self) -> u64 {
        self.timer.get_counter().ticks() * 1000
    }

    /// One tick: convert, step, write, and set the next alarm.
    fn tick(&mut self) {
        self.alarm.clear_interrupt();
        self.board.step_hardware(&mut self.detector, &mut self.dac);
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

/// Nothing sensible is left to do (the hardware could not be brought up): stop here, with
/// the DAC at whatever it last had.
fn halt() -> ! {
    loop {
        cortex_m::asm::wfi();
    }
}

/// Answer one received frame: validate outside the critical section, swap in inside it,
/// store, reply.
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
    match plan(&settings, &hw, &info, received) {
        Plan::Answer { to_seq, outcome } => {
            with_loop(|l| l.board.reply(to_seq, outcome));
        }
        Plan::Install { to_seq, prepared } => {
            let restarted = with_loop(|l| {
                let r = l.board.install(prepared);
                l.retime();
                r
            })
            .unwrap_or(false);
            let stored = store::save(flash, &prepared.settings);
            // The loop stood still while the flash was written; the alarm that fell due
            // meanwhile fires as soon as interrupts are back, and its tick counts the samples
            // it missed as overruns.
            with_loop(|l| {
                l.board.reply(
                    to_seq,
                    Outcome::Applied {
                        settings: prepared.settings,
                        restarted,
                        stored,
                    },
                )
            });
        }
        Plan::Ignore => {}
    }
}

#[hal::entry]
fn main() -> ! {
    let Some(mut pac) = pac::Peripherals::take() else {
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
    let sda: Pin<Gpio4, FunctionI2C, PullUp> = pins.gpio4.reconfigure();
    let scl: Pin<Gpio5, FunctionI2C, PullUp> = pins.gpio5.reconfigure();
    let i2c = hal::I2C::i2c0(
        pac.I2C0,
        sda,
        scl,
        hardware::I2C_FREQ_HZ.Hz(),
        &mut pac.RESETS,
        clocks.system_clock.freq(),
    );
    let mut dac = Mcp4725::new(i2c, hardware::DAC_ADDRESS);
    let Ok(hw) = hardware::hardware() else { halt() };
    let mid = hw.dac.code(0.0);
    // A DAC that does not answer is reported in the telemetry (hardware_errors) and the
    // board keeps trying at every sample.
    let dac_ok = dac.write_dac(mid, PowerDown::Normal).is_ok();

    let adc = hal::Adc::new(pac.ADC, &mut pac.RESETS);
    let Ok(adc_pin) = hal::adc::AdcPin::new(pins.gpio26.into_floating_input()) else {
        halt()
    };
    let detector = adc::PicoAdc::new(adc, adc_pin);

    let mut flash = flash::FlashStore;
    let Ok(mut board) = Board::start(hw, &mut flash, &default_settings()) else {
        halt()
    };
    if !dac_ok {
        board.note_hardware_error();
    }

    let Some(mut alarm) = timer.alarm_0() else {
        halt()
    };
    alarm.enable_interrupt();
    let period = period_ns(board.settings().instrument.sample_rate_hz);
    let mut sample_loop = SampleLoop {
        board,
        detector,
        dac,
        alarm,
        timer,
        next_ns: 0,
        period_ns: period,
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

    // USB CDC-ACM: the host link.
    let usb_bus = UsbBusAllocator::new(hal::usb::UsbBus::new(
        pac.USBCTRL_REGS,
        pac.USBCTRL_DPRAM,
        clocks.usb_clock,
        true,
        &mut pac.RESETS,
    ));
    let mut serial = SerialPort::new(&usb_bus);
    let strings = [StringDescriptors::default()
        .manufacturer("echolock")
        .product("echolock board")
        .serial_number("rp2040")];
    let Ok(builder) = UsbDeviceBuilder::new(&usb_bus, UsbVidPid(0x16c0, 0x27dd)).strings(&strings)
    else {
        halt()
    };
    let mut usb = builder.device_class(usbd_serial::USB_CLASS_CDC).build();

    let mut decoder = FrameDecoder::new();
    let mut out = [0u8; 64];
    let (mut out_pos, mut out_len) = (0usize, 0usize);
    loop {
        if usb.poll(&mut [&mut serial]) {
            let mut buf = [0u8; 64];
            if let Ok(n) = serial.read(&mut buf) {
                for &b in &buf[..n] {
                    if let Some(r) = decoder.push(b) {
                        handle(r, &mut flash);
                    }
                }
            }
        }
        if out_pos == out_len {
            out_len = with_loop(|l| l.board.poll_output(&mut out)).unwrap_or(0);
            out_pos = 0;
        }
        if out_pos < out_len {
            match serial.write(&out[out_pos..out_len]) {
                Ok(n) => out_pos += n,
                Err(UsbError::WouldBlock) => {}
                // No host: the bytes are dropped here and the board's queue keeps filling
                // until it drops whole frames, which the host sees as sequence gaps.
                Err(_) => out_pos = out_len,
            }
        }
    }
}
