//! `echolock monitor`: a live view of a board in the browser, with its settings and a
//! recording.
//!
//! Three parts, each on its own thread: the link thread ([`receiver`]) owns the serial port
//! and reads every frame with the logger's decoder, keeps the [`state`] (last values,
//! counts, a decimated history) and the recording (the JSON lines of `echolock log`,
//! flushed twice a second), and sends the board the commands the page asks for; the web
//! server ([`server`], axum on a one-thread tokio runtime) serves the embedded page, the
//! JSON API and the event stream, every request checked by the [`guard`]; with `--virtual`,
//! a watcher ([`virtual_board`]) runs `echolock board virtual` as a process of its own and
//! starts it again when it ends.
//!
//! The first line of standard output is the page's URL. SIGINT and SIGTERM stop it: the
//! recording is flushed, a summary printed, exit code 0. A link that fails for good (the
//! board away longer than `--give-up-after-s`) or a recording that cannot be written ends it
//! with exit code 1.

mod guard;
mod receiver;
mod server;
mod state;
mod virtual_board;

use crate::config_args::ConfigArgs;
use crate::error::CliError;
use crate::link::DEFAULT_BAUD;
use clap::Args;
use std::ffi::OsString;
use std::io::Read;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Options of `echolock monitor`.
#[derive(Args, Debug)]
pub struct MonitorArgs {
    /// Serial port of the board (`/dev/ttyACM0`, or the `pty:` of `echolock board virtual`).
    #[arg(long, value_name = "PATH", required_unless_present = "virtual_board")]
    port: Option<String>,
    /// Run a virtual board (the firmware's logic against the simulator, `echolock board
    /// virtual`) as a process of its own and watch it; it is started again when it ends.
    #[arg(long = "virtual", conflicts_with = "port")]
    virtual_board: bool,
    /// With `--virtual`: run this many times faster than real time.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "X",
        requires = "virtual_board"
    )]
    speed: Option<f64>,
    #[command(flatten)]
    config: ConfigArgs,
    /// Baud rate (a UART needs it; USB and pseudo-terminals ignore it).
    #[arg(long, value_name = "B", default_value_t = DEFAULT_BAUD)]
    baud: u32,
    /// Address and port of the web server; port 0 takes a free one. An address other than
    /// loopback needs a token for writes (`--token`, or one made up and printed in the URL).
    #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:8470")]
    listen: String,
    /// The token the page must send with every change (default: none on loopback, a random
    /// one otherwise).
    #[arg(long, value_name = "TOKEN")]
    token: Option<String>,
    /// A host name the browser may use for this monitor besides its IP address (repeat for
    /// more); other names are refused (DNS rebinding).
    #[arg(long, value_name = "NAME")]
    allow_host: Vec<String>,
    /// Record every frame from the start to this file (JSON lines, as `echolock log`); the
    /// page's recording button writes here too (appending).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// The history the page's plots get (s of host time, at 0.1 s per point).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        default_value_t = 600.0
    )]
    history_s: f64,
    /// Give up (exit code 1) when the board stays away this long (s).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        default_value_t = 300.0
    )]
    give_up_after_s: f64,
}

/// Largest `--history-s`: a day of 0.1 s bins (about 40 MB).
const MAX_HISTORY_S: f64 = 86_400.0;

/// `--listen` as an address (`localhost:PORT` is loopback).
fn listen_address(text: &str) -> Result<SocketAddr, CliError> {
    let text = text.trim();
    let parsed = match text.strip_prefix("localhost:") {
        Some(port) => port
            .parse::<u16>()
            .ok()
            .map(|p| SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), p)),
        None => text.parse::<SocketAddr>().ok(),
    };
    parsed.ok_or_else(|| {
        CliError::input(format!(
            "--listen = {}: must be ADDRESS:PORT, e.g. 127.0.0.1:8470 (port 0 takes a free one)",
            crate::format::truncated(text)
        ))
    })
}

