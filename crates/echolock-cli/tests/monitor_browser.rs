//! The monitor's page in a real browser: headless Chromium driven by chromedriver
//! (WebDriver), against `echolock monitor --virtual`. The page must show a locked |P|
//! within 5 % of the truth; a setting changed on the page must reach the virtual board (read
//! back by `/api/settings` and seen in the board's telemetry); a bad value must be refused on
//! the page with its reason and change nothing; the board killed must show as disconnected,
//! then live again when the monitor has started a new one.
//!
//! Without chromium and chromedriver (`scripts/test` installs Debian's `chromium` and
//! `chromium-driver`) the test is skipped with a message, except in CI (`CI` or
//! `ECHOLOCK_REQUIRE_BROWSER` set), where that is a failure. `ECHOLOCK_SCREENSHOT=FILE`
//! saves a PNG of the page once it is locked (the README's).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
mod monitor_support;

use common::tmp;
use monitor_support::{Driver, Monitor, browser_required};
use nix::sys::signal::Signal;
use serde_json::Value;
use std::time::Duration;

/// |P| of the default virtual instrument: beam 0.6 × sample 0.597.
const TRUE_POLARISATION: f64 = 0.6 * 0.597;

fn number(text: &str) -> Option<f64> {
    text.split_whitespace().next()?.parse().ok()
}

#[test]
fn the_page_in_a_browser() {
    let driver = match Driver::start() {
        Ok(d) => d,
        Err(why) if browser_required() => {
            panic!("browser test required (CI / ECHOLOCK_REQUIRE_BROWSER) but {why}")
        }
        Err(why) => {
            // Past the test harness's capture (it takes only `eprintln!`), so that the skip
            // is seen in a plain `cargo test`.
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "\n!!!! SKIPPED: the monitor's browser test: {why}.\n!!!! Run scripts/test (it installs Debian's chromium and chromium-driver).\n"
            );
            echolock_testdata::record_skip(&format!(
                "SKIPPED the monitor's browser test: {why} (scripts/test installs chromium and chromium-driver)"
            ));
            return;
        }
    };
    let d = tmp("browser");
    let rec = d.join("rec.jsonl");
    let m = Monitor::recording(5, &rec);
    driver.goto(&m.url);

    // Locked, |P| within 5 % of the truth, on the page.
    let long = Duration::from_secs(60);
    driver.wait_text("#lock-state", long, |t| t == "locked");
    driver.wait_text("#link-state", long, |t| t == "live");
    let p = driver.wait_text("#polarisation", long, |t| {
        number(t).is_some_and(|p| (p / TRUE_POLARISATION - 1.0).abs() < 0.05)
    });
    eprintln!("page: |P| = {p} (truth {TRUE_POLARISATION:.4})");
    assert!(number(&driver.text("#phase")).is_some());
    assert!(driver.text("#amplitude").ends_with(" A") || driver.text("#amplitude").contains(" A "));
    assert_eq!(driver.text("#gaps"), "0");
    // The settings panel filled from the board.
    driver.wait_text("#settings", long, |t| t.contains("sawtooth_frequency_hz"));
    let field = |key: &str| {
        driver
            .script(&format!(
                "return document.getElementById('setting-{key}').value"
            ))
            .as_str()
            .unwrap()
            .to_string()
    };
    assert_eq!(field("telemetry_every_samples"), "10");
    // The plots have drawn something: pixels that are not blank.
    std::thread::sleep(Duration::from_millis(1500));
    let inked = driver.script(
        "const c = document.getElementById('plot-polarisation');\
         const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;\
         let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;",
    );
    assert!(inked.as_u64().unwrap() > 500, "plot pixels: {inked}");
    if let Some(path) = std::env::var_os("ECHOLOCK_SCREENSHOT") {
        std::fs::write(&path, driver.screenshot()).unwrap();
        eprintln!("screenshot: {}", std::path::Path::new(&path).display());
    }

    // A change on the page reaches the board: read back, and its telemetry now comes every
    // 5 samples.
    driver.fill("#setting-telemetry_every_samples", "5");
    driver.click("#apply");
    let msg = driver.wait_text("#settings-message", long, |t| {
        t.starts_with("applied") || t.contains("refused")
    });
    assert!(msg.contains("telemetry_every_samples = 5"), "{msg}");
    assert_eq!(m.get("/api/settings")["telemetry_every_samples"], 5);
    assert_eq!(field("telemetry_every_samples"), "5");
    let before = m.get("/api/settings");

    // A bad value is refused on the page with its reason; nothing changes (not even the
    // valid change beside it).
    driver.fill("#setting-centre_offset_rel", "0.2");
    driver.fill("#setting-acquisition_bandwidth_hz", "3");
    driver.click("#apply");
    let msg = driver.wait_text("#settings-message", long, |t| {
        t.contains("nothing was changed")
    });
    assert!(
        msg.contains("`acquisition_bandwidth_hz` = 3") && msg.contains("unstable"),
        "{msg}"
    );
    let refused_row = driver.script(
        "return document.getElementById('row-acquisition_bandwidth_hz').classList.contains('refused')",
    );
    assert_eq!(refused_row, Value::Bool(true));
    assert_eq!(
        m.get("/api/settings"),
        before,
        "the refusal changed nothing"
    );
    // Refused before it reaches the board: a word where a number goes.
    driver.fill("#setting-centre_offset_rel", "0.25");
    driver.fill("#setting-acquisition_bandwidth_hz", "0.5");
    driver.fill("#setting-lock_periods", "two");
    driver.click("#apply");
    let msg = driver.wait_text("#settings-message", long, |t| {
        t.contains("`lock_periods` = two")
    });
    assert!(msg.contains("must be"), "{msg}");
    assert_eq!(
        m.get("/api/settings"),
        before,
        "the refusal changed nothing"
    );
    driver.click("#reload");
    driver.wait_text("#settings-message", long, str::is_empty);

    // The board killed: disconnected on the page, then live again.
    let pid = m.get("/api/status")["virtual_board_pid"].as_u64().unwrap() as i32;
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), Signal::SIGKILL).unwrap();
    driver.wait_text("#link-state", Duration::from_secs(10), |t| {
        t == "disconnected"
    });
    assert_eq!(driver.text("#lock-state"), "disconnected");
    driver.wait_text("#link-state", long, |t| t == "live");
    let frames = number(&driver.text("#frames")).unwrap();
    driver.wait_text("#frames", long, |t| {
        number(t).is_some_and(|n| n > frames + 100.0)
    });
    driver.wait_text("#connections", long, |t| t == "2");

    let (code, summary) = m.stop(Signal::SIGINT);
    assert_eq!(code, Some(0), "{summary}");

    // The board's own telemetry: every 10 samples at first, every 5 after the change.
    let text = std::fs::read_to_string(&rec).unwrap();
    let t: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|l| l["kind"] == "telemetry")
        .collect();
    let steps: Vec<u64> = t
        .windows(2)
        .filter_map(|w| {
            w[1]["sample_index"]
                .as_u64()?
                .checked_sub(w[0]["sample_index"].as_u64()?)
        })
        .collect();
    let first5 = steps
        .iter()
        .position(|&s| s == 5)
        .expect("no telemetry every 5 samples");
    assert!(steps[..first5].iter().filter(|&&s| s == 10).count() > 100);
    assert!(steps[first5..].iter().filter(|&&s| s == 5).count() > 100);
}
