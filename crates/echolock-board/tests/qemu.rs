//! The board logic on the chip's instruction set: the test vector built for
//! `thumbv6m-none-eabi` (`firmware/qemu-check`) runs on the Cortex-M0 that `qemu-system-arm
//! -machine microbit` emulates (with 32 kB of RAM), and its output must equal the host build's
//! bit for bit.
//!
//! The ELF comes from `ECHOLOCK_QEMU_ELF`, or from the firmware's build folder (`scripts/test`
//! builds it first). Without the ELF or the emulator the test is skipped with a message,
//! except in CI (`CI` or `ECHOLOCK_REQUIRE_QEMU` set), where that is a failure.
//!
//! With `--nocapture` it prints the per-sample cost measured by the emulator (SysTick under
//! `-icount`, calibrated against a loop of known length).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_board::vector::{NoClock, STANDARD_SAMPLES, run};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn required() -> bool {
    ["CI", "ECHOLOCK_REQUIRE_QEMU"].iter().any(|v| {
        std::env::var(v)
            .map(|s| !s.is_empty() && s != "0" && s != "false")
            .unwrap_or(false)
    })
}

fn skip(why: &str) {
    if required() {
        panic!("QEMU comparison required (CI / ECHOLOCK_REQUIRE_QEMU) but {why}");
    }
    echolock_testdata::record_skip(&format!(
        "SKIPPED QEMU comparison: {why} (run scripts/test, which installs and builds it)"
    ));
}

fn elf() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("ECHOLOCK_QEMU_ELF") {
        return Some(PathBuf::from(p));
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut candidates = vec![root.join("firmware/qemu-check/target")];
    if let Some(t) = std::env::var_os("CARGO_TARGET_DIR") {
        candidates.insert(0, PathBuf::from(t));
    }
    candidates
        .into_iter()
        .map(|t| t.join("thumbv6m-none-eabi/release/echolock-qemu-check"))
        .find(|p| p.exists())
}

/// Run the emulator with a deadline; standard output as text.
fn emulate(qemu: &str, elf: &Path) -> String {
    let mut child = Command::new(qemu)
        .args([
            "-machine",
            "microbit",
            // 32 kB of RAM instead of the nRF51822's 16 kB (see firmware/qemu-check/memory.x).
            "-global",
            "nrf51-soc.sram-size=32768",
            "-nographic",
            "-monitor",
            "none",
            "-semihosting-config",
            "enable=on,target=native",
            // One instruction = 2⁶ ns of virtual time: SysTick (16 MHz) counts instructions.
            "-icount",
            "shift=6",
            "-kernel",
        ])
        .arg(elf)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("qemu-system-arm starts");
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut out = String::new();
            child
                .stdout
                .take()
                .unwrap()
                .read_to_string(&mut out)
                .unwrap();
            let mut err = String::new();
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut err)
                .unwrap();
            assert!(
                status.success(),
                "qemu: {status}; stderr: {err}; stdout tail: {}",
                tail(&out)
            );
            return out;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("qemu did not finish within 120 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn tail(s: &str) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(5)..].join("\n")
}

fn field(line: &str, key: &str) -> f64 {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
        .unwrap_or_else(|| panic!("no {key} in {line}"))
        .parse()
        .unwrap()
}

