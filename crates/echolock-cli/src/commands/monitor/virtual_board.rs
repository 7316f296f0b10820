//! `monitor --virtual`: the virtual board as a process of its own (`echolock board virtual`,
//! this same executable) on a pseudo-terminal, watched like a real board. When that process
//! ends (it crashed, or someone killed it) the monitor shows the link as disconnected and
//! starts a new one after [`RESTART_AFTER`]; the link thread finds it on its new
//! pseudo-terminal.

use super::state::{BoardPath, Shared};
use crate::error::CliError;
use std::ffi::OsString;
use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How long after the virtual board ended a new one is started.
pub const RESTART_AFTER: Duration = Duration::from_secs(2);

/// A started virtual board: the process and its pseudo-terminal.
fn spawn(args: &[OsString]) -> Result<(Child, String), CliError> {
    let exe = std::env::current_exe()
        .map_err(|e| CliError::failure(format!("cannot find the echolock executable: {e}")))?;
    let mut child = Command::new(exe)
        .args(["board", "virtual"])
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| CliError::failure(format!("cannot start the virtual board: {e}")))?;
    let mut first = String::new();
    if let Some(out) = child.stdout.as_mut() {
        let _ = BufReader::new(out).read_line(&mut first);
    }
    if let Some(pty) = first.strip_prefix("pty: ") {
        // Its messages go on to the monitor's standard error.
        if let Some(err) = child.stderr.take() {
            std::thread::spawn(move || {
                for line in BufReader::new(err).lines().map_while(Result::ok) {
                    eprintln!("{line}");
                }
            });
        }
        return Ok((child, pty.trim().to_string()));
    }
    // It did not start: its own one-line message says why (bad configuration: exit 2).
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    let status = child.wait().ok();
    let why = err
        .lines()
        .map(|l| l.strip_prefix("echolock: ").unwrap_or(l))
        .collect::<Vec<_>>()
        .join(" ");
    let why = if why.is_empty() {
        format!("it ended ({status:?}) without a pseudo-terminal")
    } else {
        why
    };
    Err(match status.and_then(|s| s.code()) {
        Some(2) => CliError::input(why),
        _ => CliError::failure(format!("the virtual board did not start: {why}")),
    })
}

/// Start the virtual board with `args` (after `echolock board virtual`) and watch it on a
/// thread until `stop`: returns where the link thread finds its pseudo-terminal, and the
/// thread. A board that cannot start the first time is the error (a bad `--config`).
pub fn start(
    args: Vec<OsString>,
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
) -> Result<(BoardPath, std::thread::JoinHandle<()>), CliError> {
    let (child, pty) = spawn(&args)?;
    shared.lock().virtual_board_pid = Some(child.id());
    let path = Arc::new(Mutex::new(Some(pty)));
    let published = Arc::clone(&path);
    let set_path = move |p: Option<String>| {
        *published.lock().unwrap_or_else(|e| e.into_inner()) = p;
    };
    let thread = std::thread::spawn(move || {
        let mut child = Some(child);
        let mut ended_at: Option<Instant> = None;
        while !stop.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(50));
            match child.as_mut().map(|c| c.try_wait()) {
                Some(Ok(None)) => continue,
                Some(status) => {
                    eprintln!(
                        "echolock monitor: the virtual board ended ({}); a new one in {} s",
                        match status {
                            Ok(Some(s)) => s.to_string(),
                            Ok(None) => "running".into(),
                            Err(e) => e.to_string(),
                        },
                        RESTART_AFTER.as_secs_f64()
                    );
                    child = None;
                    set_path(None);
                    shared.lock().virtual_board_pid = None;
                    ended_at = Some(Instant::now());
                }
                None => {}
            }
            if ended_at.is_some_and(|t| t.elapsed() >= RESTART_AFTER) {
                match spawn(&args) {
                    Ok((c, pty)) => {
                        shared.lock().virtual_board_pid = Some(c.id());
                        set_path(Some(pty));
                        child = Some(c);
                        ended_at = None;
                    }
                    Err(e) => {
                        shared.lock().link_message = e.to_string();
                        ended_at = Some(Instant::now());
                    }
                }
            }
        }
        if let Some(mut c) = child {
            let _ = c.kill();
            let _ = c.wait();
        }
    });
    Ok((path, thread))
}
