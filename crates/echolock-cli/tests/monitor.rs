//! `echolock monitor` through its HTTP API (no browser: `monitor_browser.rs` drives the page):
//! live values against a virtual board, settings applied all or none, refusals that name
//! the key, the Host and Origin checks, the token beyond loopback, a killed board that
//! comes back, the recording in `echolock log`'s format, SIGINT/SIGTERM, bad arguments.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
mod monitor_support;

use common::{bin, tmp};
use monitor_support::{Monitor, http, http_stream_prefix};
use nix::sys::signal::Signal;
use serde_json::{Value, json};
use std::io::{BufRead, BufReader};
use std::process::Stdio;
use std::time::Duration;

/// |P| of the default virtual instrument: beam 0.6 × sample 0.597.
const TRUE_POLARISATION: f64 = 0.6 * 0.597;

fn locked(s: &Value) -> bool {
    s["state"] == "locked" && s["link"] == "live"
}

#[test]
fn live_values_settings_and_refusals() {
    let d = tmp("api");
    let rec = d.join("rec.jsonl");
    let m = Monitor::recording(10, &rec);
    assert!(m.url.starts_with("http://127.0.0.1:"), "{}", m.url);
    let s = m.wait_status(Duration::from_secs(60), locked);
    let p = s["polarisation"].as_f64().unwrap();
    assert!(
        (p / TRUE_POLARISATION - 1.0).abs() < 0.05,
        "|P| {p} against {TRUE_POLARISATION}"
    );
    for k in [
        "phase_rad",
        "amplitude_a",
        "t_s",
        "frames",
        "crc_errors",
        "gaps",
    ] {
        assert!(s[k].is_number(), "{k}: {s}");
    }
    assert_eq!(s["locked"], true);
    assert_eq!(s["holding"], false);

    let before = m.get("/api/settings");
    assert_eq!(before["sawtooth_frequency_hz"], 5.0);
    assert_eq!(before["telemetry_every_samples"], 10);

    // Applied: read back, and the board's telemetry comes every 5 samples.
    let r = m.post(
        "/api/settings",
        &json!({"telemetry_every_samples": 5, "lock_periods": "4"}),
    );
    assert_eq!(r.status, 200, "{}", r.body);
    assert_eq!(r.json()["settings"]["telemetry_every_samples"], 5);
    let after = m.get("/api/settings");
    assert_eq!(after["telemetry_every_samples"], 5);
    assert_eq!(after["lock_periods"], 4);

    // Refused by the board (a range between settings), with a valid change beside it:
    // nothing changes.
    let r = m.post(
        "/api/settings",
        &json!({"centre_offset_rel": 0.2, "acquisition_bandwidth_hz": 3}),
    );
    assert_eq!(r.status, 422, "{}", r.body);
    let v = r.json();
    assert_eq!(v["key"], "acquisition_bandwidth_hz");
    assert_eq!(v["refused_by"], "board");
    assert!(v["limit"].is_number(), "{v}");
    let e = v["error"].as_str().unwrap();
    assert!(
        e.contains("`acquisition_bandwidth_hz` = 3") && e.contains("nothing was changed"),
        "{e}"
    );
    // Refused here: unknown key, a value of the wrong type, too many, not JSON.
    for (body, key, needle) in [
        (json!({"gain": 3}), Some("gain"), "unknown setting `gain`"),
        (
            json!({"lock_periods": "two"}),
            Some("lock_periods"),
            "`lock_periods` = two: must be",
        ),
        (
            json!({"lock_periods": [1]}),
            Some("lock_periods"),
            "`lock_periods` = [1]",
        ),
        (json!({"method": "fast"}), Some("method"), "`method` = fast"),
        (json!({}), None, "no setting given"),
    ] {
        let r = m.post("/api/settings", &body);
        assert_eq!(r.status, 422, "{body}: {}", r.body);
        let v = r.json();
        assert_eq!(v["key"].as_str(), key, "{v}");
        assert!(v["error"].as_str().unwrap().contains(needle), "{v}");
    }
    let nine: serde_json::Map<String, Value> = [
        "lock_periods",
        "lock_tolerance",
        "centre_offset_rel",
        "tracking_bandwidth_hz",
        "acquisition_bandwidth_hz",
        "initial_amplitude_a",
        "max_amplitude_a",
        "min_amplitude_a",
        "background_v",
    ]
    .iter()
    .map(|k| (k.to_string(), after[*k].clone()))
    .collect();
    let r = m.post("/api/settings", &Value::Object(nine));
    assert_eq!(r.status, 422);
    assert!(r.body.contains("at most 8"), "{}", r.body);
    let r = m.request(
        "POST",
        "/api/settings",
        &[("Content-Type", "application/json")],
        Some("{lock_periods: 5"),
    );
    assert_eq!(r.status, 400);
    assert!(r.body.contains("not JSON"), "{}", r.body);
    assert_eq!(
        m.get("/api/settings"),
        after,
        "the refusals changed nothing"
    );

    // The event stream: the first event has the history and the status.
    let sse = http_stream_prefix(m.connect_addr(), "/api/events", 2000);
    assert!(sse.contains("text/event-stream"), "{sse}");
    assert!(
        sse.contains("data: {") && sse.contains("\"full\":true"),
        "{sse}"
    );
    // The history holds the run so far: the acquisition, then locked bins (state 1).
    let h = m.get("/api/history");
    let bins = h["bins"].as_array().unwrap();
    assert!(bins.len() >= 3 && bins.iter().any(|b| b[4] == 1), "{h}");

    // The page and its files, embedded.
    let page = m.request("GET", "/", &[], None);
    assert_eq!(page.status, 200);
    for id in [
        "id=\"polarisation\"",
        "id=\"phase\"",
        "id=\"amplitude\"",
        "id=\"lock-state\"",
    ] {
        assert!(page.body.contains(id), "{id}");
    }
    assert!(
        page.header("content-security-policy")
            .unwrap()
            .contains("script-src 'self'")
    );
    assert_eq!(m.request("GET", "/monitor.js", &[], None).status, 200);
    assert_eq!(m.request("GET", "/nothing", &[], None).status, 404);

    let (code, summary) = m.stop(Signal::SIGINT);
    assert_eq!(code, Some(0), "{summary}");
    assert!(summary.contains("gaps 0"), "{summary}");

    // The recording: `echolock log`'s lines, every frame in order, and after the change
    // the board's telemetry every 5 samples.
    let text = std::fs::read_to_string(&rec).unwrap();
    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(lines.len() > 500, "{} lines", lines.len());
    for w in lines.windows(2) {
        assert_eq!(
            w[1]["seq"].as_u64().unwrap(),
            w[0]["seq"].as_u64().unwrap() + 1
        );
    }
    let telemetry: Vec<&Value> = lines.iter().filter(|l| l["kind"] == "telemetry").collect();
    for k in [
        "sample_index",
        "polarisation",
        "phase_rad",
        "amplitude_a",
        "locked",
        "t_host_s",
    ] {
        assert!(!telemetry[0][k].is_null(), "{k}: {}", telemetry[0]);
    }
    let step = |w: &[&Value]| {
        w[1]["sample_index"].as_u64().unwrap() - w[0]["sample_index"].as_u64().unwrap()
    };
    assert_eq!(step(&telemetry[..2]), 10);
    assert_eq!(step(&telemetry[telemetry.len() - 2..]), 5);
    assert!(lines.iter().any(|l| l["kind"] == "reply"));
}

