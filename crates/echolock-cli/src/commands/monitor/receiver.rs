//! The monitor's link thread: it owns the serial port, decodes every frame as it arrives
//! (with the logger's decoder, counts and JSON lines), keeps the shared state and the
//! recording, sends the web server's commands to the board and hands back the replies, and
//! reopens the port when the board went away.
//!
//! It runs on a thread of its own, so that however many browsers watch, the link is read
//! as fast as the board sends.

use super::state::{BoardPath, LinkState, SILENT_AFTER_S, Shared};
use crate::error::CliError;
use crate::link::{encode_command, frame_json, fresh_seq, open};
use echolock_board::wire::{FrameDecoder, Message, Outcome};
use echolock_protocol::{Command, MAX_WIRE_BYTES};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, TryRecvError};
use std::time::{Duration, Instant};

/// What the web server asks of the link thread; each carries where the answer goes.
#[derive(Debug)]
pub enum Request {
    /// A command to the board; the answer is the board's outcome or why there is none.
    Board(
        Box<Command>,
        tokio::sync::oneshot::Sender<Result<Outcome, String>>,
    ),
    /// Start recording (to the file given, or the monitor's recording file) or stop it; the
    /// answer is the file (`None` once stopped) or why it cannot be written.
    Record(
        bool,
        tokio::sync::oneshot::Sender<Result<Option<String>, String>>,
    ),
}

/// Where the board is: a port that stays (a real board, `--port`), or the pseudo-terminal
/// of the virtual board, which changes each time it is restarted (`None` while it starts).
#[derive(Clone, Debug)]
pub enum Source {
    /// A fixed port.
    Port(String),
    /// The virtual board's current pseudo-terminal.
    Virtual(BoardPath),
}

impl Source {
    fn path(&self) -> Option<String> {
        match self {
            Source::Port(p) => Some(p.clone()),
            Source::Virtual(p) => p.lock().unwrap_or_else(|e| e.into_inner()).clone(),
        }
    }
}

/// Options of the link thread.
#[derive(Clone, Debug)]
pub struct LinkOptions {
    /// Where the board is.
    pub source: Source,
    /// Baud rate.
    pub baud: u32,
    /// Record from the start to this file (created anew, as `echolock log` does).
    pub record: Option<PathBuf>,
    /// Give up (exit 1) when the board stays away this long (s).
    pub give_up_s: f64,
}

/// Flush the recording at least this often (a crash loses at most this much).
const FLUSH_EVERY: Duration = Duration::from_millis(500);
/// How long a command waits for the board's answer.
const ANSWER_WITHIN: Duration = Duration::from_secs(3);
/// How often a port that cannot be opened is tried again.
const RETRY_EVERY: Duration = Duration::from_millis(250);

/// The file being written.
struct Recorder {
    path: PathBuf,
    out: BufWriter<File>,
    last_flush: Instant,
}

impl Recorder {
    fn open(path: &PathBuf, append: bool) -> Result<Recorder, String> {
        let file = if append {
            OpenOptions::new().create(true).append(true).open(path)
        } else {
            File::create(path)
        }
        .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(Recorder {
            path: path.clone(),
            out: BufWriter::with_capacity(1 << 16, file),
            last_flush: Instant::now(),
        })
    }

    fn flush(&mut self) -> Result<(), String> {
        self.last_flush = Instant::now();
        self.out
            .flush()
            .map_err(|e| format!("{}: {e}", self.path.display()))
    }
}

/// A command sent, waiting for its answer.
struct Pending {
    seq: u32,
    deadline: Instant,
    answer: Answer,
}

enum Answer {
    /// The web server's.
    Web(tokio::sync::oneshot::Sender<Result<Outcome, String>>),
    /// The link thread's own question for the sampling rate.
    Internal,
}

/// The recording file used when the page starts one and `--record` gave none.
fn default_recording() -> PathBuf {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    PathBuf::from(format!("echolock-monitor-{t}.jsonl"))
}

/// The link thread's loop, until `stop` is set (returns `Ok`) or the link fails for good
/// (the board away longer than `give_up_s`, or the recording cannot be written: `Err`).
pub fn run(
    o: LinkOptions,
    shared: Arc<Shared>,
    requests: Receiver<Request>,
    stop: Arc<AtomicBool>,
) -> Result<(), CliError> {
    let mut recorder = match &o.record {
        Some(p) => Some(Recorder::open(p, false).map_err(CliError::failure)?),
        None => None,
    };
    {
        let mut s = shared.lock();
        s.recording.path = recorder.as_ref().map(|r| r.path.display().to_string());
    }
    let result = serve(&o, &shared, &requests, &stop, &mut recorder);
    // Whatever happened, every frame received is in the file.
    let flushed = match recorder.as_mut() {
        Some(r) => r.flush().map_err(CliError::failure),
        None => Ok(()),
    };
    result.and(flushed)
}

