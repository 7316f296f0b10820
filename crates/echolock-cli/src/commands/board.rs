//! `echolock board`: the virtual board, and commands to a board (virtual or real).
//!
//! The virtual board runs the firmware's application logic (`echolock_board::Board`, the
//! same code the RP2040 runs) against the instrument simulator through the raw ADC/DAC codes,
//! in real time (or `--speed` times faster), and speaks the wire protocol on a
//! pseudo-terminal whose path it prints first: `pty: /dev/pts/N`.

use crate::config_args::ConfigArgs;
use crate::error::CliError;
use crate::link::{DEFAULT_BAUD, fresh_seq, open, outcome_json, request, settings_json};
use clap::{Args, Subcommand};
use echolock_board::wire::{Outcome, Telemetry};
use echolock_board::{Board, BoardOptions, BoardSettings, Hardware, MemoryStore, SettingsStore};
use echolock_core::settings::SetError;
use echolock_protocol::{Change, Command, MAX_CHANGES, Refusal};
use echolock_runs::controller::{converters, spin_rotator_settings};
use serialport::SerialPort;
use std::io::Write;
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// `echolock board …`
#[derive(Args, Debug)]
pub struct BoardArgs {
    #[command(subcommand)]
    command: BoardCommand,
}

#[derive(Subcommand, Debug)]
enum BoardCommand {
    /// Run a virtual board (the firmware's logic against the simulator) on a pseudo-terminal.
    Virtual(VirtualArgs),
    /// Change settings on a board: `KEY=VALUE …`, applied together or not at all.
    Set(SetArgs),
    /// Print a board's settings (JSON).
    Get(PortArgs),
    /// Restore a board's built-in defaults.
    Reset(PortArgs),
    /// The simulated instrument and a pseudo-terminal for an emulated board: runs COMMAND (an
    /// RP2040 emulator running the real firmware image, `firmware/emulate`) with its standard
    /// input and output as the link (one request line, one answer line; see below).
    Bridge(BridgeArgs),
}

/// Options of `echolock board bridge`.
///
/// The child (the emulator) writes one request per line on its standard output and, where
/// it asks for one, reads one answer line on its standard input:
///
/// | request | answer |
/// |---|---|
/// | `s CODE N`: hold DAC code `CODE` for `N` ≥ 0 sample intervals | the ADC code converted at the start of the next interval |
/// | `w HEX`: bytes from the board's USB serial port to the host | none (they go to the pseudo-terminal; dropped while nobody has it open) |
/// | `r`: bytes from the host | `HEX`, or `-` for none |
/// | `t`: the simulated truth | `P SAMPLES`: the true \|P\| and the intervals simulated |
///
/// Before the first request the bridge sends `ready ADC FS DAC_BITS DAC_FULL_SCALE_V
/// AMPS_PER_VOLT ADC_BITS ADC_FULL_SCALE_V`: the first ADC code, the sample rate (Hz) and the
/// simulated converters, which the child checks against the firmware's.
#[derive(Args, Debug)]
pub struct BridgeArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// The emulator and its arguments (after `--`).
    #[arg(
        value_name = "COMMAND",
        required = true,
        trailing_var_arg = true,
        allow_hyphen_values = true
    )]
    command: Vec<String>,
}

/// Options of `echolock board virtual`.
#[derive(Args, Debug)]
pub struct VirtualArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Run this many times faster than real time.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "X",
        default_value_t = 1.0
    )]
    speed: f64,
    /// Stop after this much board time (s); default: run until killed.
    #[arg(long, allow_negative_numbers = true, value_name = "T")]
    duration_s: Option<f64>,
    /// Keep the settings in this file (the board's flash); default: in memory.
    #[arg(long, value_name = "FILE")]
    flash: Option<PathBuf>,
}

/// The port of a board.
#[derive(Args, Debug)]
pub struct PortArgs {
    /// Serial port of the board.
    #[arg(long, value_name = "PATH")]
    port: String,
    /// Baud rate.
    #[arg(long, value_name = "B", default_value_t = DEFAULT_BAUD)]
    baud: u32,
    /// Seconds to wait for the answer.
    #[arg(long, value_name = "S", default_value_t = 3.0)]
    timeout_s: f64,
}