#[test]
fn foreign_hosts_and_other_origins_are_refused() {
    let m = Monitor::start(&["--virtual", "--speed", "10"]);
    let a = m.connect_addr();
    let port = a.port();
    // The settings come from the board: wait until its link is up (on a busy machine the
    // virtual board takes a moment to start).
    m.wait_status(Duration::from_secs(60), |s| s["link"] == "live");
    let before = m.get("/api/settings");
    for host in [
        "evil.example",
        &format!("evil.example:{port}"),
        &format!("127.0.0.1:{}", port + 1),
    ] {
        let r = http(a, "GET", "/api/status", &[("Host", host)], None);
        assert_eq!(r.status, 403, "{host}: {}", r.body);
        assert!(
            r.body.contains("is not this monitor's address"),
            "{}",
            r.body
        );
        let r = http(a, "GET", "/", &[("Host", host)], None);
        assert_eq!(r.status, 403);
    }
    assert_eq!(
        http(a, "GET", "/api/status", &[], None).status,
        400,
        "no Host"
    );
    let local = format!("localhost:{port}");
    assert_eq!(
        http(a, "GET", "/api/status", &[("Host", &local)], None).status,
        200
    );

    let body = json!({"lock_periods": 6}).to_string();
    let post = |headers: &[(&str, &str)]| {
        let mut h = vec![("Host", local.as_str())];
        h.extend_from_slice(headers);
        http(a, "POST", "/api/settings", &h, Some(&body))
    };
    let json_ct = ("Content-Type", "application/json");
    for (headers, status) in [
        (vec![json_ct, ("Origin", "http://evil.example")], 403),
        (vec![json_ct, ("Origin", "null")], 403),
        (vec![json_ct, ("Sec-Fetch-Site", "cross-site")], 403),
        // What a form of another site can send without asking first.
        (vec![("Content-Type", "text/plain")], 415),
        (
            vec![("Content-Type", "application/x-www-form-urlencoded")],
            415,
        ),
    ] {
        let r = post(&headers);
        assert_eq!(r.status, status, "{headers:?}: {}", r.body);
        assert!(r.header("access-control-allow-origin").is_none());
    }
    let r = http(
        a,
        "POST",
        "/api/settings",
        &[
            ("Host", "evil.example"),
            json_ct,
            ("Origin", "http://evil.example"),
        ],
        Some(&body),
    );
    assert_eq!(r.status, 403);
    assert_eq!(m.get("/api/settings"), before, "nothing was changed");
    // The page's own origin may.
    let r = post(&[json_ct, ("Origin", &format!("http://{local}"))]);
    assert_eq!(r.status, 200, "{}", r.body);
}

