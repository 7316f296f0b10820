//! The board application: the fixed-rate sample step (ADC code in, DAC code out), the
//! telemetry it sends, and the commands it answers. Hardware-independent: the firmware calls
//! [`Board::sample`] from its timer interrupt and moves bytes between the link and
//! [`Board::receive`] / [`Board::poll_output`]; the virtual board does the same against the
//! simulator.
//!
//! Commands are handled in two halves so that the slow half never blocks the sample loop:
//! [`plan`] validates a command against a copy of the settings and builds the new method
//! (the firmware runs it outside its critical section), then [`Board::install`] swaps it in
//! (a copy of a few hundred bytes). A command is applied whole or not at all.

use crate::hardware::{CoilOutput, DetectorInput, Hardware, SettingsStore};
use crate::method::{Controller, Method};
use crate::prepare::{Prepared, prepare};
use crate::settings::{BoardSettings, default_settings, keys};
use crate::store;
use crate::tx::TxQueue;
use crate::wire::{Frame, FrameDecoder, Message, Outcome, Reply, Telemetry};
use echolock_core::settings::SetError;
use echolock_protocol::{
    BoardInfo, Change, Command, DecodeError, MAX_WIRE_BYTES, PROTOCOL_VERSION, Refusal,
    SettingsSource, bounded, encode,
};

/// Name and version of the board logic, reported in [`BoardInfo::firmware`].
pub const FIRMWARE: &str = concat!("echolock ", env!("CARGO_PKG_VERSION"));

/// Bytes of telemetry and replies the board buffers for a slow link (about two seconds of
/// telemetry at the default rate); frames that do not fit are dropped and counted.
pub const TX_CAPACITY: usize = 8192;

/// Room in the output queue that telemetry leaves free for a reply (one frame).
pub const REPLY_RESERVE: usize = MAX_WIRE_BYTES;

/// The board: settings, the running method, counters, and the link's buffers (`TX` bytes of
/// output queue).
#[derive(Clone, Debug)]
pub struct Board<const TX: usize = TX_CAPACITY> {
    hw: Hardware,
    settings: BoardSettings,
    method: Method,
    info: BoardInfo,
    seq: u32,
    sample_index: u32,
    countdown: u32,
    overruns: u32,
    hardware_errors: u32,
    dropped_frames: u32,
    rx_errors: u32,
    rx: FrameDecoder,
    tx: TxQueue<TX>,
}

/// What to do about one received frame (see [`plan`]).
#[derive(Clone, Debug, PartialEq)]
#[allow(clippy::large_enum_variant)] // built and consumed at once, never stored
pub enum Plan {
    /// Answer the frame `to_seq` and change nothing.
    Answer {
        /// Sequence number of the command.
        to_seq: u32,
        /// The answer.
        outcome: Outcome,
    },
    /// Install validated settings, store them and answer `Applied`.
    Install {
        /// Sequence number of the command.
        to_seq: u32,
        /// The settings and their method.
        prepared: Prepared,
    },
    /// Nothing to answer (a damaged frame, or the first partial one).
    Ignore,
}