/// Options of `echolock board set`.
#[derive(Args, Debug)]
pub struct SetArgs {
    #[command(flatten)]
    port: PortArgs,
    /// `KEY=VALUE` pairs (up to 8), e.g. `centre_offset_rel=0.1 lock_tolerance=0.03`.
    #[arg(value_name = "KEY=VALUE", required = true)]
    changes: Vec<String>,
}

/// Run `echolock board …`.
pub fn run(a: BoardArgs) -> Result<(), CliError> {
    match a.command {
        BoardCommand::Virtual(v) => run_virtual(v),
        BoardCommand::Set(s) => run_set(s),
        BoardCommand::Get(p) => {
            let answer = ask(&p, Command::GetSettings)?;
            match answer {
                Outcome::Settings(s) => {
                    say!("{}", settings_json(&s));
                    Ok(())
                }
                other => Err(CliError::failure(format!(
                    "unexpected answer: {}",
                    outcome_json(&other)
                ))),
            }
        }
        BoardCommand::Reset(p) => report(ask(&p, Command::RestoreDefaults)?),
        BoardCommand::Bridge(b) => run_bridge(b),
    }
}

fn ask(p: &PortArgs, command: Command) -> Result<Outcome, CliError> {
    if !(p.timeout_s.is_finite() && p.timeout_s > 0.0) {
        return Err(CliError::input(format!(
            "--timeout-s = {}: must be > 0 (s)",
            p.timeout_s
        )));
    }
    let mut port = open(&p.port, p.baud)?;
    let reply = request(
        port.as_mut(),
        fresh_seq(),
        command,
        Duration::from_secs_f64(p.timeout_s),
    )?;
    Ok(reply.outcome)
}

/// The board's refusal in words: its reason and limit, and that nothing was changed.
pub fn refusal_message(r: &Refusal) -> String {
    let limit = r.limit.map(|l| format!(" (limit {l})")).unwrap_or_default();
    format!(
        "the board refused it: {}{limit}; nothing was changed",
        r.reason
    )
}

/// Print the board's answer; a refusal is bad input (exit 2) with the board's reason.
fn report(outcome: Outcome) -> Result<(), CliError> {
    match outcome {
        Outcome::Refused(r) => Err(CliError::input(refusal_message(&r))),
        other => {
            say!("{}", outcome_json(&other));
            Ok(())
        }
    }
}

/// Parse `KEY=VALUE` into a change, checked against the board's keys and their types, with
/// an error that names the key and what it takes (the board checks the ranges).
pub fn parse_change(text: &str) -> Result<Change, CliError> {
    let Some((key, value)) = text.split_once('=') else {
        return Err(CliError::input(format!(
            "`{text}`: expected KEY=VALUE (keys: {})",
            key_list()
        )));
    };
    parse_setting(key.trim(), value.trim())
}

/// A change `key` = `value` (text in the configuration file's notation), checked against
/// the board's keys and their types, with an error that names the key and what it takes
/// (the board checks the ranges).
pub fn parse_setting(key: &str, value: &str) -> Result<Change, CliError> {
    let mut probe = BoardSettings::default();
    probe.set_text(key, value).map_err(|e| match e {
        SetError::UnknownKey => CliError::input(format!(
            "unknown setting `{key}`; the board's settings are: {}",
            key_list()
        )),
        SetError::BadValue(what) => {
            let unit = echolock_board::settings::key(key)
                .map(|k| k.unit)
                .filter(|u| !u.is_empty())
                .map(|u| format!(" ({u})"))
                .unwrap_or_default();
            CliError::input(format!("`{key}` = {value}: must be {what}{unit}"))
        }
    })?;
    // The value goes out in its shortest text form (what the board reads back to the same
    // value), which always fits a change.
    let mut text = String::new();
    let _ = probe.write_text(key, &mut text);
    let index = echolock_board::settings::key_index(key)
        .ok_or_else(|| CliError::failure(format!("`{key}`: not in the key table")))?;
    Change::new(index, &text).ok_or_else(|| {
        CliError::input(format!(
            "`{key}` = {value}: the value is longer than the {} characters a command carries",
            echolock_protocol::VALUE_CAPACITY
        ))
    })
}

