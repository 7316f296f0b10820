//! The real RP2040 firmware image in the RP2040 emulator (`firmware/emulate`: rp2040js),
//! closed loop against the simulated instrument, through its USB serial port on a
//! pseudo-terminal: `echolock log` and `echolock board set/get` talk to it as to a Pico.
//!
//! Needs node and npm (the script installs rp2040js and the boot ROM) and the firmware image
//! (`ECHOLOCK_FIRMWARE_ELF`, or the firmware's build folder: `scripts/test` builds it first).
//! Without them the tests are skipped with a message, except in CI (`CI` or
//! `ECHOLOCK_REQUIRE_EMULATOR` set), where that is a failure. The emulator runs at a few
//! percent of real time, so the runs are short in emulated time.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{bin, log_to_end, tmp};

use serde_json::Value;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

fn required() -> bool {
    ["CI", "ECHOLOCK_REQUIRE_EMULATOR"].iter().any(|v| {
        std::env::var(v)
            .map(|s| !s.is_empty() && s != "0" && s != "false")
            .unwrap_or(false)
    })
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The firmware image, or why it cannot run (skip, or fail in CI).
fn image() -> Option<PathBuf> {
    let why = |w: String| {
        if required() {
            panic!("RP2040 emulator test required (CI / ECHOLOCK_REQUIRE_EMULATOR) but {w}");
        }
        echolock_testdata::record_skip(&format!(
            "SKIPPED RP2040 emulator test: {w} (run scripts/test, which installs and builds it)"
        ));
    };
    for tool in ["node", "npm"] {
        if Command::new(tool).arg("--version").output().is_err() {
            why(format!("{tool} is not installed"));
            return None;
        }
    }
    let elf = match std::env::var_os("ECHOLOCK_FIRMWARE_ELF") {
        Some(p) => PathBuf::from(p),
        None => {
            let t = std::env::var_os("CARGO_TARGET_DIR")
                .map(PathBuf::from)
                .unwrap_or_else(|| root().join("firmware/target"));
            t.join("thumbv6m-none-eabi/release/echolock-firmware")
        }
    };
    if !elf.exists() {
        why(format!(
            "the firmware image {} is not built (cd firmware && cargo build --release --target thumbv6m-none-eabi)",
            elf.display()
        ));
        return None;
    }
    Some(elf)
}

/// `firmware/emulate ARGS`; returns the child and its pseudo-terminal.
fn emulate(elf: &Path, args: &[&str]) -> (Child, String) {
    let mut child = Command::new(root().join("firmware/emulate"))
        .args(args)
        .env("ECHOLOCK_FIRMWARE_ELF", elf)
        .env("ECHOLOCK_BIN", env!("CARGO_BIN_EXE_echolock"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("firmware/emulate starts");
    let mut first = String::new();
    BufReader::new(child.stdout.as_mut().unwrap())
        .read_line(&mut first)
        .unwrap();
    let Some(pty) = first.strip_prefix("pty: ") else {
        let mut err = String::new();
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        panic!("first line of stdout: {first:?}; stderr: {err}");
    };
    (child, pty.trim().to_string())
}

/// The settings `echolock board virtual` derives from the simulated instrument's
/// configuration that differ from the firmware's built-in defaults (the response, the coil's
/// L/R and AC coupling, the background): what a user sets on a Pico for this instrument.
fn instrument_settings() -> Vec<String> {
    instrument_settings_for(&root().join("firmware/emulator/pico.toml"))
}

/// [`instrument_settings`] for the simulator's configuration `config`.
fn instrument_settings_for(config: &Path) -> Vec<String> {
    let mut board = bin()
        .args(["board", "virtual", "--config", config.to_str().unwrap()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(board.stdout.as_mut().unwrap())
        .read_line(&mut first)
        .unwrap();
    let pty = first.trim().strip_prefix("pty: ").unwrap().to_string();
    let get = bin()
        .args(["board", "get", "--port", &pty])
        .output()
        .unwrap();
    board.kill().unwrap();
    board.wait().unwrap();
    let v: Value = serde_json::from_slice(&get.stdout).unwrap();
    [
        "ac_corner_hz",
        "background_v",
        "coil_time_constant_s",
        "response_fixed_delay_s",
        "response_reference_amplitude_a",
        "response_tau_s",
    ]
    .iter()
    .map(|k| format!("{k}={}", v[k]))
    .collect()
}

/// `echolock board set` on the emulated board (its answer takes seconds of wall time: the
/// emulator runs slower than real time).
fn set(pty: &str, changes: &[String]) -> Value {
    let out = bin()
        .args(["board", "set", "--timeout-s", "300", "--port", pty])
        .args(changes)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "board set: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// `echolock board get` on the emulated board: its settings.
fn get(pty: &str) -> Value {
    let out = bin()
        .args(["board", "get", "--timeout-s", "300", "--port", pty])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "board get: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Wait for the emulator; its stderr and its stats file.
fn finish(mut child: Child, stats: &Path) -> (String, Value) {
    let status = child.wait().unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    eprintln!("{err}");
    assert!(status.success(), "firmware/emulate: {status}\n{err}");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(stats).unwrap()).unwrap();
    (err, v)
}

fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Issue 20's acceptance: the real image boots, enumerates, streams telemetry that `echolock
/// log` records with no CRC error and no gap, and locks within 10 s of emulated time with
/// |P| within 1 % of the simulated truth — with the DAC at 0x62 (found by the boot's search).
#[test]
fn real_image_locks_closed_loop_and_streams_every_frame() {
    let Some(elf) = image() else { return };
    let d = tmp("closed-loop");
    let stats = d.join("stats.json");
    let out = d.join("frames.jsonl");
    let (child, pty) = emulate(
        &elf,
        &[
            "--duration-s",
            "24",
            "--dac-address",
            "0x62",
            "--cycles-from-s",
            "2",
            "--stats",
            stats.to_str().unwrap(),
        ],
    );
    // The instrument's settings first, as on a Pico in the lab; then the logger.
    let applied = set(&pty, &instrument_settings());
    assert_eq!(applied["outcome"], "applied", "{applied}");
    let log = log_to_end(&pty, &out);
    let (_, s) = finish(child, &stats);
    // The README's cycle figures: the sample interrupt by what it ran, from 2 s of emulated
    // time on (after the boot and the restart the settings cause).
    eprintln!(
        "sample interrupt cycles by kind: {}",
        s["interrupt_cycles_by_kind"]
    );
    let kinds = &s["interrupt_cycles_by_kind"];
    for k in ["plain", "telemetry", "period_end"] {
        assert!(kinds[k]["count"].as_u64().unwrap_or(0) > 0, "{k}: {kinds}");
    }
    let log_err = String::from_utf8_lossy(&log.stderr);
    let summary: Value = serde_json::from_slice(&log.stdout)
        .unwrap_or_else(|e| panic!("logger output: {e}; {log_err}"));
    eprintln!("logger: {summary}");
    assert_eq!(summary["crc_errors"], 0, "{summary}");
    assert_eq!(summary["gaps"], 0, "{summary}");
    assert_eq!(summary["decode_errors"], 0, "{summary}");
    assert_eq!(s["usb_enumerated"], true);
    // The USB serial number is the flash chip's unique ID (the emulator's, in hex).
    assert_eq!(s["usb_serial_number"], s["flash_unique_id"], "{s}");
    assert_eq!(s["watchdog_resets"], 0);
    // The boot's search: 0x60 and 0x61 do not acknowledge their address, 0x62 answers.
    assert_eq!(s["dac"]["naks"], 2, "{}", s["dac"]);
    assert_eq!(s["dac"]["address"], 0x62);

    let file = lines(&out);
    let telemetry: Vec<&Value> = file.iter().filter(|f| f["kind"] == "telemetry").collect();
    let fs = s["sample_rate_hz"].as_f64().unwrap();
    // Every telemetry frame the board sent while the logger listened.
    assert!(
        telemetry.len() > 800,
        "{} telemetry frames",
        telemetry.len()
    );
    for w in file.windows(2) {
        assert_eq!(
            w[1]["seq"].as_u64().unwrap(),
            w[0]["seq"].as_u64().unwrap() + 1
        );
    }
    let last = telemetry.last().unwrap();
    assert_eq!(last["hardware_errors"], 0, "{last}");
    // Overruns: sample ticks missed (a period's end that fell back into the interrupt, or
    // the replay's tail with the tick held off). Since the model's sums went closed-form
    // (issue 14) a period's end takes ≈ 0.7 M cycles at worst and none falls back; bounded
    // here, so that a regression shows.
    let overruns = last["overruns"].as_u64().unwrap();
    let samples = last["sample_index"].as_u64().unwrap();
    eprintln!("overruns {overruns} in {samples} samples");
    assert!(
        overruns * 20 < samples,
        "{overruns} overruns in {samples} samples"
    );
    // Locked within 10 s of emulated time from the change (which restarts the method).
    let start = telemetry[0]["sample_index"].as_f64().unwrap();
    let locked_at = telemetry
        .iter()
        .find(|t| t["locked"] == true)
        .map(|t| (t["sample_index"].as_f64().unwrap() - start) / fs)
        .expect("the board locks");
    eprintln!("locked {locked_at:.2} s after the settings were applied");
    assert!(locked_at < 10.0, "locked at {locked_at} s");
    let truth = s["true_polarisation"].as_f64().unwrap();
    // |P|: the mean of the read-outs (one per period) once locked, over the ≈ 14 s that
    // follow the lock (≈ 70 periods: the first 20 alone read ≈ 1 % low, the method still
    // settling after the restart's stalls; README, firmware section).
    let mut per_period = std::collections::BTreeMap::new();
    for t in telemetry.iter().filter(|t| t["locked"] == true) {
        per_period.insert(
            t["periods"].as_u64().unwrap(),
            t["polarisation"].as_f64().unwrap(),
        );
    }
    assert!(
        per_period.len() >= 50,
        "{} locked periods",
        per_period.len()
    );
    let p = per_period.values().sum::<f64>() / per_period.len() as f64;
    eprintln!("|P| {p:.5} against the simulated truth {truth:.5}");
    assert!(
        ((p - truth) / truth).abs() < 0.01,
        "|P| {p} against the truth {truth}"
    );
}

/// Bad options are refused before anything is built or run, naming the option, the value
/// and what is allowed.
#[test]
fn bad_options_are_refused_by_name() {
    if Command::new("node").arg("--version").output().is_err() {
        let _ = image();
        return;
    }
    for (args, expect) in [
        (
            &["--duration-s", "-1"][..],
            "--duration-s = \"-1\": must be a number of seconds in (0, 3600]",
        ),
        (
            &["--dac-address", "0x99"][..],
            "--dac-address = \"0x99\": must be a 7-bit I2C address",
        ),
        (
            &["--dac-address", "sixty"][..],
            "`none` (no DAC on the bus) or `nak`",
        ),
        (
            &["--config", "/nonexistent.toml"][..],
            "--config = '/nonexistent.toml': no such file",
        ),
        (
            &["--speed", "2"][..],
            "unknown option '--speed'; allowed: --duration-s T",
        ),
    ] {
        let out = Command::new(root().join("firmware/emulate"))
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: {err}");
        assert!(out.stdout.is_empty(), "{args:?}: nothing started");
    }
}

/// Issue 20: with no DAC on the bus, or one that refuses its data, the board says so in its
/// telemetry from the first samples on (a hardware error every sample), and USB keeps
/// answering.
#[test]
fn a_missing_or_naking_dac_is_reported_and_usb_keeps_answering() {
    let Some(elf) = image() else { return };
    for mode in ["none", "nak"] {
        let d = tmp(&format!("dac-{mode}"));
        let stats = d.join("stats.json");
        let out = d.join("frames.jsonl");
        let (child, pty) = emulate(
            &elf,
            &[
                "--duration-s",
                "2.5",
                "--dac-address",
                mode,
                "--stats",
                stats.to_str().unwrap(),
            ],
        );
        let get = bin()
            .args(["board", "get", "--timeout-s", "300", "--port", &pty])
            .output()
            .unwrap();
        assert!(
            get.status.success(),
            "{mode}: {}",
            String::from_utf8_lossy(&get.stderr)
        );
        let log = log_to_end(&pty, &out);
        let (_, s) = finish(child, &stats);
        let summary: Value = serde_json::from_slice(&log.stdout).unwrap();
        assert_eq!(summary["crc_errors"], 0, "{mode}: {summary}");
        assert_eq!(summary["gaps"], 0, "{mode}: {summary}");
        assert_eq!(s["watchdog_resets"], 0);
        assert_eq!(s["dac"]["writes"], 0, "{mode}: no DAC write went through");
        let telemetry: Vec<Value> = lines(&out)
            .into_iter()
            .filter(|f| f["kind"] == "telemetry")
            .collect();
        assert!(telemetry.len() > 50, "{mode}: {} frames", telemetry.len());
        for t in &telemetry {
            // Every sample without a DAC is a hardware error, counted after the sample's
            // own telemetry: reported from the first frame on.
            let k = t["sample_index"].as_u64().unwrap();
            let e = t["hardware_errors"].as_u64().unwrap();
            assert!(e + 1 >= k && e <= k, "{mode}: {t}");
        }
        // Reported within 1 s of power-up: the first frame the board sends (after USB
        // enumerates) already counts the missing DAC (checked above for every frame logged).
        let first = s["link"]["first_telemetry_s"].as_f64().unwrap();
        eprintln!("{mode}: first telemetry frame {first:.3} s after power-up");
        assert!(first < 1.0, "{mode}: first telemetry at {first} s");
        // USB answered while the loop ran: the `get` above, and the replies the emulator saw.
        assert_eq!(s["link"]["replies"].as_array().unwrap().len(), 1, "{mode}");
    }
}

/// Issue 20: a hang (the core spinning with interrupts off) is reset by the watchdog within
/// its second, and the boot sets the DAC to mid-scale (zero current); a panic sets it to
/// mid-scale at once, then the watchdog resets.
#[test]
fn a_hang_or_a_panic_resets_by_the_watchdog_with_the_dac_at_zero() {
    let Some(elf) = image() else { return };
    for (option, at) in [("--hang-at-s", 1.5), ("--panic-at-s", 1.5)] {
        let d = tmp(&format!("watchdog{option}"));
        let stats = d.join("stats.json");
        let (child, _pty) = emulate(
            &elf,
            &[
                "--duration-s",
                "3.6",
                option,
                &at.to_string(),
                "--stats",
                stats.to_str().unwrap(),
            ],
        );
        let (_, s) = finish(child, &stats);
        assert_eq!(s["watchdog_resets"], 1, "{option}");
        let events = s["events"].as_array().unwrap();
        let reset_at = events
            .iter()
            .find(|e| e[1].as_str().unwrap().starts_with("watchdog: reset"))
            .map(|e| e[0].as_f64().unwrap())
            .unwrap();
        assert!(
            reset_at > at + 0.8 && reset_at < at + 1.2,
            "{option}: reset at {reset_at} s"
        );
        let history = s["dac"]["history"].as_array().unwrap();
        let code_at = |t: f64| {
            history
                .iter()
                .rfind(|h| h[0].as_f64().unwrap() <= t)
                .map(|h| h[1].as_u64().unwrap())
        };
        // Driven by the loop before; at mid-scale (2048: zero current) right after the
        // reset's boot.
        assert_ne!(
            code_at(at),
            Some(2048),
            "{option}: the loop was driving the DAC"
        );
        let first_after = history
            .iter()
            .find(|h| h[0].as_f64().unwrap() > reset_at)
            .unwrap();
        assert_eq!(first_after[1], 2048, "{option}: {first_after}");
        if option == "--panic-at-s" {
            // The panic handler's own write, long before the reset.
            assert_eq!(code_at(at + 0.01), Some(2048), "{option}");
        }
        // USB enumerates again after the reset.
        let enumerations = events
            .iter()
            .filter(|e| e[1].as_str().unwrap().starts_with("USB: enumerated"))
            .count();
        assert_eq!(enumerations, 2, "{option}");
    }
}

/// Issue 20: `board set` answers within 50 ms of emulated time and stores the change; a
/// power cut in the middle of programming the next change keeps the previous settings.
#[test]
fn set_answers_within_50_ms_and_a_torn_write_keeps_the_previous_settings() {
    let Some(elf) = image() else { return };
    let d = tmp("journal");
    let flash = d.join("flash.bin");
    let flash = flash.to_str().unwrap();
    let stats = d.join("stats.json");
    let stats = stats.to_str().unwrap();

    // 1: a change, answered fast and stored. The board first (USB enumerates at once, the
    // board answers once its method is built at boot, ≈ 0.8 s: `get` waits for that).
    let (child, pty) = emulate(
        &elf,
        &["--duration-s", "2", "--flash", flash, "--stats", stats],
    );
    get(&pty);
    let v = set(&pty, &["lock_periods=4".to_string()]);
    assert_eq!(v["outcome"], "applied", "{v}");
    assert_eq!(v["stored"], true, "{v}");
    let (_, s) = finish(child, Path::new(stats));
    let reply_ms = s["link"]["reply_ms"].as_array().unwrap();
    assert_eq!(reply_ms.len(), 2, "{}", s["link"]);
    let ms = reply_ms[1].as_f64().unwrap();
    eprintln!("board set answered in {ms:.2} ms of emulated time");
    assert!(ms < 50.0, "board set answered in {ms} ms");
    assert_eq!(s["flash_programs"], 1);

    // 2: the next change, with the power cut half-way through programming it.
    let (child, pty) = emulate(
        &elf,
        &[
            "--duration-s",
            "2",
            "--flash",
            flash,
            "--cut-power-at-program",
            "1",
            "--stats",
            stats,
        ],
    );
    let cut = bin()
        .args([
            "board",
            "set",
            "--timeout-s",
            "300",
            "--port",
            &pty,
            "lock_periods=5",
        ])
        .output()
        .unwrap();
    assert!(!cut.status.success(), "no answer: the power went");
    let (_, s) = finish(child, Path::new(stats));
    assert_eq!(s["reason"], "power-cut");

    // 3: back on: the previous settings, from the journal.
    let (child, pty) = emulate(
        &elf,
        &["--duration-s", "1.5", "--flash", flash, "--stats", stats],
    );
    let get = bin()
        .args(["board", "get", "--timeout-s", "300", "--port", &pty])
        .output()
        .unwrap();
    let _ = finish(child, Path::new(stats));
    let v: Value = serde_json::from_slice(&get.stdout).unwrap();
    assert_eq!(v["lock_periods"], 4, "{v}");
}

/// Issue 20: USB is served by its interrupt, not by the main loop, so the main loop's long
/// work holds up neither the enumeration at boot (it completes before the board's method is
/// built, ≈ 0.8 s) nor the link while the method is rebuilt after a `set` that restarts it
/// (≈ 0.8 s): no gap between the frames reaching the host longer than 50 ms of emulated time,
/// and commands answered within 50 ms meanwhile.
#[test]
fn usb_is_served_while_the_main_loop_builds_the_method() {
    let Some(elf) = image() else { return };
    let d = tmp("usb-long-work");
    let stats = d.join("stats.json");
    let out = d.join("frames.jsonl");
    let (child, pty) = emulate(
        &elf,
        &["--duration-s", "3.5", "--stats", stats.to_str().unwrap()],
    );
    // The board first (answered once its method is built at boot), then a change that
    // restarts the method, then a command while it is rebuilt, then the logger.
    get(&pty);
    let applied = set(&pty, &instrument_settings());
    assert_eq!(applied["outcome"], "applied", "{applied}");
    assert_eq!(applied["restarted"], true, "{applied}");
    get(&pty);
    let log = log_to_end(&pty, &out);
    let (_, s) = finish(child, &stats);
    let summary: Value = serde_json::from_slice(&log.stdout).unwrap();
    assert_eq!(summary["crc_errors"], 0, "{summary}");
    assert_eq!(summary["gaps"], 0, "{summary}");

    // Boot: enumerated long before the board's first frame (its method built first).
    let events = s["events"].as_array().unwrap();
    let enumerated = events
        .iter()
        .find(|e| e[1].as_str().unwrap().starts_with("USB: enumerated"))
        .map(|e| e[0].as_f64().unwrap())
        .unwrap();
    let to_host: Vec<f64> = s["link"]["to_host_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect();
    let board_up = to_host[0];
    eprintln!(
        "USB enumerated {enumerated:.4} s after power-up; the board's first frame {board_up:.4} s"
    );
    // Since the core's model sums went closed-form (issue 14) the method builds in ≈ 45 ms
    // (it took 0.78 s): USB, served from its interrupt, enumerates before it either way.
    assert!(enumerated < 0.1, "enumerated at {enumerated} s");
    assert!(board_up > enumerated, "first frame at {board_up} s");

    // The restart: from the `set`'s reply until the new method is in place the coil current
    // is held at zero (the DAC at mid-scale); that is the main loop's rebuild.
    let replies = s["link"]["replies"].as_array().unwrap();
    assert_eq!(replies.len(), 3, "{}", s["link"]);
    let reply_ms: Vec<f64> = s["link"]["reply_ms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect();
    let set_at = replies[1]["at_s"].as_f64().unwrap();
    let history = s["dac"]["history"].as_array().unwrap();
    let resumed = history
        .iter()
        .map(|h| (h[0].as_f64().unwrap(), h[1].as_u64().unwrap()))
        .find(|&(t, code)| t > set_at + 0.002 && code != 2048)
        .map(|(t, _)| t)
        .expect("the method resumes");
    let rebuild_s = resumed - set_at;
    // The command sent during the rebuild, and its answer.
    let get_at = replies[2]["at_s"].as_f64().unwrap();
    eprintln!(
        "rebuild after the set: {rebuild_s:.3} s (DAC at mid-scale {set_at:.3} … {resumed:.3} s); replies {reply_ms:?} ms, the second get's at {get_at:.3} s"
    );
    // The rebuild is short now (≈ 45 ms, from 0.8 s); a bound keeps it so.
    assert!(rebuild_s < 0.2, "rebuild {rebuild_s} s");
    // Answered within 50 ms once the board is up (the first `get`, sent at power-up, waits
    // for the board).
    for &ms in &reply_ms[1..] {
        assert!(ms < 50.0, "replies {reply_ms:?} ms");
    }
    // The link during the rebuild: the largest gap between frames reaching the host.
    let window: Vec<f64> = to_host
        .iter()
        .copied()
        .filter(|&t| t >= set_at - 0.05 && t <= resumed + 0.05)
        .collect();
    let gap_s = window
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(0.0f64, f64::max);
    eprintln!(
        "{} frames to the host in {:.3} … {:.3} s, largest gap {:.1} ms; USB interrupt {}",
        window.len(),
        set_at - 0.05,
        resumed + 0.05,
        1e3 * gap_s,
        s["usb_interrupt_cycles"]
    );
    assert!(
        window.len() as f64 > 0.5 * (rebuild_s + 0.1) * 100.0,
        "{} frames",
        window.len()
    );
    assert!(gap_s < 0.05, "largest gap {gap_s} s");
}

/// Issue 14's 2 kHz on the real image: the simulator and the board at 2 kHz (a sawtooth of
/// 400 samples), closed loop for 14 s of emulated time. Before the core's model sums went
/// closed-form the period's end did not fit in a period at this rate (23 of 27 fell into
/// the interrupt, the board never locked); now it must lock within 10 s, read |P| within
/// 1 % and stream every frame.
#[test]
fn two_khz_locks_closed_loop() {
    let Some(elf) = image() else { return };
    let d = tmp("two-khz");
    let stats = d.join("stats.json");
    let out = d.join("frames.jsonl");
    let config = d.join("pico-2khz.toml");
    let pico = std::fs::read_to_string(root().join("firmware/emulator/pico.toml")).unwrap();
    // At 2 kHz the AC pre-emphasis's quarter period is twice as many samples: the DAC's
    // range allows 0.964 A of sawtooth, not 1 A.
    std::fs::write(
        &config,
        format!("{pico}\n[run]\nsample_rate_hz = 2000\n\n[controller]\nmax_amplitude_a = 0.95\n"),
    )
    .unwrap();
    let (child, pty) = emulate(
        &elf,
        &[
            "--duration-s",
            "14",
            "--config",
            config.to_str().unwrap(),
            "--cycles-from-s",
            "2",
            "--stats",
            stats.to_str().unwrap(),
        ],
    );
    // At most 8 changes a command: the instrument's and the amplitude limit, then the rate.
    let mut changes = instrument_settings_for(&config);
    changes.push("max_amplitude_a=0.95".into());
    let applied = set(&pty, &changes);
    assert_eq!(applied["outcome"], "applied", "{applied}");
    let applied = set(
        &pty,
        &[
            "sample_rate_hz=2000".to_string(),
            "telemetry_every_samples=20".to_string(),
        ],
    );
    assert_eq!(applied["outcome"], "applied", "{applied}");
    let log = log_to_end(&pty, &out);
    let (_, s) = finish(child, &stats);
    eprintln!(
        "2 kHz: sample interrupt cycles by kind: {}",
        s["interrupt_cycles_by_kind"]
    );
    let summary: Value = serde_json::from_slice(&log.stdout).unwrap();
    eprintln!("2 kHz: logger: {summary}");
    assert_eq!(summary["crc_errors"], 0, "{summary}");
    assert_eq!(summary["gaps"], 0, "{summary}");
    let file = lines(&out);
    let telemetry: Vec<&Value> = file.iter().filter(|f| f["kind"] == "telemetry").collect();
    let fs = s["sample_rate_hz"].as_f64().unwrap();
    assert_eq!(fs, 2000.0, "the simulator's rate");
    let last = telemetry.last().unwrap();
    let overruns = last["overruns"].as_u64().unwrap();
    let samples = last["sample_index"].as_u64().unwrap();
    eprintln!("2 kHz: overruns {overruns} in {samples} samples");
    assert!(
        overruns * 1000 < samples,
        "{overruns} overruns in {samples} samples"
    );
    let start = telemetry[0]["sample_index"].as_f64().unwrap();
    let locked_at = telemetry
        .iter()
        .find(|t| t["locked"] == true)
        .map(|t| (t["sample_index"].as_f64().unwrap() - start) / fs)
        .expect("the board locks at 2 kHz");
    eprintln!("2 kHz: locked {locked_at:.2} s after the settings were applied");
    assert!(locked_at < 10.0, "locked at {locked_at} s");
    let mut per_period = std::collections::BTreeMap::new();
    for t in telemetry.iter().filter(|t| t["locked"] == true) {
        per_period.insert(
            t["periods"].as_u64().unwrap(),
            t["polarisation"].as_f64().unwrap(),
        );
    }
    assert!(
        per_period.len() >= 20,
        "{} locked periods",
        per_period.len()
    );
    let p = per_period.values().sum::<f64>() / per_period.len() as f64;
    let truth = s["true_polarisation"].as_f64().unwrap();
    eprintln!("2 kHz: |P| {p:.5} against the simulated truth {truth:.5}");
    assert!(
        ((p - truth) / truth).abs() < 0.01,
        "|P| {p} against the truth {truth}"
    );
}