/// Decide what a received frame asks for, against the settings in force. Pure: it changes
/// nothing, so a refused command leaves the board exactly as it was.
pub fn plan(
    current: &BoardSettings,
    hw: &Hardware,
    info: &BoardInfo,
    received: Result<Frame, DecodeError>,
) -> Plan {
    let frame = match received {
        Ok(f) => f,
        Err(DecodeError::UnknownMessage { seq }) => {
            return Plan::Answer {
                to_seq: seq,
                outcome: Outcome::Refused(Refusal::formatted(
                    "command",
                    format_args!(
                        "unknown command: not part of protocol version {PROTOCOL_VERSION} as this board ({FIRMWARE}) speaks it"
                    ),
                )),
            };
        }
        Err(_) => return Plan::Ignore,
    };
    let to_seq = frame.seq;
    let refuse = |r: Refusal| Plan::Answer {
        to_seq,
        outcome: Outcome::Refused(r),
    };
    let command = match frame.message {
        Message::Command(c) => c,
        _ => {
            return refuse(Refusal::new(
                "command",
                "the board takes commands only (this frame is a board message)",
            ));
        }
    };
    match command {
        Command::Ping => Plan::Answer {
            to_seq,
            outcome: Outcome::Pong(info.clone()),
        },
        Command::GetSettings => Plan::Answer {
            to_seq,
            outcome: Outcome::Settings(*current),
        },
        Command::Set(changes) => {
            if changes.is_empty() {
                return refuse(Refusal::new("command", "`set` without any setting"));
            }
            match with_changes(current, &changes) {
                Ok(next) => match prepare(&next, hw) {
                    Ok(prepared) => Plan::Install { to_seq, prepared },
                    Err(r) => refuse(r),
                },
                Err(r) => refuse(r),
            }
        }
        Command::RestoreDefaults => match prepare(&default_settings(), hw) {
            Ok(prepared) => Plan::Install { to_seq, prepared },
            Err(r) => refuse(r),
        },
    }
}

/// `current` with every change applied (types checked, ranges not yet), or the refusal of the
/// first change that names no key, gives a value of the wrong type, or repeats a key.
fn with_changes(current: &BoardSettings, changes: &[Change]) -> Result<BoardSettings, Refusal> {
    let mut next = *current;
    for (i, c) in changes.iter().enumerate() {
        let Some(row) = keys().nth(c.key as usize) else {
            return Err(Refusal::formatted(
                "command",
                format_args!(
                    "key position {}: this board has {} settings (`echolock board get` lists them)",
                    c.key,
                    keys().count()
                ),
            ));
        };
        let k = row.name;
        if changes[..i].iter().any(|d| d.key == c.key) {
            return Err(Refusal::formatted(
                k,
                format_args!("`{k}` is given twice in one command: give each setting once"),
            ));
        }
        match next.set_text(k, &c.value) {
            Ok(()) => {}
            Err(SetError::UnknownKey) => {
                return Err(Refusal::formatted(
                    k,
                    format_args!("`{k}`: no such setting (`echolock board get` lists them)"),
                ));
            }
            Err(SetError::BadValue(takes)) => {
                let unit = row.unit;
                return Err(Refusal::formatted(
                    k,
                    format_args!(
                        "`{k}` = {}: must be {takes}{}{unit}{}",
                        c.value,
                        if unit.is_empty() { "" } else { " (" },
                        if unit.is_empty() { "" } else { ")" },
                    ),
                ));
            }
        }
    }
    Ok(next)
}

impl<const TX: usize> Board<TX> {
    /// Start the board on `hw`: the settings stored in `store` if they are intact and valid,
    /// else `defaults`. Fails only if `defaults` themselves are refused. Queues a `Hello`.
    // Not inlined: its temporaries (a whole controller being built) would otherwise share
    // the caller's frame, which on a 16 kB Cortex-M0 does not leave room for the rest.
    #[inline(never)]
    pub fn start<S: SettingsStore>(
        hw: Hardware,
        store: &mut S,
        defaults: &BoardSettings,
    ) -> Result<Self, Refusal> {
        let (prepared, source) = Self::initial(store, &hw, defaults)?;
        let info = BoardInfo {
            protocol_version: PROTOCOL_VERSION,
            firmware: bounded(FIRMWARE),
            hardware: bounded(hw.name),
            settings_source: source,
        };
        let mut board = Board {
            hw,
            settings: prepared.settings,
            method: prepared.method,
            info,
            seq: 0,
            sample_index: 0,
            countdown: prepared.settings.board.telemetry_every_samples,
            overruns: 0,
            hardware_errors: 0,
            dropped_frames: 0,
            rx_errors: 0,
            rx: FrameDecoder::new(),
            tx: TxQueue::new(),
        };
        board.send(Message::Hello(board.info.clone()));
        Ok(board)
    }