fn key_list() -> String {
    echolock_board::keys()
        .map(|k| k.name)
        .collect::<Vec<_>>()
        .join(", ")
}

fn run_set(a: SetArgs) -> Result<(), CliError> {
    let changes = one_command(a.changes.iter().map(|c| parse_change(c)))?;
    report(ask(&a.port, Command::Set(changes))?)
}

/// Changes for one `Set` command (applied together or not at all): at most
/// [`MAX_CHANGES`], each setting once; the first bad one is the error.
pub fn one_command(
    changes: impl ExactSizeIterator<Item = Result<Change, CliError>>,
) -> Result<heapless::Vec<Change, MAX_CHANGES>, CliError> {
    if changes.len() > MAX_CHANGES {
        return Err(CliError::input(format!(
            "{} settings given: at most {MAX_CHANGES} per command",
            changes.len()
        )));
    }
    let mut out = heapless::Vec::<Change, MAX_CHANGES>::new();
    for c in changes {
        let change = c?;
        if out.iter().any(|d| d.key == change.key) {
            let name = echolock_board::keys()
                .nth(change.key as usize)
                .map(|k| k.name)
                .unwrap_or("?");
            return Err(CliError::input(format!(
                "`{name}` is given twice: give each setting once"
            )));
        }
        let _ = out.push(change);
    }
    Ok(out)
}

/// The settings journal in a file, as the firmware keeps it in its flash sector (with
/// flash's rules: programming only clears bits; erasing sets them all).
struct FileStore {
    path: PathBuf,
}

impl FileStore {
    fn contents(&self) -> Result<Vec<u8>, std::io::Error> {
        let mut bytes = match std::fs::read(&self.path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(e),
        };
        bytes.resize(echolock_board::store::JOURNAL_BYTES, 0xFF);
        Ok(bytes)
    }

    fn replace(&self, bytes: &[u8]) -> Result<(), std::io::Error> {
        // Write then rename: a crash leaves the old contents or the new ones, never half.
        let tmp = self.path.with_extension("tmp");
        std::fs::write(&tmp, bytes)?;
        std::fs::rename(&tmp, &self.path)
    }
}

impl SettingsStore for FileStore {
    type Error = std::io::Error;

    fn capacity(&self) -> usize {
        echolock_board::store::JOURNAL_BYTES
    }

    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), std::io::Error> {
        let bytes = self.contents()?;
        for (i, b) in buf.iter_mut().enumerate() {
            *b = bytes.get(offset + i).copied().unwrap_or(0xFF);
        }
        Ok(())
    }

    fn program(&mut self, offset: usize, record: &[u8]) -> Result<(), std::io::Error> {
        let mut bytes = self.contents()?;
        if offset + record.len() > bytes.len() {
            return Err(std::io::Error::other("program past the end of the journal"));
        }
        for (i, &b) in record.iter().enumerate() {
            bytes[offset + i] &= b;
        }
        self.replace(&bytes)
    }

    fn erase(&mut self) -> Result<(), std::io::Error> {
        self.replace(&vec![0xFF; echolock_board::store::JOURNAL_BYTES])
    }
}

/// A `--flash` file must be readable and writable (or creatable) before the board starts:
/// a board that cannot keep its settings must not run on defaults as if it could.
fn check_flash(path: &std::path::Path) -> Result<(), CliError> {
    let refuse = |why: String| {
        CliError::input(format!(
            "--flash {}: {why}; give a file the board can read and write",
            path.display()
        ))
    };
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => return Err(refuse("is a folder".into())),
        Ok(m) if !m.is_file() => return Err(refuse("is not a regular file".into())),
        Ok(_) => {
            std::fs::OpenOptions::new()
                .read(true)
                .append(true)
                .open(path)
                .map_err(|e| refuse(format!("cannot be read and written ({e})")))?;
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(refuse(format!("cannot be read ({e})"))),
    }
    // The record is written beside it and renamed into place: that must work too.
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, b"")
        .and_then(|_| std::fs::remove_file(&tmp))
        .map_err(|e| refuse(format!("its folder cannot be written ({e})")))
}