fn serve(
    o: &LinkOptions,
    shared: &Shared,
    requests: &Receiver<Request>,
    stop: &AtomicBool,
    recorder: &mut Option<Recorder>,
) -> Result<(), CliError> {
    let mut port: Option<Box<dyn serialport::SerialPort>> = None;
    let mut decoder = FrameDecoder::new();
    let mut pending: Vec<Pending> = Vec::new();
    let mut seq = fresh_seq();
    let mut buf = vec![0u8; 1 << 16];
    let mut line = Vec::with_capacity(512);
    let mut wire = [0u8; MAX_WIRE_BYTES];
    let mut away_since = Instant::now();
    let mut last_frame = Instant::now();
    let mut rate_window = (Instant::now(), 0u64);
    let mut next_try = Instant::now();
    let mut fetch_settings = false;
    let mut next_record_path = o.record.clone();
    while !stop.load(Ordering::SeqCst) {
        // Requests from the web server.
        loop {
            let r = match requests.try_recv() {
                Ok(r) => r,
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => return Ok(()),
            };
            match r {
                Request::Record(on, answer) => {
                    let result = if on {
                        match recorder {
                            Some(r) => Ok(Some(r.path.display().to_string())),
                            None => {
                                let path =
                                    next_record_path.clone().unwrap_or_else(default_recording);
                                // A recording started again goes on in the same file.
                                let append = o.record.as_ref() == Some(&path);
                                Recorder::open(&path, append).map(|r| {
                                    *recorder = Some(r);
                                    next_record_path = Some(path.clone());
                                    Some(path.display().to_string())
                                })
                            }
                        }
                    } else {
                        let flushed = recorder.take().map(|mut r| r.flush());
                        match flushed {
                            Some(Err(e)) => Err(e),
                            _ => Ok(None),
                        }
                    };
                    let mut s = shared.lock();
                    if result.is_ok() {
                        s.recording.path = recorder.as_ref().map(|r| r.path.display().to_string());
                        s.recording.lines = if on { s.recording.lines } else { 0 };
                        s.recording.error = None;
                    }
                    drop(s);
                    let _ = answer.send(result);
                }
                Request::Board(command, answer) => {
                    let Some(p) = port.as_mut() else {
                        let _ = answer.send(Err("the board is disconnected".into()));
                        continue;
                    };
                    seq = seq.wrapping_add(1);
                    let sent = encode_command(seq, *command, &mut wire)
                        .map_err(|e| e.to_string())
                        .and_then(|n| {
                            p.write_all(&wire[..n])
                                .and_then(|_| p.flush())
                                .map_err(|e| format!("writing to the board: {e}"))
                        });
                    match sent {
                        Ok(()) => pending.push(Pending {
                            seq,
                            deadline: Instant::now() + ANSWER_WITHIN,
                            answer: Answer::Web(answer),
                        }),
                        Err(e) => {
                            let _ = answer.send(Err(e));
                        }
                    }
                }
            }
        }

        // Commands the board did not answer in time.
        let now = Instant::now();
        pending.retain_mut(|p| {
            if p.deadline > now {
                return true;
            }
            if let Answer::Web(a) = std::mem::replace(&mut p.answer, Answer::Internal) {
                let _ = a.send(Err(format!(
                    "no answer from the board within {:.1} s",
                    ANSWER_WITHIN.as_secs_f64()
                )));
            }
            false
        });

        // The port: open it when it is closed.
        let Some(p) = port.as_mut() else {
            for q in pending.drain(..) {
                if let Answer::Web(a) = q.answer {
                    let _ = a.send(Err("the board is disconnected".into()));
                }
            }
            let waited = away_since.elapsed().as_secs_f64();
            if waited > o.give_up_s {
                let what = shared.lock().link_message.clone();
                return Err(CliError::failure(format!(
                    "the link to the board failed and it did not come back within {} s ({what})",
                    o.give_up_s
                )));
            }
            if Instant::now() < next_try {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
            next_try = Instant::now() + RETRY_EVERY;
            let Some(path) = o.source.path() else {
                shared.lock().link_message = "the virtual board is starting".into();
                continue;
            };
            match open(&path, o.baud) {
                Ok(mut opened) => {
                    let _ = opened.set_timeout(Duration::from_millis(20));
                    let _ = opened.clear(serialport::ClearBuffer::Input);
                    port = Some(opened);
                    decoder = FrameDecoder::new();
                    last_frame = Instant::now();
                    fetch_settings = true;
                    let mut s = shared.lock();
                    s.link = LinkState::Live;
                    s.link_message = format!("connected to {path}");
                    s.port = Some(path);
                    s.connections += 1;
                    s.stats.new_session();
                }
                Err(e) => {
                    shared.lock().link_message = e.to_string();
                }
            }
            continue;
        };

        // The sampling rate (for the board time `t_s`), after each connection or reset.
        if fetch_settings {
            fetch_settings = false;
            seq = seq.wrapping_add(1);
            if let Ok(n) = encode_command(seq, Command::GetSettings, &mut wire)
                && p.write_all(&wire[..n]).and_then(|_| p.flush()).is_ok()
            {
                pending.push(Pending {
                    seq,
                    deadline: Instant::now() + ANSWER_WITHIN,
                    answer: Answer::Internal,
                });
            }
        }

        let n = match p.read(&mut buf) {
            Ok(0) => Err("the board closed the link".to_string()),
            Ok(n) => Ok(n),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::TimedOut | std::io::ErrorKind::Interrupted
                ) =>
            {
                Ok(0)
            }
            Err(e) => Err(format!("the link failed: {e}")),
        };
        let n = match n {
            Ok(n) => n,
            Err(why) => {
                port = None;
                if let Some(rec) = recorder.as_mut() {
                    let _ = rec.flush();
                }
                away_since = Instant::now();
                next_try = Instant::now() + RETRY_EVERY;
                let mut s = shared.lock();
                s.link = LinkState::Disconnected;
                s.link_message = why;
                s.history.close();
                continue;
            }
        };

        let mut s = shared.lock();
        let now_s = s.now_s();
        for &b in &buf[..n] {
            let Some(r) = decoder.push(b) else { continue };
            s.stats.note(&r);
            let Ok(frame) = r else { continue };
            last_frame = Instant::now();
            if let Some(rec) = recorder.as_mut() {
                line.clear();
                serde_json::to_writer(&mut line, &frame_json(&frame, now_s))
                    .map_err(CliError::failure)?;
                line.push(b'\n');
                match rec.out.write_all(&line) {
                    Ok(()) => s.recording.lines += 1,
                    Err(e) => {
                        let why = format!("{}: {e}", rec.path.display());
                        eprintln!("echolock monitor: recording stopped: {why}");
                        s.recording.error = Some(why);
                        s.recording.path = None;
                        *recorder = None;
                    }
                }
            }
            match frame.message {
                Message::Telemetry(t) => {
                    s.history.push(now_s, &t);
                    s.last = Some(t);
                }
                Message::Hello(_) => {
                    let v = frame_json(&frame, now_s);
                    s.board = Some(v);
                    // A reset board may run at another rate.
                    fetch_settings = true;
                }
                Message::Reply(r) => {
                    if let Some(i) = pending.iter().position(|q| q.seq == r.to_seq) {
                        let q = pending.swap_remove(i);
                        match q.answer {
                            Answer::Web(a) => {
                                if let Outcome::Settings(b) | Outcome::Applied { settings: b, .. } =
                                    &r.outcome
                                {
                                    s.sample_rate_hz = Some(f64::from(b.instrument.sample_rate_hz));
                                }
                                let _ = a.send(Ok(r.outcome));
                            }
                            Answer::Internal => {
                                if let Outcome::Settings(b) = &r.outcome {
                                    s.sample_rate_hz = Some(f64::from(b.instrument.sample_rate_hz));
                                }
                            }
                        }
                    }
                }
                Message::Command(_) => {}
            }
        }
        s.history.tick(now_s);
        let dt = rate_window.0.elapsed().as_secs_f64();
        if dt >= 1.0 {
            s.frame_rate_hz = (s.stats.frames - rate_window.1) as f64 / dt;
            rate_window = (Instant::now(), s.stats.frames);
        }
        let silent = last_frame.elapsed().as_secs_f64() > SILENT_AFTER_S;
        s.link = if silent {
            LinkState::Silent
        } else {
            LinkState::Live
        };
        if silent {
            s.link_message = format!("no frame for {:.0} s", last_frame.elapsed().as_secs_f64());
        }
        if let Some(rec) = recorder.as_mut()
            && rec.last_flush.elapsed() >= FLUSH_EVERY
            && let Err(e) = rec.flush()
        {
            eprintln!("echolock monitor: recording stopped: {e}");
            s.recording.error = Some(e);
            s.recording.path = None;
            *recorder = None;
        }
    }
    Ok(())
}
