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
use crate::method::{Controller, Method, MethodConfig};
use crate::prepare::{Prepared, prepare, validate};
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
    /// Settings installed so far (a [`PeriodWork`] from before an install is stale).
    generation: u32,
    /// Accepted settings restart the method, which is being built ([`Board::accept`]):
    /// meanwhile the coil current is held at zero.
    paused: bool,
    rx: FrameDecoder,
    tx: TxQueue<TX>,
}

/// A period's end taken away from the board to be processed outside the sample step
/// ([`Board::period_work`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeriodWork {
    /// The copy of the method: run [`Controller::idle`] on it, then step it with the samples
    /// the board takes meanwhile.
    pub method: Method,
    periods: u32,
    generation: u32,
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
    /// Accept validated settings ([`plan_deferred`]): answer `Applied` at once, build or
    /// retune the method afterwards ([`Board::accept`]).
    Accept {
        /// Sequence number of the command.
        to_seq: u32,
        /// The settings.
        settings: BoardSettings,
        /// Their method's coefficients.
        config: MethodConfig,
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
    decide(current, hw, info, received, false)
}

/// [`plan`] for a board that answers first and builds the method afterwards (the firmware:
/// building the method's state takes ≈ 0.8 s on the RP2040, checking the settings ≈ 1 ms): a
/// valid change is [`Plan::Accept`], with the coefficients only.
pub fn plan_deferred(
    current: &BoardSettings,
    hw: &Hardware,
    info: &BoardInfo,
    received: Result<Frame, DecodeError>,
) -> Plan {
    decide(current, hw, info, received, true)
}

fn decide(
    current: &BoardSettings,
    hw: &Hardware,
    info: &BoardInfo,
    received: Result<Frame, DecodeError>,
    deferred: bool,
) -> Plan {
    let install = |to_seq: u32, settings: BoardSettings| {
        if deferred {
            match validate(&settings, hw) {
                Ok(config) => Plan::Accept {
                    to_seq,
                    settings,
                    config,
                },
                Err(r) => Plan::Answer {
                    to_seq,
                    outcome: Outcome::Refused(r),
                },
            }
        } else {
            match prepare(&settings, hw) {
                Ok(prepared) => Plan::Install { to_seq, prepared },
                Err(r) => Plan::Answer {
                    to_seq,
                    outcome: Outcome::Refused(r),
                },
            }
        }
    };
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
                Ok(next) => install(to_seq, next),
                Err(r) => refuse(r),
            }
        }
        Command::RestoreDefaults => install(to_seq, default_settings()),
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
            generation: 0,
            paused: false,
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

    /// The detector level the method is given for an ADC code (`None`: a failed conversion,
    /// NaN), exactly as [`Self::sample`] gives it.
    #[inline]
    pub fn detector_volts(&self, adc_code: Option<u16>) -> f32 {
        match adc_code {
            Some(c) => self.hw.adc.volts(c),
            None => f32::NAN,
        }
    }

    /// One sample: the ADC code just converted (`None` if the conversion failed) → the DAC
    /// code to write now. Queues a telemetry frame every `telemetry_every_samples` samples.
    #[inline]
    pub fn sample(&mut self, adc_code: Option<u16>) -> u16 {
        let v = self.detector_volts(adc_code);
        if adc_code.is_none() {
            self.hardware_errors = self.hardware_errors.saturating_add(1);
        }
        let command_a = if self.paused {
            0.0
        } else {
            self.method.step(v)
        };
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

    /// A period's end to process away from the sample step (a firmware's main loop, with the
    /// sample interrupt still running), or `None` if none waits (or the method is paused for a
    /// restart): a copy of the method to run
    /// [`Controller::idle`] on, then to step with the same detector levels the board's
    /// [`Self::sample`] is given meanwhile ([`Self::detector_volts`] of the same codes), and to
    /// hand back to [`Self::finish_period_work`].
    ///
    /// Sound because a period's update takes effect only from the period after next (see
    /// `SpinRotator::finish_period`): the copy, processed early and stepped alongside, is the
    /// state the board would have had with [`Self::idle`] called at the moment of the copy.
    pub fn period_work(&self) -> Option<PeriodWork> {
        if self.paused || !self.method.period_pending() {
            return None;
        }
        Some(PeriodWork {
            method: self.method,
            periods: self.method.status().periods,
            generation: self.generation,
        })
    }

    /// Put a processed [`PeriodWork`] in place of the running method, if it is still the
    /// same run: no settings installed since the copy, and no period's end processed by the
    /// sample step itself (which happens when the work came too late). The caller must have
    /// stepped the copy with every sample taken since the copy. Returns whether it was used.
    pub fn finish_period_work(&mut self, work: PeriodWork) -> bool {
        if work.generation != self.generation
            || self.method.status().periods != work.periods
            || !self.method.period_pending()
            || work.method.period_pending()
        {
            return false;
        }
        self.method = work.method;
        true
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
            Plan::Accept {
                to_seq,
                settings,
                config,
            } => {
                let prepared = Prepared {
                    settings,
                    method: Method::from_config(&config),
                };
                self.carry_out(Plan::Install { to_seq, prepared }, store);
            }
            Plan::Ignore => self.rx_errors = self.rx_errors.saturating_add(1),
        }
    }

    /// Take validated settings ([`Plan::Accept`]) for the link and the telemetry at once,
    /// before the method has them: the caller then builds the method
    /// ([`Method::from_config`], if this returns true: a restart) or retunes a copy of it
    /// ([`Self::method_copy`], [`Method::retune_config`], stepped with the samples taken
    /// meanwhile), and swaps it in with [`Self::finish_rebuild`]. Returns whether the
    /// method restarts.
    pub fn accept(&mut self, settings: BoardSettings) -> bool {
        let restart =
            self.settings.needs_restart(&settings) || settings.board.method != self.method.kind();
        let every = settings.board.telemetry_every_samples;
        if every != self.settings.board.telemetry_every_samples {
            self.countdown = every;
        }
        self.settings = settings;
        self.generation = self.generation.wrapping_add(1);
        // A restart: the running method's results no longer count; until the new one is in
        // place the coil current is held at zero (mid-scale) and the method is not stepped.
        self.paused |= restart;
        restart
    }

    /// A copy of the running method and the settings' generation (for [`Self::accept`]).
    pub fn method_copy(&self) -> (Method, u32) {
        (self.method, self.generation)
    }

    /// Put a rebuilt or retuned method in place, if no other settings were accepted since
    /// its copy (generation `generation`), and end a restart's pause. Returns whether it was
    /// used.
    pub fn finish_rebuild(&mut self, method: Method, generation: u32) -> bool {
        if generation != self.generation {
            return false;
        }
        self.method = method;
        self.paused = false;
        true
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
        self.generation = self.generation.wrapping_add(1);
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