#[test]
fn emulated_cortex_m0_matches_the_host_bit_for_bit() {
    let Some(elf) = elf() else {
        return skip(
            "the QEMU test binary is not built (cd firmware && cargo build --release --target thumbv6m-none-eabi)",
        );
    };
    let qemu = "qemu-system-arm";
    if Command::new(qemu).arg("--version").output().is_err() {
        return skip("qemu-system-arm is not installed (Debian package qemu-system-arm)");
    }

    let mut host = String::new();
    run(STANDARD_SAMPLES, &mut host, &mut NoClock).unwrap();
    let target = emulate(qemu, &elf);
    let vector: Vec<&str> = target
        .lines()
        .filter(|l| !l.starts_with("cost ") && !l.starts_with("calibration "))
        .collect();
    let expect: Vec<&str> = host.lines().collect();
    assert_eq!(
        vector.len(),
        expect.len(),
        "line count; target tail:\n{}",
        tail(&target)
    );
    for (i, (t, h)) in vector.iter().zip(&expect).enumerate() {
        assert_eq!(t, h, "line {i} differs (target vs host)");
    }
    // Not a trivial vector: it locked, held and ended with the accepted command's setting.
    assert!(expect.iter().any(|l| l.ends_with("L-V")));
    assert!(expect.iter().any(|l| l.contains('H')));

    let cost = target.lines().find(|l| l.starts_with("cost ")).unwrap();
    let cal = target
        .lines()
        .find(|l| l.starts_with("calibration "))
        .unwrap();
    let ticks_per_instruction = field(cal, "ticks") / field(cal, "instructions");
    assert!(
        (0.5..2.0).contains(&ticks_per_instruction),
        "SysTick does not count instructions under -icount: {cal}"
    );
    let per = |ticks: f64| ticks / ticks_per_instruction;
    let samples = field(cost, "samples");
    let mean = per(field(cost, "total_ticks") / samples);
    let telemetry = per(field(cost, "telemetry_ticks") / field(cost, "telemetry_samples"));
    let max = per(field(cost, "max_ticks"));
    let min = per(field(cost, "min_ticks"));
    let idle_calls = field(cost, "idle_calls");
    let idle_mean = per(field(cost, "idle_total_ticks") / idle_calls);
    let idle_max = per(field(cost, "idle_max_ticks"));
    eprintln!(
        "per-sample cost of Board::sample on ARMv6-M (instructions): mean {mean:.0}, min {min:.0}, \
         with a telemetry frame {telemetry:.0}, max {max:.0}; main-loop period work: {idle_calls} \
         calls, mean {idle_mean:.0}, max {idle_max:.0} ({cal})"
    );
    assert!(mean > min && max >= telemetry && telemetry > mean);
    // The vector's 100 periods, each processed once in the main loop.
    assert!((99.0..=101.0).contains(&idle_calls), "{cost}");
    // 2 kHz on the RP2040 (125 MHz): 62 500 cycles per sample. The worst interrupt, at two
    // cycles per instruction (ARMv6-M loads, branches and the soft-float calls; flash-cache
    // misses are not modelled), must leave half of that for the main loop and USB.
    let cycles_per_sample_2khz = 125e6 / 2000.0;
    assert!(
        2.0 * max < 0.5 * cycles_per_sample_2khz,
        "worst sample {max:.0} instructions: too slow for 2 kHz"
    );
    // The period's work runs in the main loop (here and in the firmware) while the sample
    // interrupt keeps running. At 2 kHz with the default 5 Hz sawtooth a period is 400
    // samples, 0.2 s = 25 M cycles, of which the interrupt takes 400 × its mean; the worst
    // period's work must fit in the rest with 30 % margin (two cycles per instruction). With
    // the model's sums in closed form (2026-12-18: mean 0.31 M, worst 0.35 M instructions;
    // before, 0.88 M and 11.5 M) it takes a few per cent of it, and sawtooth frequencies up to
    // the printed one fit too.
    let clock_hz = 125e6;
    let fs = 2000.0;
    let load = 2.0 * mean * fs / clock_hz;
    let fastest_sawtooth_hz = clock_hz * (1.0 - load) * 0.7 / (2.0 * idle_max);
    eprintln!(
        "at 2 kHz: sample interrupt {:.0} % of the core on average; a period's worst work fits \
         with 30 % margin for sawtooth frequencies up to {fastest_sawtooth_hz:.0} Hz",
        100.0 * load
    );
    assert!(
        fastest_sawtooth_hz >= 20.0,
        "period work mean {idle_mean:.0}, max {idle_max:.0} instructions: a 20 Hz sawtooth \
         at 2 kHz no longer fits"
    );
    // A guard against the period's work growing back.
    assert!(
        idle_max < 1.0e6 && idle_mean < 0.5e6,
        "period work mean {idle_mean:.0}, max {idle_max:.0} instructions"
    );
}
