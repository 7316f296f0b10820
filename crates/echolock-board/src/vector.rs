//! A fixed, deterministic test vector for the board logic: the whole [`Board`] (sample
//! step, telemetry encoding, command handling) in closed loop with a small `f32` instrument
//! whose noise comes from a fixed-seed integer generator. Everything is `f32` with `libm`, so
//! the host and the microcontroller must produce the same text, bit for bit; the QEMU test
//! (`tests/qemu.rs`) runs it under `qemu-system-arm` and compares it with the host's.
//!
//! The run (at 1 kHz): lock from 0.6 A onto a perfect amplitude of 0.55 A (the controller is
//! told the vector's instrument); at 8 s the beam "changes energy" (perfect amplitude 0.58 A);
//! from 12 s to 14 s the polarisation vanishes
//! (the hold); commands arrive at 5 s (accepted: tracking bandwidth and centre offset) and at
//! 6 s (refused: an unstable acquisition bandwidth), and an unknown command at 7 s. The main
//! loop's work (a period's end, [`Board::idle`]) runs between samples; when it runs does not
//! change the text.
//!
//! Output lines: one per sawtooth period with the read-outs as IEEE-754 bit patterns
//! (`p <n> a=<bits> e=<bits> P=<bits> d=<bits> C=<bits> <flags>`), and a final line with CRCs
//! of every DAC code and every byte the board sent. A [`Clock`] measures the ticks each
//! [`Board::sample`] takes (the firmware's per-sample cost, in the interrupt) and each
//! [`Board::idle`] that did work (the main loop's); they are returned, not printed.

use crate::app::Board;
use crate::hardware::Hardware;
use crate::settings::{default_settings, key_index};
use crate::store::MemoryStore;
use crate::wire::{Frame, Message};
use core::fmt::Write;
use echolock_core::SettingError;
use echolock_core::coil::{CoilDac, DetectorAdc};
use echolock_protocol::{CRC, Change, Command, MAX_WIRE_BYTES, PROTOCOL_VERSION, encode};

/// Samples in the standard vector (20 s at 1 kHz).
pub const STANDARD_SAMPLES: u32 = 20_000;

/// A free-running counter for cost measurements (ticks of any fixed rate).
pub trait Clock {
    /// Ticks elapsed since an arbitrary origin (wrapping).
    fn now(&mut self) -> u32;
}

/// A clock that does not move (the host, where only the output text matters).
pub struct NoClock;

impl Clock for NoClock {
    fn now(&mut self) -> u32 {
        0
    }
}

/// Ticks spent in [`Board::sample`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Cost {
    /// Samples measured.
    pub samples: u32,
    /// Total ticks.
    pub total_ticks: u64,
    /// Fewest ticks of one sample.
    pub min_ticks: u32,
    /// Most ticks of one sample.
    pub max_ticks: u32,
    /// Ticks of the samples that also encoded a telemetry frame.
    pub telemetry_ticks: u64,
    /// Main-loop calls of [`Board::idle`] that processed a period's end.
    pub idle_calls: u32,
    /// Ticks of those calls, in total and the most of one.
    pub idle_total_ticks: u64,
    /// See `idle_total_ticks`.
    pub idle_max_ticks: u32,
    /// Samples that encoded a telemetry frame.
    pub telemetry_samples: u32,
}

/// The vector's hardware: a 12-bit 5 V DAC into 0.428 A/V, a 12-bit 3.3 V ADC (RP2040).
pub fn vector_hardware() -> Result<Hardware, SettingError> {
    Ok(Hardware {
        dac: CoilDac::new(12, 5.0, 0.428)?,
        adc: DetectorAdc::new(12, 3.3)?,
        name: "vector",
        max_sample_rate_hz: 100_000.0,
        output_delay_samples: 0,
    })
}

/// Linear congruential generator (Numerical Recipes constants): integer-only, so the same
/// on every machine.
struct Lcg(u32);
impl Lcg {
    fn uniform(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (self.0 >> 8) as f32 * (1.0 / 16_777_216.0)
    }
    /// Approximately normal, unit variance (Irwin–Hall of four).
    fn normal(&mut self) -> f32 {
        let s = self.uniform() + self.uniform() + self.uniform() + self.uniform();
        (s - 2.0) * 1.732_050_8
    }
}

