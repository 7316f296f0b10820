//! `echolock log`: record the board's frames to a file as they arrive.
//!
//! The file has one JSON object per line, one line per frame (`kind`, `seq`, `t_host_s` and
//! the frame's fields), in arrival order. It is flushed at least twice a second, so a crash
//! or `kill -9` loses at most the last half second and leaves every complete line readable.
//! Frames that fail their CRC are counted, never written; jumps in the board's sequence
//! numbers are counted as gaps.
//!
//! SIGINT (Ctrl-C) and SIGTERM stop it cleanly: every frame received is written and
//! flushed, the summary printed, exit code 0 (the handler only sets a flag, which the loop
//! reads between reads; a second signal ends the program at once). When the
//! link fails (the board reset, unplugged or stopped: the port hangs up or errs) the frames
//! are kept, the summary printed, and the exit code is 1.

use crate::error::CliError;
use crate::link::{DEFAULT_BAUD, LinkStats, frame_json, open};
use clap::Args;
use echolock_board::wire::{FrameDecoder, Message, Telemetry};
use serde_json::json;
use std::fs::File;
use std::io::{BufWriter, IsTerminal, Read, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A flag per stop signal, set by SIGINT and SIGTERM (a second one ends the program at
/// once, exit code 130/143, for a logger that does not stop). The monitor uses them too.
pub fn stop_requests() -> Result<[Arc<AtomicBool>; 2], CliError> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let flags = [
        Arc::new(AtomicBool::new(false)),
        Arc::new(AtomicBool::new(false)),
    ];
    for (sig, flag) in [SIGINT, SIGTERM].into_iter().zip(&flags) {
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, Arc::clone(flag))
            .and_then(|_| signal_hook::flag::register(sig, Arc::clone(flag)))
            .map_err(|e| CliError::failure(format!("cannot handle signal {sig}: {e}")))?;
    }
    Ok(flags)
}

/// Options of `echolock log`.
#[derive(Args, Debug)]
pub struct LogArgs {
    /// Serial port of the board (`/dev/ttyACM0`, or the `pty:` of `echolock board virtual`).
    #[arg(long, value_name = "PATH")]
    port: String,
    /// Baud rate (a UART needs it; USB and pseudo-terminals ignore it).
    #[arg(long, value_name = "B", default_value_t = DEFAULT_BAUD)]
    baud: u32,
    /// Stop after this long (s); default: until the board closes the link or Ctrl-C.
    #[arg(long, allow_negative_numbers = true, value_name = "T")]
    duration_s: Option<f64>,
    /// Output file (JSON lines, one frame per line).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Print the summary as JSON on standard output.
    #[arg(long)]
    json: bool,
}

/// Flush the file at least this often.
const FLUSH_EVERY: Duration = Duration::from_millis(500);
/// Redraw the status line this often.
const STATUS_EVERY: Duration = Duration::from_millis(250);

fn status_line(stats: &LinkStats, rate_hz: f64, last: Option<&Telemetry>) -> String {
    let mut s = format!("{:>7} frames {:>6.1}/s", stats.frames, rate_hz);
    if let Some(t) = last {
        let state = if t.holding {
            "holding"
        } else if t.locked {
            "locked"
        } else {
            "acquiring"
        };
        s.push_str(&format!(
            "  |P| {:.4}  δ {:+.4} rad  a {:.4} A  {state}",
            t.polarisation, t.phase_rad, t.amplitude_a
        ));
    }
    s.push_str(&format!(
        "  crc errors {}  gaps {}",
        stats.crc_errors, stats.gaps
    ));
    s
}