/// A token nobody can guess: 128 bits from the system's random source, in hex.
fn random_token() -> Result<String, CliError> {
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .map_err(|e| CliError::failure(format!("cannot make a token (/dev/urandom: {e})")))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

fn check_args(a: &MonitorArgs) -> Result<(), CliError> {
    if let Some(s) = a.speed
        && !(s.is_finite() && s > 0.0 && s <= 10_000.0)
    {
        return Err(CliError::input(format!(
            "--speed = {s}: must be in (0, 10000] (× real time)"
        )));
    }
    if !(a.history_s.is_finite() && a.history_s > 0.0 && a.history_s <= MAX_HISTORY_S) {
        return Err(CliError::input(format!(
            "--history-s = {}: must be in (0, {MAX_HISTORY_S}] (s)",
            a.history_s
        )));
    }
    if !(a.give_up_after_s.is_finite() && a.give_up_after_s > 0.0) {
        return Err(CliError::input(format!(
            "--give-up-after-s = {}: must be > 0 (s)",
            a.give_up_after_s
        )));
    }
    if a.baud == 0 {
        return Err(CliError::input("--baud = 0: must be a positive baud rate"));
    }
    if let Some(t) = &a.token
        && (t.len() < 8 || !t.chars().all(|c| c.is_ascii_graphic()))
    {
        return Err(CliError::input(format!(
            "--token = {}: must be at least 8 printable characters without spaces",
            crate::format::truncated(t)
        )));
    }
    if !a.virtual_board && (a.config.config.is_some() || a.config.preset.is_some()) {
        return Err(CliError::input(
            "--config and --preset configure the virtual board: give them with --virtual",
        ));
    }
    Ok(())
}

/// Run `echolock monitor`.
pub fn run(a: MonitorArgs) -> Result<(), CliError> {
    check_args(&a)?;
    let address = listen_address(&a.listen)?;
    let token = match (&a.token, address.ip().is_loopback()) {
        (Some(t), _) => Some(t.clone()),
        (None, true) => None,
        (None, false) => Some(random_token()?),
    };
    let signals = crate::commands::log::stop_requests()?;
    let stop = Arc::new(AtomicBool::new(false));
    let bins = (a.history_s / state::BIN_S).ceil() as usize;
    let shared = Arc::new(state::Shared::new(state::State::new(bins)));

    // The board: a port, or a virtual board of our own.
    let (source, watcher) = if a.virtual_board {
        let mut args: Vec<OsString> =
            vec!["--speed".into(), a.speed.unwrap_or(1.0).to_string().into()];
        if let Some(c) = &a.config.config {
            args.extend(["--config".into(), c.clone().into_os_string()]);
        }
        if let Some(p) = &a.config.preset {
            args.extend(["--preset".into(), p.into()]);
        }
        let (path, thread) = virtual_board::start(args, Arc::clone(&shared), Arc::clone(&stop))?;
        (receiver::Source::Virtual(path), Some(thread))
    } else {
        let port = a.port.clone().unwrap_or_default();
        // A port that cannot be opened at all is bad input; later it may come and go.
        drop(crate::link::open(&port, a.baud)?);
        (receiver::Source::Port(port), None)
    };
    let stop_all = |stop: &AtomicBool, watcher: Option<std::thread::JoinHandle<()>>| {
        stop.store(true, Ordering::SeqCst);
        if let Some(w) = watcher {
            let _ = w.join();
        }
    };

    let listener = match std::net::TcpListener::bind(address)
        .and_then(|l| l.set_nonblocking(true).map(|()| l))
    {
        Ok(l) => l,
        Err(e) => {
            stop_all(&stop, watcher);
            return Err(CliError::input(format!("--listen {address}: {e}")));
        }
    };
    let bound = listener.local_addr().map_err(CliError::failure)?;

    let (requests, from_web) = std::sync::mpsc::channel();
    let link_done = Arc::new(AtomicBool::new(false));
    let link = {
        let options = receiver::LinkOptions {
            source,
            baud: a.baud,
            record: a.record.clone(),
            give_up_s: a.give_up_after_s,
        };
        let (shared, stop, done) = (
            Arc::clone(&shared),
            Arc::clone(&stop),
            Arc::clone(&link_done),
        );
        std::thread::spawn(move || {
            let r = receiver::run(options, shared, from_web, stop);
            done.store(true, Ordering::SeqCst);
            r
        })
    };

    let app = Arc::new(server::App {
        shared: Arc::clone(&shared),
        requests,
        guard: guard::Guard {
            ip: bound.ip(),
            port: bound.port(),
            names: a.allow_host.clone(),
            token: token.clone(),
        },
        stop: Arc::clone(&stop),
    });
    let url = format!(
        "http://{bound}/{}",
        token
            .as_ref()
            .map(|t| format!("#token={t}"))
            .unwrap_or_default()
    );
    say!("{url}");
    eprintln!(
        "echolock monitor: {}; {}; stop with Ctrl-C",
        match &a.port {
            Some(p) => format!("board on {p}"),
            None => "virtual board".into(),
        },
        match &a.record {
            Some(r) => format!("recording to {}", r.display()),
            None => "not recording".into(),
        }
    );

    let ended_by = {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| CliError::failure(format!("cannot start the web server: {e}")))?;
        let link_done = Arc::clone(&link_done);
        runtime.block_on(async {
            let listener = tokio::net::TcpListener::from_std(listener)
                .map_err(|e| CliError::failure(format!("--listen {bound}: {e}")))?;
            let ended = Arc::new(std::sync::Mutex::new("the link"));
            let ended_in = Arc::clone(&ended);
            let signals = signals.clone();
            let stop_web = Arc::clone(&stop);
            let shutdown = async move {
                loop {
                    let why = if signals[0].load(Ordering::SeqCst) {
                        Some("SIGINT")
                    } else if signals[1].load(Ordering::SeqCst) {
                        Some("SIGTERM")
                    } else if link_done.load(Ordering::SeqCst) {
                        Some("the link")
                    } else {
                        None
                    };
                    if let Some(w) = why {
                        *ended_in.lock().unwrap_or_else(|e| e.into_inner()) = w;
                        // The event streams end, so that the server can stop.
                        stop_web.store(true, Ordering::SeqCst);
                        break;
                    }
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            };
            axum::serve(listener, server::router(app))
                .with_graceful_shutdown(shutdown)
                .await
                .map_err(|e| CliError::failure(format!("the web server failed: {e}")))?;
            let w = *ended.lock().unwrap_or_else(|e| e.into_inner());
            Ok::<&str, CliError>(w)
        })
    };
    stop_all(&stop, watcher);
    let linked = link
        .join()
        .unwrap_or_else(|_| Err(CliError::failure("the link thread panicked")));
    let ended_by = ended_by?;
    let s = shared.lock();
    say!(
        "{} frames, crc errors {}, gaps {} ({} frames missing), {} connection(s); {} ({ended_by})",
        s.stats.frames,
        s.stats.crc_errors,
        s.stats.gaps,
        s.stats.missing_frames,
        s.connections,
        match (&a.record, &s.recording.error) {
            (_, Some(e)) => format!("the recording stopped: {e}"),
            (Some(r), None) => format!("recorded to {}", r.display()),
            (None, None) => "nothing recorded from the start".into(),
        }
    );
    let recording_failed = s.recording.error.clone();
    drop(s);
    linked?;
    match recording_failed {
        Some(e) => Err(CliError::failure(format!("the recording failed: {e}"))),
        None => Ok(()),
    }
}