enum Store {
    Memory(Box<MemoryStore>),
    File(FileStore),
}

impl SettingsStore for Store {
    type Error = String;

    fn capacity(&self) -> usize {
        match self {
            Store::Memory(m) => m.capacity(),
            Store::File(f) => f.capacity(),
        }
    }

    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), String> {
        match self {
            Store::Memory(m) => m.read(offset, buf).map_err(|e| format!("{e:?}")),
            Store::File(f) => f.read(offset, buf).map_err(|e| e.to_string()),
        }
    }

    fn program(&mut self, offset: usize, record: &[u8]) -> Result<(), String> {
        match self {
            Store::Memory(m) => m.program(offset, record).map_err(|e| format!("{e:?}")),
            Store::File(f) => f.program(offset, record).map_err(|e| e.to_string()),
        }
    }

    fn erase(&mut self) -> Result<(), String> {
        match self {
            Store::Memory(m) => m.erase().map_err(|e| format!("{e:?}")),
            Store::File(f) => f.erase().map_err(|e| e.to_string()),
        }
    }
}

/// A board (the firmware's logic) with the defaults the configuration gives it, for the
/// virtual hardware of the configuration.
fn start_board<S: SettingsStore>(
    config: &echolock_runs::Config,
    store: &mut S,
) -> Result<Board, CliError> {
    let key = |prefix: &str, e: echolock_core::SettingError| {
        CliError::input(format!(
            "`[{prefix}] {}` = {}: {}",
            e.setting, e.value, e.allowed
        ))
    };
    let (dac, adc) = converters(config).map_err(|e| key("coil_driver", e))?;
    let (controller, instrument, _) =
        spin_rotator_settings(config, None).map_err(|e| key("controller", e))?;
    let hw = Hardware {
        dac,
        adc,
        name: "virtual",
        max_sample_rate_hz: 100_000.0,
        output_delay_samples: 0,
    };
    let defaults = BoardSettings {
        board: BoardOptions::default(),
        controller,
        instrument,
    };
    Board::start(hw, store, &defaults).map_err(|r| {
        CliError::input(format!(
            "the configuration gives the board settings it refuses: {}",
            r.reason
        ))
    })
}