/// Run `echolock log`.
pub fn run(a: LogArgs) -> Result<(), CliError> {
    let limit = match a.duration_s {
        Some(t) if !(t.is_finite() && t > 0.0) => {
            return Err(CliError::input(format!(
                "--duration-s = {t}: must be > 0 (s)"
            )));
        }
        Some(t) => Some(Duration::from_secs_f64(t)),
        None => None,
    };
    let stop = stop_requests()?;
    let mut port = open(&a.port, a.baud)?;
    // Whatever waited in the port's buffer is from before this run.
    let _ = port.clear(serialport::ClearBuffer::Input);
    let file = File::create(&a.out).map_err(|e| CliError::io(&a.out, e))?;
    let mut out = BufWriter::with_capacity(1 << 16, file);

    let live = std::io::stderr().is_terminal();
    let started = Instant::now();
    let mut stats = LinkStats::default();
    let mut decoder = FrameDecoder::new();
    let mut last_telemetry: Option<Telemetry> = None;
    let mut last_flush = Instant::now();
    let mut last_status = Instant::now();
    let mut window = (Instant::now(), 0u64);
    let mut rate_hz = 0.0;
    let mut buf = [0u8; 4096];
    let mut bytes = 0u64;
    let mut line = Vec::with_capacity(512);
    let mut link_error: Option<String> = None;
    let ended_by = loop {
        if stop[0].load(Ordering::SeqCst) {
            break "SIGINT";
        }
        if stop[1].load(Ordering::SeqCst) {
            break "SIGTERM";
        }
        if let Some(l) = limit
            && started.elapsed() >= l
        {
            break "duration";
        }
        let n = match port.read(&mut buf) {
            Ok(0) => break "end of stream",
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => 0,
            // A pseudo-terminal whose other end closed, or a board unplugged.
            // (A signal interrupts the read: that is a stop, not a broken link.)
            Err(_) if stop.iter().any(|f| f.load(Ordering::SeqCst)) => 0,
            Err(e) => {
                link_error = Some(e.to_string());
                break "link closed";
            }
        };
        bytes += n as u64;
        let now_s = started.elapsed().as_secs_f64();
        for &b in &buf[..n] {
            let Some(r) = decoder.push(b) else { continue };
            stats.note(&r);
            if let Ok(frame) = r {
                if let Message::Telemetry(t) = &frame.message {
                    last_telemetry = Some(*t);
                }
                line.clear();
                serde_json::to_writer(&mut line, &frame_json(&frame, now_s))
                    .map_err(CliError::failure)?;
                line.push(b'\n');
                out.write_all(&line).map_err(|e| CliError::io(&a.out, e))?;
            }
        }
        if last_flush.elapsed() >= FLUSH_EVERY {
            out.flush().map_err(|e| CliError::io(&a.out, e))?;
            last_flush = Instant::now();
        }
        if live && last_status.elapsed() >= STATUS_EVERY {
            let dt = window.0.elapsed().as_secs_f64();
            if dt >= 1.0 {
                rate_hz = (stats.frames - window.1) as f64 / dt;
                window = (Instant::now(), stats.frames);
            }
            eprint!(
                "\r{}\x1b[K",
                status_line(&stats, rate_hz, last_telemetry.as_ref())
            );
            last_status = Instant::now();
        }
    };
    out.flush().map_err(|e| CliError::io(&a.out, e))?;
    if live {
        eprintln!();
    }
    let duration_s = started.elapsed().as_secs_f64();
    if a.json {
        let v = json!({
            "frames": stats.frames,
            "crc_errors": stats.crc_errors,
            "gaps": stats.gaps,
            "missing_frames": stats.missing_frames,
            "decode_errors": stats.decode_errors,
            "resets": stats.resets,
            "bytes": bytes,
            "duration_s": (duration_s * 1e3).round() / 1e3,
            "ended_by": ended_by,
            "out": a.out.display().to_string(),
        });
        say!("{v}");
    } else {
        say!(
            "{} frames in {duration_s:.1} s to {} ({ended_by}); crc errors {}, gaps {} ({} frames missing)",
            stats.frames,
            a.out.display(),
            stats.crc_errors,
            stats.gaps,
            stats.missing_frames
        );
    }
    match link_error {
        Some(e) => Err(CliError::failure(format!(
            "the link to {} failed after {} frames ({e}): the board was reset, unplugged or stopped; the frames received are in {}",
            a.port,
            stats.frames,
            a.out.display()
        ))),
        None => Ok(()),
    }
}
