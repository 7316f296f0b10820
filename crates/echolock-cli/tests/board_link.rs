//! The board link end to end, through real pseudo-terminals: virtual board → logger, a
//! logger killed with SIGKILL, and commands with `board set`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{bin, children_under_1gb, log_to_end, run, tmp};

use serde_json::Value;
use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Child, Stdio};
use std::time::Duration;

/// Start a virtual board; returns the child and its pseudo-terminal.
fn virtual_board(args: &[&str]) -> (Child, String) {
    let mut child = bin()
        .args(["board", "virtual"])
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.as_mut().unwrap())
        .read_line(&mut first)
        .unwrap();
    let pty = first
        .strip_prefix("pty: ")
        .unwrap_or_else(|| panic!("first line of stdout: {first:?}"))
        .trim()
        .to_string();
    assert!(pty.starts_with("/dev/"), "{pty}");
    (child, pty)
}

fn stderr_of(child: &mut Child) -> String {
    let mut s = String::new();
    child.stderr.take().unwrap().read_to_string(&mut s).unwrap();
    s
}

fn lines(path: &PathBuf) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn field(text: &str, key: &str) -> u64 {
    text.split_whitespace()
        .find_map(|w| w.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
        .unwrap_or_else(|| panic!("no {key} in {text}"))
        .parse()
        .unwrap()
}

#[test]
fn virtual_board_to_logger_every_frame_no_gaps() {
    let d = tmp("e2e");
    let out = d.join("frames.jsonl");
    let (mut board, pty) = virtual_board(&["--duration-s", "6"]);
    // No --duration-s: the logger stops when the board closes the link, keeps every frame
    // and says so with exit code 1 (the link failed).
    let log = log_to_end(&pty, &out);
    let log_err = String::from_utf8_lossy(&log.stderr);
    assert_eq!(log.status.code(), Some(1), "{log_err}");
    assert!(log_err.contains("the link to"), "{log_err}");
    let status = board.wait().unwrap();
    let board_err = stderr_of(&mut board);
    assert!(status.success(), "{board_err}");
    let summary: Value = serde_json::from_slice(&log.stdout).unwrap();
    eprintln!("logger: {summary}\nboard: {board_err}");
    assert_eq!(summary["gaps"], 0);
    assert_eq!(summary["crc_errors"], 0);
    assert_eq!(summary["decode_errors"], 0);
    let frames = summary["frames"].as_u64().unwrap();
    // 100 telemetry frames per second for 6 s, less the moment before the logger opened
    // (generous: the machine may be busy).
    assert!(frames >= 300, "{frames} frames");

    let file = lines(&out);
    assert_eq!(file.len() as u64, frames, "every frame is in the file");
    let first = file[0]["seq"].as_u64().unwrap();
    for (i, f) in file.iter().enumerate() {
        assert_eq!(f["seq"].as_u64().unwrap(), first + i as u64, "line {i}");
    }
    // Up to the very last frame the board numbered.
    let numbered = field(&board_err, "frames");
    // The board numbered every telemetry frame of its 6 s (100 a second: the README's 600),
    // and the logger has each from the first it saw to the last, contiguous (above).
    assert!(numbered >= 600, "the board numbered {numbered} frames");
    assert_eq!(file.last().unwrap()["seq"].as_u64().unwrap(), numbered - 1);
    assert_eq!(field(&board_err, "frames_dropped"), 0);
    // The virtual instrument locks within the run (paper instrument, 5 Hz sawtooth).
    let last = file.last().unwrap();
    assert_eq!(last["kind"], "telemetry");
    assert_eq!(last["sample_index"], 6000);
    assert!(last["polarisation"].as_f64().unwrap() > 0.1, "{last}");
    children_under_1gb();
}

#[test]
fn a_killed_logger_leaves_a_readable_file() {
    let d = tmp("kill");
    let out = d.join("frames.jsonl");
    let (mut board, pty) = virtual_board(&["--speed", "2"]);
    let mut log = bin()
        .args(["log", "--port", &pty, "--out", out.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2600));
    // SIGKILL: no chance to flush.
    log.kill().unwrap();
    log.wait().unwrap();
    board.kill().unwrap();
    board.wait().unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    let complete: Vec<&str> = text.lines().filter(|l| l.ends_with('}')).collect();
    for l in &complete {
        let v: Value = serde_json::from_str(l).unwrap();
        assert!(v["seq"].is_u64());
    }
    // 200 frames/s at --speed 2; at most the last half second (and the start-up) is lost.
    assert!(complete.len() >= 150, "{} complete lines", complete.len());
    let partial = text.lines().count() - complete.len();
    assert!(partial <= 1);
    children_under_1gb();
}

#[test]
fn board_set_applies_whole_or_refuses_with_the_reason() {
    let (mut board, pty) = virtual_board(&["--speed", "10", "--duration-s", "60"]);
    let ok = run(&[
        "board",
        "set",
        "--port",
        &pty,
        "centre_offset_rel=0.1",
        "lock_periods=4",
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let v: Value = serde_json::from_slice(&ok.stdout).unwrap();
    assert_eq!(v["outcome"], "applied");
    assert_eq!(v["settings"]["centre_offset_rel"], 0.1);
    assert_eq!(v["settings"]["lock_periods"], 4);

    // Refused by the board: named, with its limit; the valid change beside it is not applied.
    let bad = run(&[
        "board",
        "set",
        "--port",
        &pty,
        "centre_offset_rel=0.2",
        "acquisition_bandwidth_hz=3",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("`acquisition_bandwidth_hz` = 3"), "{err}");
    assert!(err.contains("unstable") && err.contains("limit"), "{err}");
    assert!(err.contains("nothing was changed"), "{err}");

    // Refused on the host: unknown key, bad value.
    let unknown = run(&["board", "set", "--port", &pty, "gain=3"]);
    assert_eq!(unknown.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("unknown setting `gain`"));
    let nan = run(&["board", "set", "--port", &pty, "lock_periods=two"]);
    assert_eq!(nan.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&nan.stderr).contains("`lock_periods` = two"));

    let get = run(&["board", "get", "--port", &pty]);
    assert!(get.status.success());
    let s: Value = serde_json::from_slice(&get.stdout).unwrap();
    assert_eq!(
        s["centre_offset_rel"], 0.1,
        "the refused command changed nothing"
    );
    assert_eq!(s["lock_periods"], 4);
    assert_eq!(s["acquisition_bandwidth_hz"], 0.65);

    let reset = run(&["board", "reset", "--port", &pty]);
    assert!(reset.status.success());
    let s: Value = serde_json::from_slice(&reset.stdout).unwrap();
    assert_eq!(s["settings"]["lock_periods"], 2);
    board.kill().unwrap();
    board.wait().unwrap();

    let no_port = run(&["board", "get", "--port", "/dev/nonexistent-echolock"]);
    assert_eq!(no_port.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&no_port.stderr).contains("--port /dev/nonexistent-echolock"));
    children_under_1gb();
}

/// Issue 18: SIGINT to `echolock log` after 3 s: every frame received is in the file, the
/// summary says how many, exit code 0. SIGTERM likewise.
#[test]
fn sigint_and_sigterm_stop_the_logger_with_every_frame() {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    for (sig, name) in [(Signal::SIGINT, "SIGINT"), (Signal::SIGTERM, "SIGTERM")] {
        let d = tmp(&format!("sig-{name}"));
        let out = d.join("frames.jsonl");
        let (mut board, pty) = virtual_board(&["--speed", "4"]);
        let log = bin()
            .args([
                "log",
                "--port",
                &pty,
                "--json",
                "--out",
                out.to_str().unwrap(),
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_secs(3));
        kill(Pid::from_raw(log.id() as i32), sig).unwrap();
        let done = log.wait_with_output().unwrap();
        board.kill().unwrap();
        board.wait().unwrap();
        let err = String::from_utf8_lossy(&done.stderr);
        assert_eq!(done.status.code(), Some(0), "{name}: {err}");
        let summary: Value = serde_json::from_slice(&done.stdout).unwrap();
        assert_eq!(summary["ended_by"], name);
        let frames = summary["frames"].as_u64().unwrap();
        // 400 frames/s for ~3 s.
        assert!(frames >= 600, "{name}: {frames} frames");
        let file = lines(&out);
        assert_eq!(
            file.len() as u64,
            frames,
            "{name}: every frame is in the file"
        );
        let first = file[0]["seq"].as_u64().unwrap();
        for (i, f) in file.iter().enumerate() {
            assert_eq!(
                f["seq"].as_u64().unwrap(),
                first + i as u64,
                "{name}: line {i}"
            );
        }
        assert_eq!(summary["gaps"], 0);
        eprintln!("{name}: {summary}");
    }
    children_under_1gb();
}

/// Issue 18: `board set` and `board get` through telemetry every sample at 100× real time
/// (100 000 frames/s offered): every command gets its answer.
#[test]
fn set_and_get_answer_through_any_telemetry_rate() {
    let (mut board, pty) = virtual_board(&["--speed", "100"]);
    let set = |kv: &[&str]| {
        let out = bin()
            .args(["board", "set", "--port", &pty])
            .args(kv)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{kv:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<Value>(&out.stdout).unwrap()
    };
    set(&["telemetry_every_samples=1"]);
    for k in 0..10 {
        let v = set(&[&format!("centre_offset_rel={:.2}", 0.1 + 0.01 * k as f64)]);
        assert_eq!(v["outcome"], "applied", "{v}");
    }
    for _ in 0..6 {
        let out = run(&["board", "get", "--port", &pty]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["telemetry_every_samples"], 1);
        assert!(
            (v["centre_offset_rel"].as_f64().unwrap() - 0.19).abs() < 1e-6,
            "{v}"
        );
    }
    board.kill().unwrap();
    let _ = board.wait();
    children_under_1gb();
}