#[test]
fn beyond_loopback_writes_need_the_token() {
    let m = Monitor::start(&["--virtual", "--speed", "10", "--listen", "0.0.0.0:0"]);
    let token = m
        .url
        .split_once("#token=")
        .map(|(_, t)| t.to_string())
        .unwrap_or_else(|| panic!("no token in {}", m.url));
    assert_eq!(token.len(), 32);
    m.wait_status(Duration::from_secs(60), |s| s["link"] == "live");
    let r = m.post("/api/settings", &json!({"lock_periods": 5}));
    assert_eq!(r.status, 401, "{}", r.body);
    assert!(r.body.contains("token"), "{}", r.body);
    let host = m.connect_addr().to_string();
    let origin = format!("http://{host}");
    let body = json!({"lock_periods": 5}).to_string();
    let with = |t: &str| {
        http(
            m.connect_addr(),
            "POST",
            "/api/settings",
            &[
                ("Host", &host),
                ("Origin", &origin),
                ("Content-Type", "application/json"),
                ("X-Echolock-Token", t),
            ],
            Some(&body),
        )
    };
    assert_eq!(with("0123456789abcdef0123456789abcdef").status, 401);
    assert_eq!(m.get("/api/settings")["lock_periods"], 2);
    let r = with(&token);
    assert_eq!(r.status, 200, "{}", r.body);
    assert_eq!(m.get("/api/settings")["lock_periods"], 5);
}

#[test]
fn a_killed_board_shows_disconnected_then_live_again() {
    let m = Monitor::start(&["--virtual", "--speed", "10"]);
    let s = m.wait_status(Duration::from_secs(60), |s| {
        s["link"] == "live" && s["frames"].as_u64() > Some(50)
    });
    let pid = s["virtual_board_pid"].as_u64().unwrap() as i32;
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), Signal::SIGKILL).unwrap();
    let down = m.wait_status(Duration::from_secs(5), |s| s["link"] == "disconnected");
    assert!(down["state"].is_null(), "{down}");
    // A new virtual board, found on its new pseudo-terminal.
    let up = m.wait_status(Duration::from_secs(30), |s| {
        s["link"] == "live"
            && s["connections"] == 2
            && s["virtual_board_pid"].as_u64() != Some(pid as u64)
    });
    let frames = up["frames"].as_u64().unwrap();
    m.wait_status(Duration::from_secs(10), |s| {
        s["frames"].as_u64().unwrap() > frames + 100
    });
    let (code, _) = m.stop(Signal::SIGTERM);
    assert_eq!(code, Some(0));
}

