//! The logger on a corrupted stream: bit errors at 10⁻³ per byte and inserted garbage, fed
//! through a pseudo-terminal. (A test binary of its own: the pseudo-terminal's master must
//! not leak into processes that other tests spawn, or its hang-up would never arrive.)
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{bin, children_under_1gb};

use echolock_board::wire::{Frame, Message, Telemetry};
use echolock_protocol::{MAX_WIRE_BYTES, encode};
use serde_json::Value;
use std::os::fd::AsRawFd;
use std::process::Stdio;
use std::time::{Duration, Instant};

/// xorshift64*.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn uniform(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A stream with bit errors at 10⁻³ per byte and inserted garbage, fed to the logger through
/// a pseudo-terminal: it writes exactly the intact frames, counts the damaged ones and the
/// gaps they leave.
#[test]
fn the_logger_drops_and_counts_corrupted_frames() {
    let d = std::env::temp_dir().join(format!("echolock-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let out = d.join("frames.jsonl");
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let name = serialport::SerialPort::name(&slave).unwrap();
    drop(slave);
    let fd = master.as_raw_fd();
    nix::fcntl::fcntl(
        fd,
        nix::fcntl::FcntlArg::F_SETFL(nix::fcntl::OFlag::O_NONBLOCK),
    )
    .unwrap();
    nix::fcntl::fcntl(
        fd,
        nix::fcntl::FcntlArg::F_SETFD(nix::fcntl::FdFlag::FD_CLOEXEC),
    )
    .unwrap();
    let log = bin()
        .args([
            "log",
            "--port",
            &name,
            "--out",
            out.to_str().unwrap(),
            "--json",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the logger has the port open (the master stops reading EIO).
    let t0 = Instant::now();
    let mut probe = [0u8; 16];
    while let Err(nix::errno::Errno::EIO) = nix::unistd::read(fd, &mut probe) {
        assert!(t0.elapsed() < Duration::from_secs(10));
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(300));

    let mut rng = Rng(42);
    let frames = 20_000u32;
    let mut damaged = vec![false; frames as usize];
    let mut stream = Vec::new();
    let mut wire = [0u8; MAX_WIRE_BYTES];
    for i in 0..frames {
        let f = Frame {
            seq: i,
            message: Message::Telemetry(Telemetry {
                sample_index: i * 10,
                polarisation: 0.3,
                ..Telemetry::default()
            }),
        };
        let n = encode(&f, &mut wire).unwrap();
        for &b in &wire[..n] {
            let mut b = b;
            if rng.uniform() < 1e-3 {
                b ^= 1 << (rng.next() % 8);
                damaged[i as usize] = true;
            }
            stream.push(b);
        }
        if rng.uniform() < 0.01 {
            for _ in 0..1 + rng.next() % 40 {
                stream.push(rng.next() as u8);
            }
        }
    }
    let mut sent = 0;
    while sent < stream.len() {
        match nix::unistd::write(fd, &stream[sent..(sent + 4096).min(stream.len())]) {
            Ok(n) => sent += n,
            Err(nix::errno::Errno::EAGAIN) => std::thread::sleep(Duration::from_millis(2)),
            Err(e) => panic!("{e}"),
        }
    }
    // Let the logger drain the pty (its file has every intact frame), then close it: the
    // logger ends with the link. Closing earlier would discard what it has not read.
    let intact = damaged.iter().filter(|d| !**d).count();
    let t1 = Instant::now();
    while t1.elapsed() < Duration::from_secs(30) {
        let n = std::fs::read_to_string(&out)
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if n >= intact {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(200));
    drop(master);
    let o = log.wait_with_output().unwrap();
    // The link closed under it: every frame kept, the summary printed, exit code 1.
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let summary: Value = serde_json::from_slice(&o.stdout).unwrap();
    let damaged_count = damaged.iter().filter(|d| **d).count() as u64;
    let runs = (0..frames as usize)
        .filter(|&i| damaged[i] && i + 1 < damaged.len() && !damaged[i + 1])
        .count() as u64;
    eprintln!("{summary}; {damaged_count} damaged frames in {runs} runs");
    assert!(damaged_count > 300);
    assert_eq!(
        summary["frames"].as_u64().unwrap(),
        frames as u64 - damaged_count
    );
    assert!(summary["crc_errors"].as_u64().unwrap() >= damaged_count);
    assert_eq!(summary["gaps"].as_u64().unwrap(), runs);
    assert_eq!(summary["missing_frames"].as_u64().unwrap(), damaged_count);
    let file: Vec<Value> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let seqs: Vec<u64> = file.iter().map(|v| v["seq"].as_u64().unwrap()).collect();
    let expect: Vec<u64> = (0..frames as u64)
        .filter(|&i| !damaged[i as usize])
        .collect();
    assert_eq!(seqs, expect, "exactly the intact frames, in order");
    children_under_1gb();
}