fn command_bytes(seq: u32, command: Command, out: &mut [u8; MAX_WIRE_BYTES]) -> usize {
    encode(
        &Frame {
            seq,
            message: Message::Command(command),
        },
        out,
    )
    .unwrap_or(0)
}

/// Run `samples` samples of the vector; write the comparison text to `out`; return the cost.
/// The main loop's work ([`Board::idle`]) runs after every sample, as in the firmware.
pub fn run<W: Write, C: Clock>(
    samples: u32,
    out: &mut W,
    clock: &mut C,
) -> Result<Cost, core::fmt::Error> {
    run_with_idle(samples, out, clock, Some(1))
}

/// [`run`] with [`Board::idle`] after every `idle_every`-th sample (`None`: never, so every
/// period's end is processed in the sample step of the next one). The text does not depend
/// on it.
pub fn run_with_idle<W: Write, C: Clock>(
    samples: u32,
    out: &mut W,
    clock: &mut C,
    idle_every: Option<u32>,
) -> Result<Cost, core::fmt::Error> {
    let hw = vector_hardware().map_err(|_| core::fmt::Error)?;
    // Two slots: the emulated Cortex-M0 has little RAM.
    let mut store = MemoryStore::<{ crate::store::SLOT * 2 }>::default();
    // The controller is told the vector's instrument (below): one detector pole at 15 Hz,
    // the delay of 6 samples, a single velocity (no wavelength spread). Told the paper's
    // instrument instead (a second pole at 84.6 Hz, 0.33 ms more delay), its model is off by
    // 0.14 rad at 2f: the two signs of the centre offset read |P| 8 % apart and the
    // polarisation test restarts its reference every few periods (holds and unlocks); a
    // delay 0.5 ms off already costs a few unlocks in the 100 periods.
    let mut defaults = default_settings();
    for (key, value) in [
        ("response_f1_hz", "15"),
        ("response_f2_hz", "inf"),
        ("response_tau_s", "0.006"),
        ("wavelength_spread_rel", "0"),
    ] {
        defaults
            .set_text(key, value)
            .map_err(|_| core::fmt::Error)?;
    }
    // A small output queue: the vector reads the link after every sample, and the emulated
    // Cortex-M0 has 16 kB of RAM.
    // Borrowed where it was started, not moved out of the result: one copy on the stack.
    let mut started = Board::<512>::start(hw, &mut store, &defaults);
    let board = match &mut started {
        Ok(b) => b,
        Err(_) => return Err(core::fmt::Error),
    };
    let fs = defaults.instrument.sample_rate_hz;
    // Instrument: delay of 6 samples, one pole at 15 Hz, C = 1.2 V, |P| = 0.36, δ = 0.7 rad.
    let mut delay = [0f32; 6];
    let mut delay_at = 0usize;
    let pole = 1.0 - libm::expf(-core::f32::consts::TAU * 15.0 / fs);
    let mut filtered = 1.2f32;
    let mut rng = Lcg(12345);
    let mut adc_code = hw.adc.max_code() / 3;
    let mut dac_crc = CRC.digest();
    let mut wire_crc = CRC.digest();
    let mut wire_bytes = 0u32;
    let mut last_periods = 0u32;
    let mut cost = Cost {
        min_ticks: u32::MAX,
        ..Cost::default()
    };
    let mut cmd = [0u8; MAX_WIRE_BYTES];
    let mut tx = [0u8; 256];
    for k in 0..samples {
        let t_s = k as f32 / fs;
        // Commands, between samples as the firmware's main loop delivers them.
        let n = match k {
            5000 => {
                let mut v = heapless::Vec::new();
                if let Some(c) =
                    key_index("tracking_bandwidth_hz").and_then(|k| Change::new(k, "0.02"))
                {
                    let _ = v.push(c);
                }
                if let Some(c) = key_index("centre_offset_rel").and_then(|k| Change::new(k, "0.2"))
                {
                    let _ = v.push(c);
                }
                command_bytes(1, Command::Set(v), &mut cmd)
            }
            6000 => {
                let mut v = heapless::Vec::new();
                if let Some(c) = key_index("centre_offset_rel").and_then(|k| Change::new(k, "0.1"))
                {
                    let _ = v.push(c);
                }
                if let Some(c) =
                    key_index("acquisition_bandwidth_hz").and_then(|k| Change::new(k, "3"))
                {
                    let _ = v.push(c);
                }
                command_bytes(2, Command::Set(v), &mut cmd)
            }
            7000 => {
                // An intact frame with message index 9: not a message of this version.
                let mut raw = [PROTOCOL_VERSION, 3, 9, 0, 0, 0, 0];
                let c = CRC.checksum(&raw[..3]).to_le_bytes();
                raw[3..].copy_from_slice(&c);
                cmd[0] = 0;
                let m = echolock_protocol::cobs::encode(&raw, &mut cmd[1..]).unwrap_or(0);
                cmd[1 + m] = 0;
                m + 2
            }
            7100 => command_bytes(4, Command::GetSettings, &mut cmd),
            _ => 0,
        };
        if n > 0 {
            board.receive(&cmd[..n], &mut store);
        }

        let before = board.output_pending();
        let t0 = clock.now();
        let dac_code = board.sample(Some(adc_code));
        let dt = clock.now().wrapping_sub(t0);
        cost.samples += 1;
        cost.total_ticks += dt as u64;
        cost.min_ticks = cost.min_ticks.min(dt);
        cost.max_ticks = cost.max_ticks.max(dt);
        if board.output_pending() > before {
            cost.telemetry_ticks += dt as u64;
            cost.telemetry_samples += 1;
        }
        dac_crc.update(&dac_code.to_le_bytes());
        if idle_every.is_some_and(|n| n > 0 && k % n == 0) {
            let t0 = clock.now();
            let worked = board.idle();
            let dt = clock.now().wrapping_sub(t0);
            if worked {
                cost.idle_calls += 1;
                cost.idle_total_ticks += dt as u64;
                cost.idle_max_ticks = cost.idle_max_ticks.max(dt);
            }
        }
        loop {
            let m = board.poll_output(&mut tx);
            if m == 0 {
                break;
            }
            wire_crc.update(&tx[..m]);
            wire_bytes += m as u32;
        }

        // The instrument over this interval, sampled at its end.
        let a0 = if t_s < 8.0 { 0.55 } else { 0.58 };
        let p = if (12.0..14.0).contains(&t_s) {
            0.0
        } else {
            0.36
        };
        let omega = core::f32::consts::PI / a0;
        let current_a = hw.dac.current_a(dac_code);
        let intensity = 1.2 * (1.0 + p * libm::cosf(omega * current_a - 0.7));
        let delayed = core::mem::replace(&mut delay[delay_at], intensity);
        delay_at = (delay_at + 1) % delay.len();
        filtered += pole * (delayed - filtered);
        let v = filtered + 0.004 * rng.normal();
        let code = libm::floorf(v / hw.adc.volts_per_code());
        adc_code = if code <= 0.0 {
            0
        } else if code >= hw.adc.max_code() as f32 {
            hw.adc.max_code()
        } else {
            code as u16
        };

        let st = crate::method::Controller::status(board.method());
        if st.periods != last_periods {
            last_periods = st.periods;
            writeln!(
                out,
                "p {} a={:08x} e={:08x} P={:08x} d={:08x} C={:08x} {}{}{}",
                st.periods,
                st.amplitude_a.to_bits(),
                st.error.to_bits(),
                st.polarisation.to_bits(),
                st.phase_rad.to_bits(),
                st.offset_v.to_bits(),
                if st.locked { 'L' } else { '-' },
                if st.holding { 'H' } else { '-' },
                if st.valid { 'V' } else { '-' },
            )?;
        }
    }
    writeln!(
        out,
        "end samples={} dac_crc={:08x} wire_crc={:08x} wire_bytes={} rx_errors={} centre_offset_rel={:08x}",
        samples,
        dac_crc.finalize(),
        wire_crc.finalize(),
        wire_bytes,
        board.rx_errors(),
        board.settings().controller.centre_offset_rel.to_bits(),
    )?;
    Ok(cost)
}