/// A virtual board run in this process, as fast as it goes, for `duration_s` of board
/// time: the firmware's logic against the simulator through the raw codes, its output
/// bytes decoded as a host would. Returns every telemetry frame, in order; a lost or
/// damaged frame is an error (nothing is in between to lose it).
pub fn run_in_process(
    config: &echolock_runs::Config,
    duration_s: f64,
) -> Result<Vec<Telemetry>, CliError> {
    use echolock_board::wire::{FrameDecoder, Message};
    let mut config = config.clone();
    config.validate()?;
    let mut store: MemoryStore = MemoryStore::default();
    let mut board = start_board(&config, &mut store)?;
    let fs_hz = board.settings().instrument.sample_rate_hz as f64;
    config.run.sample_rate_hz = fs_hz;
    let mut inst = config.new_instrument()?;
    let mut code_in = inst.adc_code(inst.probe().detector_a);
    let mut decoder = FrameDecoder::synchronised();
    let mut chunk = [0u8; 4096];
    let mut out = Vec::new();
    let mut last_seq: Option<u32> = None;
    let total = (duration_s * fs_hz).round() as u64;
    for k in 0..total {
        let code_out = board.sample(Some(code_in));
        code_in = inst.step_raw(code_out);
        if k % 64 == 63 || k + 1 == total {
            loop {
                let n = board.poll_output(&mut chunk);
                if n == 0 {
                    break;
                }
                for &b in &chunk[..n] {
                    match decoder.push(b) {
                        None => {}
                        Some(Ok(frame)) => {
                            if let Some(prev) = last_seq
                                && frame.seq != prev.wrapping_add(1)
                            {
                                return Err(CliError::failure(format!(
                                    "virtual board: frame {} follows frame {prev}",
                                    frame.seq
                                )));
                            }
                            last_seq = Some(frame.seq);
                            if let Message::Telemetry(t) = frame.message {
                                out.push(t);
                            }
                        }
                        Some(Err(e)) => {
                            return Err(CliError::failure(format!(
                                "virtual board: undecodable frame: {e:?}"
                            )));
                        }
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Move the board's output (telemetry and replies) to `pending`, the bytes for the host;
/// discarded while nobody listens (a reader that comes later starts with a clean, gap-free
/// stream). A reader slower than the telemetry: hold at most 1 MB here, and leave the rest
/// in the board's queue, which then drops whole telemetry frames (counted) but keeps room
/// for replies — dropping bytes here could lose the answer to a command.
fn drain_output(board: &mut Board, pending: &mut Vec<u8>, listener: bool, chunk: &mut [u8]) {
    while !listener || pending.len() < 1 << 20 {
        let n = board.poll_output(chunk);
        if n == 0 {
            break;
        }
        if listener {
            pending.extend_from_slice(&chunk[..n]);
        }
    }
    if !listener {
        pending.clear();
    }
}

/// Largest `--speed`.
const MAX_SPEED: f64 = 10_000.0;

fn run_virtual(a: VirtualArgs) -> Result<(), CliError> {
    if !(a.speed.is_finite() && a.speed > 0.0 && a.speed <= MAX_SPEED) {
        return Err(CliError::input(format!(
            "--speed = {}: must be in (0, {MAX_SPEED}] (× real time)",
            a.speed
        )));
    }
    if let Some(t) = a.duration_s
        && !(t.is_finite() && t > 0.0)
    {
        return Err(CliError::input(format!(
            "--duration-s = {t}: must be > 0 (s)"
        )));
    }
    let mut config = a.config.load()?;
    config.validate()?;
    let mut store = match &a.flash {
        Some(p) => {
            check_flash(p)?;
            Store::File(FileStore { path: p.clone() })
        }
        None => Store::Memory(Box::default()),
    };
    let mut board = start_board(&config, &mut store)?;
    let mut fs_hz = board.settings().instrument.sample_rate_hz as f64;
    config.run.sample_rate_hz = fs_hz;
    let mut inst = config.new_instrument()?;

    let (master, slave) = serialport::TTYPort::pair()
        .map_err(|e| CliError::failure(format!("cannot open a pseudo-terminal: {e}")))?;
    let name = slave
        .name()
        .ok_or_else(|| CliError::failure("the pseudo-terminal has no name"))?;
    // Close our end of the slave: a reader opens it by name, and while nobody has it open
    // the master reads EIO, which tells the board that nobody listens.
    drop(slave);
    let fd = master.as_raw_fd();
    nix::fcntl::fcntl(
        fd,
        nix::fcntl::FcntlArg::F_SETFL(nix::fcntl::OFlag::O_NONBLOCK),
    )
    .map_err(|e| CliError::failure(format!("pseudo-terminal: {e}")))?;
    nix::fcntl::fcntl(
        fd,
        nix::fcntl::FcntlArg::F_SETFD(nix::fcntl::FdFlag::FD_CLOEXEC),
    )
    .map_err(|e| CliError::failure(format!("pseudo-terminal: {e}")))?;
    {
        let mut stdout = std::io::stdout().lock();
        writeln!(stdout, "pty: {name}")
            .and_then(|_| stdout.flush())
            .map_err(CliError::failure)?;
    }
    eprintln!(
        "virtual board: {} at {} Hz, {}× real time{}; stop with Ctrl-C",
        board.info().firmware,
        fs_hz,
        a.speed,
        a.duration_s
            .map(|t| format!(", for {t} s"))
            .unwrap_or_default()
    );

    let total: Option<u64> = a.duration_s.map(|t| (t * fs_hz).round() as u64);
    let mut code_in = inst.adc_code(inst.probe().detector_a);
    let mut done: u64 = 0;
    let mut clock = Instant::now();
    let mut done_at_clock: u64 = 0;
    let mut pending: Vec<u8> = Vec::with_capacity(1 << 16);
    let mut chunk = [0u8; 4096];
    let mut rx = [0u8; 1024];
    // Until the first read says otherwise, nobody listens.
    let mut listener = false;
    let mut sent_frames_bytes = 0u64;
    let mut finished_at: Option<Instant> = None;
    loop {
        // Samples due by now.
        let due = done_at_clock + (clock.elapsed().as_secs_f64() * fs_hz * a.speed) as u64;
        let due = total.map_or(due, |t| due.min(t));
        // At most 50 ms of board time per round, so that the link is served in between.
        let batch_end = due.min(done + (0.05 * fs_hz * a.speed).max(1.0) as u64);
        while done < batch_end {
            let code_out = board.sample(Some(code_in));
            code_in = inst.step_raw(code_out);
            done += 1;
            // A batch that catches up after a stall can run hundreds of samples: take the
            // board's frames out every 64 (3 kB of telemetry every sample), before its
            // 8 kB queue fills and drops them.
            if done % 64 == 0 {
                drain_output(&mut board, &mut pending, listener, &mut chunk);
            }
        }

        // Commands from the host.
        match nix::unistd::read(fd, &mut rx) {
            Ok(n) if n > 0 => {
                listener = true;
                let before = board.settings().instrument.sample_rate_hz;
                board.receive(&rx[..n], &mut store);
                if board.settings().instrument.sample_rate_hz != before {
                    // The simulated instrument is rebuilt at the new rate (it restarts).
                    fs_hz = board.settings().instrument.sample_rate_hz as f64;
                    config.run.sample_rate_hz = fs_hz;
                    inst = config.new_instrument()?;
                    code_in = inst.adc_code(inst.probe().detector_a);
                    clock = Instant::now();
                    done_at_clock = done;
                }
            }
            Ok(_) | Err(nix::errno::Errno::EAGAIN) => listener = true,
            // EIO: the slave is not open; nobody listens.
            Err(_) => listener = false,
        }

        drain_output(&mut board, &mut pending, listener, &mut chunk);
        let mut sent = 0;
        while sent < pending.len() {
            match nix::unistd::write(fd, &pending[sent..]) {
                Ok(n) if n > 0 => sent += n,
                _ => break,
            }
        }
        sent_frames_bytes += sent as u64;
        pending.drain(..sent);

        if let Some(t) = total
            && done >= t
        {
            // Let the last frames go out, then linger: closing the master hangs the
            // pseudo-terminal up and discards whatever its reader has not read yet.
            let f = *finished_at.get_or_insert_with(Instant::now);
            let drained = pending.is_empty() && board.output_pending() == 0;
            if (drained && f.elapsed() > Duration::from_millis(500))
                || f.elapsed() > Duration::from_secs(3)
            {
                break;
            }
        }
        if done >= due {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    eprintln!(
        "virtual board: samples={} frames={} frames_dropped={} bytes_sent={} board_time_s={:.3}",
        done,
        board.frames_numbered(),
        board.dropped_frames(),
        sent_frames_bytes,
        done as f64 / fs_hz
    );
    Ok(())
}

/// A pseudo-terminal whose path is printed first (`pty: PATH`), non-blocking, reading EIO
/// while nobody has it open.
fn open_pty() -> Result<(serialport::TTYPort, std::os::fd::RawFd), CliError> {
    let (master, slave) = serialport::TTYPort::pair()
        .map_err(|e| CliError::failure(format!("cannot open a pseudo-terminal: {e}")))?;
    let name = slave
        .name()
        .ok_or_else(|| CliError::failure("the pseudo-terminal has no name"))?;
    drop(slave);
    let fd = master.as_raw_fd();
    nix::fcntl::fcntl(
        fd,
        nix::fcntl::FcntlArg::F_SETFL(nix::fcntl::OFlag::O_NONBLOCK),
    )
    .map_err(|e| CliError::failure(format!("pseudo-terminal: {e}")))?;
    nix::fcntl::fcntl(
        fd,
        nix::fcntl::FcntlArg::F_SETFD(nix::fcntl::FdFlag::FD_CLOEXEC),
    )
    .map_err(|e| CliError::failure(format!("pseudo-terminal: {e}")))?;
    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "pty: {name}")
        .and_then(|_| stdout.flush())
        .map_err(CliError::failure)?;
    Ok((master, fd))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Option<Vec<u8>> {
    if text.len() % 2 != 0 {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(text.get(i..i + 2)?, 16).ok())
        .collect()
}

/// Most sample intervals one `s` request may ask for (an hour at 1 kHz).
const MAX_BRIDGE_STEP: u64 = 3_600_000;

fn run_bridge(a: BridgeArgs) -> Result<(), CliError> {
    use std::io::BufRead;
    let config = a.config.load()?;
    config.validate()?;
    let fs_hz = config.run.sample_rate_hz;
    let mut inst = config.new_instrument()?;
    let (_master, fd) = open_pty()?;
    let (program, args) = a
        .command
        .split_first()
        .ok_or_else(|| CliError::input("board bridge: no COMMAND given after `--`"))?;
    let mut child = std::process::Command::new(program)
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| CliError::failure(format!("board bridge: cannot start `{program}`: {e}")))?;
    let (Some(child_in), Some(child_out)) = (child.stdin.take(), child.stdout.take()) else {
        return Err(CliError::failure("board bridge: the child has no pipes"));
    };
    let mut to_child = std::io::BufWriter::new(child_in);
    let from_child = std::io::BufReader::new(child_out);
    let d = &config.coil_driver;
    let de = &config.detector;
    let mut code_in = inst.adc_code(inst.probe().detector_a);
    let mut intervals: u64 = 0;
    writeln!(
        to_child,
        "ready {code_in} {fs_hz} {} {} {} {} {}",
        d.dac_bits, d.dac_full_scale_v, d.amps_per_volt, de.adc_bits, de.adc_full_scale_v
    )
    .and_then(|_| to_child.flush())
    .map_err(|e| CliError::failure(format!("board bridge: the child's input: {e}")))?;
    let mut rx = [0u8; 1024];
    let mut listener = false;
    let mut protocol_error = None;
    for line in from_child.lines() {
        let Ok(line) = line else { break };
        let mut words = line.split_whitespace();
        let answer = match (words.next(), words.next(), words.next()) {
            (Some("s"), Some(code), Some(n)) => match (code.parse::<u16>(), n.parse::<u64>()) {
                (Ok(code), Ok(n)) if n <= MAX_BRIDGE_STEP => {
                    for _ in 0..n {
                        code_in = inst.step_raw(code);
                    }
                    intervals += n;
                    Some(code_in.to_string())
                }
                _ => {
                    protocol_error = Some(line.clone());
                    break;
                }
            },
            (Some("w"), Some(h), None) => {
                let Some(bytes) = unhex(h) else {
                    protocol_error = Some(line.clone());
                    break;
                };
                if listener {
                    let mut sent = 0;
                    while sent < bytes.len() {
                        match nix::unistd::write(fd, &bytes[sent..]) {
                            Ok(n) if n > 0 => sent += n,
                            Err(nix::errno::Errno::EAGAIN) => {
                                std::thread::sleep(Duration::from_millis(1))
                            }
                            _ => break,
                        }
                    }
                }
                None
            }
            (Some("r"), None, None) => match nix::unistd::read(fd, &mut rx) {
                Ok(n) if n > 0 => {
                    listener = true;
                    Some(hex(&rx[..n]))
                }
                Ok(_) | Err(nix::errno::Errno::EAGAIN) => {
                    listener = true;
                    Some("-".to_string())
                }
                Err(_) => {
                    listener = false;
                    Some("-".to_string())
                }
            },
            (Some("t"), None, None) => {
                Some(format!("{} {intervals}", inst.true_polarisation().norm()))
            }
            _ => {
                protocol_error = Some(line.clone());
                break;
            }
        };
        if let Some(text) = answer
            && writeln!(to_child, "{text}")
                .and_then(|_| to_child.flush())
                .is_err()
        {
            break;
        }
    }
    drop(to_child);
    let status = child
        .wait()
        .map_err(|e| CliError::failure(format!("board bridge: waiting for the child: {e}")))?;
    if let Some(l) = protocol_error {
        let _ = child.kill();
        return Err(CliError::failure(format!(
            "board bridge: request not understood: {l:?} (see `echolock board bridge --help`)"
        )));
    }
    eprintln!(
        "board bridge: {intervals} sample intervals simulated ({:.3} s)",
        intervals as f64 / fs_hz
    );
    if status.success() {
        Ok(())
    } else {
        Err(CliError::failure(format!(
            "board bridge: `{program}` {status}"
        )))
    }
}