/// Issue 18: SIGTERM flushes the recording and exits 0; a board that stays away ends the
/// monitor with exit code 1, its recording kept.
#[test]
fn sigterm_flushes_and_a_board_that_stays_away_fails() {
    let d = tmp("gone");
    let rec = d.join("rec.jsonl");
    // An external virtual board: its pseudo-terminal goes away with it.
    let mut board = bin()
        .args(["board", "virtual", "--speed", "5"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(board.stdout.as_mut().unwrap())
        .read_line(&mut first)
        .unwrap();
    let pty = first.trim().strip_prefix("pty: ").unwrap().to_string();
    let m = Monitor::start(&[
        "--port",
        &pty,
        "--record",
        rec.to_str().unwrap(),
        "--give-up-after-s",
        "1.5",
    ]);
    m.wait_status(Duration::from_secs(30), |s| {
        s["recording_lines"].as_u64() > Some(200)
    });
    board.kill().unwrap();
    board.wait().unwrap();
    let mut child = m;
    let status = {
        let end = std::time::Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(s) = child.child.try_wait().unwrap() {
                break s;
            }
            assert!(
                std::time::Instant::now() < end,
                "the monitor did not give up"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    assert_eq!(status.code(), Some(1));
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut child.stdout, &mut rest).unwrap();
    assert!(rest.contains("frames"), "{rest}");
    let n = std::fs::read_to_string(&rec).unwrap().lines().count();
    assert!(n > 200, "{n} lines kept");

    // SIGTERM with a live board: every line written, exit 0.
    let rec2 = d.join("rec2.jsonl");
    let m = Monitor::recording(10, &rec2);
    let s = m.wait_status(Duration::from_secs(30), |s| {
        s["recording_lines"].as_u64() > Some(300)
    });
    assert!(s["recording"].as_bool().unwrap());
    let (code, summary) = m.stop(Signal::SIGTERM);
    assert_eq!(code, Some(0), "{summary}");
    let text = std::fs::read_to_string(&rec2).unwrap();
    assert!(text.ends_with('\n'));
    for l in text.lines() {
        serde_json::from_str::<Value>(l).unwrap();
    }
}

#[test]
fn recording_starts_and_stops_from_the_api() {
    let d = tmp("rec-api");
    let rec = d.join("r.jsonl");
    let m = Monitor::recording(10, &rec);
    m.wait_status(Duration::from_secs(30), |s| {
        s["recording_lines"].as_u64() > Some(50)
    });
    let r = m.post("/api/recording", &json!({"recording": false}));
    assert_eq!(r.status, 200, "{}", r.body);
    assert_eq!(r.json()["recording"], false);
    let n = std::fs::read_to_string(&rec).unwrap().lines().count();
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(
        std::fs::read_to_string(&rec).unwrap().lines().count(),
        n,
        "stopped"
    );
    let r = m.post("/api/recording", &json!({"recording": true}));
    assert_eq!(r.status, 200, "{}", r.body);
    assert_eq!(r.json()["recording_file"], rec.to_str().unwrap());
    m.wait_status(Duration::from_secs(10), |s| {
        s["recording_lines"].as_u64() > Some(n as u64 + 50)
    });
    let r = m.post("/api/recording", &json!({"on": 1}));
    assert_eq!(r.status, 400);
    let (code, _) = m.stop(Signal::SIGINT);
    assert_eq!(code, Some(0));
    assert!(
        std::fs::read_to_string(&rec).unwrap().lines().count() > n + 50,
        "appended"
    );
}

#[test]
fn bad_arguments_are_refused_in_one_line() {
    let d = tmp("bad");
    let bad = d.join("bad.toml");
    std::fs::write(&bad, "[beam]\nenergy_mev = -3\n").unwrap();
    for (args, needle) in [
        (
            vec!["--virtual", "--listen", "nonsense"],
            "--listen = nonsense: must be ADDRESS:PORT",
        ),
        (
            vec!["--virtual", "--speed", "0"],
            "--speed = 0: must be in (0, 10000]",
        ),
        (vec!["--virtual", "--history-s", "-1"], "--history-s = -1"),
        (
            vec!["--port", "/dev/nonexistent-echolock"],
            "--port /dev/nonexistent-echolock",
        ),
        (
            vec!["--virtual", "--config", bad.to_str().unwrap()],
            "energy_mev` = -3",
        ),
        (
            vec!["--virtual", "--token", "short"],
            "--token = short: must be at least 8",
        ),
        (
            vec!["--port", "/dev/null", "--preset", "paper"],
            "give them with --virtual",
        ),
    ] {
        let out = bin().arg("monitor").args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    // Both or neither of --port and --virtual: clap's own message.
    let out = bin().arg("monitor").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    // A port already taken.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let out = bin()
        .args(["monitor", "--virtual", "--listen", &addr])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains(&format!("--listen {addr}")));
}