    /// The settings to start with, prepared: the stored ones if they are intact and valid,
    /// else `defaults` (one prepared controller on the stack at a time).
    #[inline(never)]
    fn initial<S: SettingsStore>(
        store: &mut S,
        hw: &Hardware,
        defaults: &BoardSettings,
    ) -> Result<(Prepared, SettingsSource), Refusal> {
        let (settings, source) = match store::load(store) {
            Ok(s) => {
                if let Ok(p) = prepare(&s, hw) {
                    return Ok((p, SettingsSource::Stored));
                }
                (*defaults, SettingsSource::StoredInvalid)
            }
            Err(store::RecordError::Empty) => (*defaults, SettingsSource::Defaults),
            Err(_) => (*defaults, SettingsSource::StoredInvalid),
        };
        Ok((prepare(&settings, hw)?, source))
    }

    /// One sample: the ADC code just converted (`None` if the conversion failed) → the DAC
    /// code to write now. Queues a telemetry frame every `telemetry_every_samples` samples.
    #[inline]
    pub fn sample(&mut self, adc_code: Option<u16>) -> u16 {
        let v = match adc_code {
            Some(c) => self.hw.adc.volts(c),
            None => {
                self.hardware_errors = self.hardware_errors.saturating_add(1);
                f32::NAN
            }
        };
        let command_a = self.method.step(v);
        let code = self.hw.dac.code(command_a);
        self.sample_index = self.sample_index.wrapping_add(1);
        self.countdown -= 1;
        if self.countdown == 0 {
            self.countdown = self.settings.board.telemetry_every_samples;
            self.send_telemetry(adc_code.unwrap_or(u16::MAX), code);
        }
        code
    }

    /// The work the main loop does between samples: the method's period end (outside the
    /// sample interrupt, so that the board keeps a high sample rate). The results are the
    /// same whenever it runs, or if it never does (the next period's end then does it).
    // Not inlined: its temporaries (a whole controller being built) would otherwise share
    // the caller's frame, which on a 16 kB Cortex-M0 does not leave room for the rest.
    #[inline(never)]
    pub fn idle(&mut self) -> bool {
        self.method.idle()
    }

    /// [`Self::sample`] with the hardware: convert, step, write. Failures are counted in
    /// the telemetry's `hardware_errors` (a failed conversion enters the controller as an
    /// invalid sample, which its input guard handles).
    pub fn step_hardware<A: DetectorInput, D: CoilOutput>(&mut self, adc: &mut A, dac: &mut D) {
        let code = self.sample(adc.read_code().ok());
        if dac.write_code(code).is_err() {
            self.note_hardware_error();
        }
    }

    /// Count a failed hardware operation.
    pub fn note_hardware_error(&mut self) {
        self.hardware_errors = self.hardware_errors.saturating_add(1);
    }

    /// Count `n` samples the fixed-rate loop could not take on time.
    pub fn note_overruns(&mut self, n: u32) {
        self.overruns = self.overruns.saturating_add(n);
    }

    fn send_telemetry(&mut self, adc_code: u16, dac_code: u16) {
        let s = self.method.status();
        let t = Telemetry {
            sample_index: self.sample_index,
            adc_code,
            dac_code,
            method: Some(self.method.kind()),
            amplitude_a: s.amplitude_a,
            error: s.error,
            polarisation: s.polarisation,
            phase_rad: s.phase_rad,
            offset_v: s.offset_v,
            locked: s.locked,
            holding: s.holding,
            valid: s.valid,
            periods: s.periods,
            invalid_samples: s.invalid_samples,
            overruns: self.overruns,
            hardware_errors: self.hardware_errors,
            dropped_frames: self.dropped_frames,
        };
        self.send(Message::Telemetry(t));
    }

    /// Number, encode and queue a frame; a frame that does not fit is dropped and counted
    /// (its sequence number is used all the same, so the host sees the gap).
    ///
    /// Telemetry leaves room for one reply ([`REPLY_RESERVE`] bytes): however fast the
    /// telemetry and however slow the link, the answer to a command is never the frame that
    /// is dropped.
    fn send(&mut self, message: Message) {
        let telemetry = matches!(message, Message::Telemetry(_));
        let frame = Frame {
            seq: self.seq,
            message,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut wire = [0u8; MAX_WIRE_BYTES];
        let ok = match encode(&frame, &mut wire) {
            Ok(n) if telemetry && self.tx.free() < n + REPLY_RESERVE => false,
            Ok(n) => self.tx.push_all(&wire[..n]),
            Err(_) => false,
        };
        if !ok {
            self.dropped_frames = self.dropped_frames.saturating_add(1);
        }
    }

    /// Bytes received from the host: decode and handle every complete frame (the simple
    /// path, for boards where a command may delay a sample).
    // Not inlined: its temporaries (a whole controller being built) would otherwise share
    // the caller's frame, which on a 16 kB Cortex-M0 does not leave room for the rest.
    #[inline(never)]
    pub fn receive<S: SettingsStore>(&mut self, bytes: &[u8], store: &mut S) {
        for &b in bytes {
            if let Some(r) = self.rx.push(b) {
                let p = plan(&self.settings, &self.hw, &self.info, r);
                self.carry_out(p, store);
            }
        }
    }

    /// Carry out a [`plan`]: answer, or install + store + answer.
    pub fn carry_out<S: SettingsStore>(&mut self, plan: Plan, store: &mut S) {
        match plan {
            Plan::Answer { to_seq, outcome } => self.reply(to_seq, outcome),
            Plan::Install { to_seq, prepared } => {
                let restarted = self.install(prepared);
                let stored = store::save(store, &prepared.settings);
                self.reply(
                    to_seq,
                    Outcome::Applied {
                        settings: prepared.settings,
                        restarted,
                        stored,
                    },
                );
            }
            Plan::Ignore => self.rx_errors = self.rx_errors.saturating_add(1),
        }
    }

    /// Swap in validated settings. The method restarts when the sampling changed
    /// ([`BoardSettings::needs_restart`]); otherwise it keeps its state. Returns whether it
    /// restarted.
    pub fn install(&mut self, prepared: Prepared) -> bool {
        let restart = self.settings.needs_restart(&prepared.settings)
            || !self.method.retune(&prepared.method);
        if restart {
            self.method = prepared.method;
        }
        let every = prepared.settings.board.telemetry_every_samples;
        if every != self.settings.board.telemetry_every_samples {
            self.countdown = every;
        }
        self.settings = prepared.settings;
        restart
    }

    /// Queue the answer to the command `to_seq`.
    pub fn reply(&mut self, to_seq: u32, outcome: Outcome) {
        self.send(Message::Reply(Reply { to_seq, outcome }));
    }

    /// Move queued bytes for the link into `out`; returns how many.
    pub fn poll_output(&mut self, out: &mut [u8]) -> usize {
        self.tx.pop_into(out)
    }

    /// Bytes waiting for the link.
    pub fn output_pending(&self) -> usize {
        self.tx.len()
    }

    /// The settings in force.
    pub fn settings(&self) -> &BoardSettings {
        &self.settings
    }

    /// The hardware description.
    pub fn hardware(&self) -> &Hardware {
        &self.hw
    }

    /// Who the board is.
    pub fn info(&self) -> &BoardInfo {
        &self.info
    }

    /// The running method.
    pub fn method(&self) -> &Method {
        &self.method
    }

    /// Samples taken since start (wrapping).
    pub fn sample_index(&self) -> u32 {
        self.sample_index
    }

    /// Received blocks that were not frames (damaged; the first partial one included).
    pub fn rx_errors(&self) -> u32 {
        self.rx_errors
    }

    /// Frames numbered so far (the next frame's sequence number).
    pub fn frames_numbered(&self) -> u32 {
        self.seq
    }

    /// Frames dropped because the output buffer was full.
    pub fn dropped_frames(&self) -> u32 {
        self.dropped_frames
    }
}
