//! The board logic as the host sees it through the wire: commands accepted whole or refused
//! whole, settings that survive a reset, telemetry numbered without gaps, and the hardware
//! path down to the DAC's I²C bytes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_board::mcp4725::{DEFAULT_ADDRESS, Mcp4725};
use echolock_board::store::StoreFailed;
use echolock_board::vector::{NoClock, STANDARD_SAMPLES, run, vector_hardware};
use echolock_board::wire::{Frame, FrameDecoder, Message, Outcome, Reply};
use echolock_board::*;
use echolock_protocol::{
    CRC, Change, Command, MAX_CHANGES, MAX_WIRE_BYTES, PROTOCOL_VERSION, SettingsSource, encode,
};
use embedded_hal_mock::eh1::i2c::{Mock, Transaction};
use proptest::prelude::*;

fn board(store: &mut MemoryStore) -> Board {
    Board::start(vector_hardware().unwrap(), store, &default_settings()).unwrap()
}

fn frames_out(board: &mut Board, decoder: &mut FrameDecoder) -> Vec<Frame> {
    let mut out = Vec::new();
    let mut buf = [0u8; 512];
    loop {
        let n = board.poll_output(&mut buf);
        if n == 0 {
            break;
        }
        for &b in &buf[..n] {
            if let Some(r) = decoder.push(b) {
                out.push(r.expect("the board sends intact frames"));
            }
        }
    }
    out
}

fn command(seq: u32, c: Command) -> Vec<u8> {
    let mut wire = [0u8; MAX_WIRE_BYTES];
    let n = encode(
        &Frame {
            seq,
            message: Message::Command(c),
        },
        &mut wire,
    )
    .unwrap();
    wire[..n].to_vec()
}

fn set(changes: &[(&str, &str)]) -> Command {
    Command::Set(
        changes
            .iter()
            .map(|(k, v)| {
                // An unknown name goes out as a position past the table's end.
                let i = echolock_board::settings::key_index(k).unwrap_or(200);
                Change::new(i, v).unwrap()
            })
            .collect(),
    )
}

fn replies(frames: &[Frame]) -> Vec<Reply> {
    frames
        .iter()
        .filter_map(|f| match &f.message {
            Message::Reply(r) => Some(r.clone()),
            _ => None,
        })
        .collect()
}

/// Samples `range`, reading the link after each one as the firmware's main loop does.
fn run_samples(b: &mut Board, d: &mut FrameDecoder, range: std::ops::Range<u32>) -> Vec<Frame> {
    let mut frames = Vec::new();
    for k in range {
        b.sample(Some(adc(k)));
        frames.extend(frames_out(b, d));
    }
    frames
}

/// A sine-ish detector signal: enough to keep the controller busy.
fn adc(k: u32) -> u16 {
    (1500.0 + 400.0 * ((k as f32) * 0.0314).cos()) as u16
}

#[test]
fn starts_with_hello_then_numbered_telemetry() {
    let mut store = MemoryStore::default();
    let mut b = board(&mut store);
    let mut d = FrameDecoder::new();
    let mut frames = frames_out(&mut b, &mut d);
    frames.extend(run_samples(&mut b, &mut d, 0..1000));
    assert!(matches!(&frames[0].message, Message::Hello(info)
        if info.settings_source == SettingsSource::Defaults && info.hardware == "vector"));
    assert_eq!(frames.len(), 1 + 1000 / 10);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.seq, i as u32);
    }
    let Message::Telemetry(t) = &frames[100].message else {
        panic!("telemetry expected")
    };
    assert_eq!(t.sample_index, 1000);
    assert_eq!(t.adc_code, adc(999));
    assert_eq!(t.method, Some(MethodKind::SpinRotator));
}

#[test]
fn accepted_settings_apply_together_are_stored_and_survive_a_reset() {
    let mut store = MemoryStore::default();
    let mut b = board(&mut store);
    let mut d = FrameDecoder::new();
    run_samples(&mut b, &mut d, 0..500);
    let before = *b.method();
    b.receive(
        &command(
            41,
            set(&[
                ("centre_offset_rel", "0.1"),
                ("tracking_bandwidth_hz", "0.02"),
                ("telemetry_every_samples", "5"),
            ]),
        ),
        &mut store,
    );
    let r = replies(&frames_out(&mut b, &mut d));
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].to_seq, 41);
    let Outcome::Applied {
        settings,
        restarted,
        stored,
    } = r[0].outcome
    else {
        panic!("{:?}", r[0])
    };
    assert!(!restarted && stored);
    assert_eq!(settings.controller.centre_offset_rel, 0.1);
    assert_eq!(settings.controller.tracking_bandwidth_hz, 0.02);
    assert_eq!(b.settings(), &settings);
    // Gains changed: the controller kept its state (amplitude, lock, averages).
    let (Method::SpinRotator(old), Method::SpinRotator(new)) = (before, *b.method());
    assert_eq!(old.state, new.state);
    assert_ne!(old.config, new.config);
    // A sampling change restarts it (at 4 Hz the acquisition's stability limit is
    // 4/(2π) = 0.64 Hz, below the default bandwidth: both change together).
    b.receive(
        &command(
            42,
            set(&[
                ("sawtooth_frequency_hz", "4"),
                ("acquisition_bandwidth_hz", "0.5"),
            ]),
        ),
        &mut store,
    );
    let r = replies(&frames_out(&mut b, &mut d));
    assert!(
        matches!(
            r[0].outcome,
            Outcome::Applied {
                restarted: true,
                ..
            }
        ),
        "{:?}",
        r[0]
    );
    assert_eq!(store.writes, 2);

    // Reset: the stored settings come back.
    let again = board(&mut store);
    assert_eq!(again.info().settings_source, SettingsSource::Stored);
    assert_eq!(again.settings().controller.sawtooth_frequency_hz, 4.0);
    assert_eq!(again.settings().controller.centre_offset_rel, 0.1);
    assert_eq!(again.settings().board.telemetry_every_samples, 5);

    // Restore defaults, stored too.
    let mut b = again;
    b.receive(&command(43, Command::RestoreDefaults), &mut store);
    let r = replies(&frames_out(&mut b, &mut d));
    assert!(matches!(
        r[0].outcome,
        Outcome::Applied { stored: true, .. }
    ));
    assert_eq!(b.settings(), &default_settings());
    assert_eq!(board(&mut store).settings(), &default_settings());
}

#[test]
fn a_damaged_or_invalid_stored_record_falls_back_to_defaults() {
    let mut store = MemoryStore::default();
    let mut b = board(&mut store);
    b.receive(
        &command(1, set(&[("centre_offset_rel", "0.2")])),
        &mut store,
    );
    store.bytes[20] ^= 0x40;
    let b = board(&mut store);
    assert_eq!(b.info().settings_source, SettingsSource::StoredInvalid);
    assert_eq!(b.settings(), &default_settings());
    // An intact record of settings this hardware refuses (e.g. written by another board).
    let mut bad = default_settings();
    bad.instrument.sample_rate_hz = 1e6;
    let (rec, n) = echolock_board::store::encode_record(&bad).unwrap();
    store.bytes.fill(0xFF);
    store.bytes[..n].copy_from_slice(&rec[..n]);
    let b = board(&mut store);
    assert_eq!(b.info().settings_source, SettingsSource::StoredInvalid);
    assert_eq!(b.settings(), &default_settings());
}

#[test]
fn a_failing_store_is_reported_but_the_change_applies() {
    let mut store = MemoryStore {
        fail_writes: true,
        ..MemoryStore::default()
    };
    let mut b = board(&mut store);
    let mut d = FrameDecoder::new();
    b.receive(
        &command(7, set(&[("centre_offset_rel", "0.2")])),
        &mut store,
    );
    let r = replies(&frames_out(&mut b, &mut d));
    assert!(matches!(
        r[0].outcome,
        Outcome::Applied { stored: false, .. }
    ));
    let _ = StoreFailed;
}

#[test]
fn get_ping_and_unknown_commands_are_answered() {
    let mut store = MemoryStore::default();
    let mut b = board(&mut store);
    let mut d = FrameDecoder::new();
    b.receive(&command(1, Command::Ping), &mut store);
    b.receive(&command(2, Command::GetSettings), &mut store);
    // An intact frame of message index 9 (unknown), seq 3.
    let mut raw = vec![PROTOCOL_VERSION, 3, 9];
    raw.extend_from_slice(&CRC.checksum(&raw).to_le_bytes());
    let mut wire = vec![0u8; 64];
    let n = echolock_protocol::cobs::encode(&raw, &mut wire[1..]).unwrap();
    wire.truncate(n + 2);
    wire[n + 1] = 0;
    b.receive(&wire, &mut store);
    // A command of index 99 (no such command): unknown as well.
    let mut raw = vec![PROTOCOL_VERSION, 4, 3, 99];
    raw.extend_from_slice(&CRC.checksum(&raw).to_le_bytes());
    let mut wire = vec![0u8; 64];
    let n = echolock_protocol::cobs::encode(&raw, &mut wire[1..]).unwrap();
    wire.truncate(n + 2);
    wire[n + 1] = 0;
    b.receive(&wire, &mut store);
    let r = replies(&frames_out(&mut b, &mut d));
    assert_eq!(r.len(), 4);
    assert!(matches!(&r[0].outcome, Outcome::Pong(i) if i.protocol_version == PROTOCOL_VERSION));
    assert!(matches!(&r[1].outcome, Outcome::Settings(s) if s == &default_settings()));
    for (reply, seq) in r[2..].iter().zip([3, 4]) {
        assert_eq!(reply.to_seq, seq);
        let Outcome::Refused(refusal) = &reply.outcome else {
            panic!("{reply:?}")
        };
        assert_eq!(refusal.key, "command");
        assert!(
            refusal.reason.contains("unknown command"),
            "{}",
            refusal.reason
        );
    }
    assert_eq!(b.settings(), &default_settings());
    assert_eq!(store.writes, 0);
}

#[test]
fn out_of_range_values_are_refused_by_name_with_the_limit() {
    // Changes, the key refused, words of the reason.
    type Case<'a> = (Vec<(&'a str, &'a str)>, &'a str, &'a str);
    let cases: Vec<Case> = vec![
        (
            vec![("acquisition_bandwidth_hz", "3")],
            "acquisition_bandwidth_hz",
            "unstable",
        ),
        (
            vec![("centre_offset_rel", "1.5")],
            "centre_offset_rel",
            "[0, 0.5]",
        ),
        (vec![("sample_rate_hz", "NaN")], "sample_rate_hz", "NaN"),
        (
            vec![("sample_rate_hz", "2e5")],
            "sample_rate_hz",
            "fastest rate",
        ),
        (vec![("lock_periods", "0")], "lock_periods", "[1, 10000]"),
        (vec![("lock_periods", "-1")], "lock_periods", "whole number"),
        (
            vec![("telemetry_every_samples", "0")],
            "telemetry_every_samples",
            "[1,",
        ),
        (vec![("max_amplitude_a", "5")], "max_amplitude_a", "DAC"),
        (vec![("method", "four-point")], "method", "not available"),
        (
            vec![("method", "lock-in")],
            "method",
            "spin-rotator | four-point",
        ),
        (vec![("background_v", "inf")], "background_v", "finite"),
        (
            vec![("averaging", "lowpass"), ("lowpass_time_constant_s", "-1")],
            "lowpass_time_constant_s",
            "> 0",
        ),
        // The first change alone is fine; together with the second it is refused whole.
        (
            vec![("centre_offset_rel", "0.2"), ("response_f1_hz", "-3")],
            "response_f1_hz",
            "> 0",
        ),
        (vec![("gain", "1")], "command", "key position 200"),
        (
            vec![("centre_offset_rel", "0.2"), ("centre_offset_rel", "0.3")],
            "centre_offset_rel",
            "twice",
        ),
        (vec![], "command", "without any setting"),
    ];
    for (changes, key, words) in cases {
        let mut store = MemoryStore::default();
        let mut b = board(&mut store);
        let mut d = FrameDecoder::new();
        b.receive(&command(9, set(&changes)), &mut store);
        let r = replies(&frames_out(&mut b, &mut d));
        let Outcome::Refused(refusal) = &r[0].outcome else {
            panic!("{changes:?} accepted")
        };
        assert_eq!(refusal.key, key, "{changes:?}: {}", refusal.reason);
        assert!(refusal.reason.contains(words), "{}", refusal.reason);
        assert_eq!(b.settings(), &default_settings());
        assert_eq!(store.writes, 0);
        if key == "acquisition_bandwidth_hz" || key == "max_amplitude_a" {
            assert!(refusal.limit.is_some());
        }
    }
}

/// A change of any key to a value that may or may not be of its type or in its range.
fn any_change() -> impl Strategy<Value = Change> {
    let x = prop_oneof![
        any::<f32>().prop_map(|x| format!("{x:?}")),
        (-2.0f32..2.0).prop_map(|x| format!("{x:?}")),
        (0.0f32..20_000.0).prop_map(|x| format!("{x:?}")),
        Just("NaN".to_string()),
        Just("inf".to_string()),
        (0u32..8).prop_map(|n| n.to_string()),
        Just("true".to_string()),
        Just("false".to_string()),
        Just("lowpass".to_string()),
        Just("paper".to_string()),
        Just("none".to_string()),
        Just("four-point".to_string()),
        "[a-z-]{0,10}",
    ];
    let n = keys().count();
    (0..n as u8, x).prop_map(|(k, v)| Change::new(k, &v[..v.len().min(16)]).unwrap())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any command either applies whole (and then the board runs the validated settings) or
    /// is refused with a key and a reason and changes nothing at all: the refused board and
    /// an untouched twin produce the same DAC codes and telemetry afterwards.
    #[test]
    fn a_command_applies_whole_or_changes_nothing(
        changes in proptest::collection::vec(any_change(), 1..=MAX_CHANGES),
        warmup in 0u32..800,
    ) {
        let mut store = MemoryStore::default();
        let mut b = board(&mut store);
        let mut d = FrameDecoder::new();
        run_samples(&mut b, &mut d, 0..warmup);
        let mut twin = b.clone();
        let mut twin_store = store.clone();
        let cmd = Command::Set(heapless::Vec::from_slice(&changes).unwrap());
        b.receive(&command(5, cmd), &mut store);
        let frames = frames_out(&mut b, &mut d);
        let r = replies(&frames);
        prop_assert_eq!(r.len(), 1);
        match &r[0].outcome {
            Outcome::Applied { settings, stored, .. } => {
                let mut expect = default_settings();
                for c in &changes {
                    expect.set_text(keys().nth(c.key as usize).unwrap().name, &c.value).unwrap();
                }
                prop_assert_eq!(settings, &expect);
                prop_assert_eq!(b.settings(), &expect);
                prop_assert!(*stored);
                prop_assert!(prepare(&expect, b.hardware()).is_ok());
            }
            Outcome::Refused(refusal) => {
                prop_assert!(keys().any(|k| k.name == refusal.key.as_str()) || refusal.key == "command");
                prop_assert!(refusal.reason.contains(refusal.key.as_str()), "{}", refusal.reason);
                prop_assert_eq!(b.settings(), twin.settings());
                prop_assert_eq!(b.method(), twin.method());
                prop_assert_eq!(store.writes, 0);
                let mut d2 = FrameDecoder::new();
                let _ = frames_out(&mut twin, &mut d2);
                for k in warmup..warmup + 400 {
                    prop_assert_eq!(b.sample(Some(adc(k))), twin.sample(Some(adc(k))));
                }
                let _ = &mut twin_store;
            }
            other => prop_assert!(false, "{:?}", other),
        }
    }
}

fn framed(payload: &[u8]) -> Vec<u8> {
    let mut raw = vec![PROTOCOL_VERSION];
    raw.extend_from_slice(payload);
    raw.extend_from_slice(&CRC.checksum(&raw).to_le_bytes());
    let mut wire = vec![0u8; echolock_protocol::cobs::max_encoded_len(raw.len()) + 2];
    let n = echolock_protocol::cobs::encode(&raw, &mut wire[1..]).unwrap();
    wire.truncate(n + 2);
    wire[n + 1] = 0;
    wire
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1024))]

    /// Whatever arrives on the link (noise, or intact frames of arbitrary content), the board
    /// never panics, answers only frames that carry a sequence number, and changes its
    /// settings only for a `Set` or `RestoreDefaults` it accepted.
    #[test]
    fn the_board_survives_any_input(
        noise in proptest::collection::vec(any::<u8>(), 0..600),
        payloads in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..80), 0..6),
    ) {
        let mut store = MemoryStore::default();
        let mut b = board(&mut store);
        let mut d = FrameDecoder::new();
        let _ = frames_out(&mut b, &mut d);
        let mut input = noise.clone();
        for p in &payloads {
            input.extend_from_slice(&framed(p));
        }
        b.receive(&input, &mut store);
        let r = replies(&frames_out(&mut b, &mut d));
        let applied = r.iter().any(|x| matches!(x.outcome, Outcome::Applied { .. }));
        if !applied {
            prop_assert_eq!(b.settings(), &default_settings());
            prop_assert_eq!(store.writes, 0);
        }
        prop_assert!(r.len() <= payloads.len() + 1);
        for k in 0..50 {
            b.sample(Some(adc(k)));
        }
    }
}

#[test]
fn a_full_link_drops_frames_and_the_gap_shows() {
    let mut store = MemoryStore::default();
    let mut b = board(&mut store);
    // Nobody reads for 30 s of samples: the buffer fills.
    for k in 0..30_000 {
        b.sample(Some(adc(k)));
    }
    assert!(b.dropped_frames() > 0);
    let mut d = FrameDecoder::new();
    let frames = frames_out(&mut b, &mut d);
    for k in 30_000..30_100 {
        b.sample(Some(adc(k)));
    }
    let later = frames_out(&mut b, &mut d);
    let last_kept = frames.last().unwrap().seq;
    let next = later.first().unwrap();
    assert_eq!(next.seq - last_kept - 1, b.dropped_frames());
    let Message::Telemetry(t) = &later.last().unwrap().message else {
        panic!()
    };
    assert_eq!(t.dropped_frames, b.dropped_frames());
}

struct FakeAdc(u32, bool);
impl DetectorInput for FakeAdc {
    type Error = ();
    fn read_code(&mut self) -> Result<u16, ()> {
        self.0 += 1;
        if self.1 { Err(()) } else { Ok(adc(self.0)) }
    }
}

#[test]
fn the_hardware_path_writes_the_dac_code_over_i2c() {
    let mut store = MemoryStore::default();
    let mut b = board(&mut store);
    let mut twin = b.clone();
    // The codes the board will produce, from its twin.
    let codes: Vec<u16> = (1..=3).map(|k| twin.sample(Some(adc(k)))).collect();
    let bytes = |c: u16| vec![(c >> 8) as u8, (c & 0xFF) as u8];
    let expectations: Vec<Transaction> = codes
        .iter()
        .map(|&c| Transaction::write(DEFAULT_ADDRESS, bytes(c)))
        .collect();
    let mut i2c = Mock::new(&expectations);
    let mut dac = Mcp4725::new(i2c.clone(), DEFAULT_ADDRESS);
    let mut a = FakeAdc(0, false);
    for _ in 0..3 {
        b.step_hardware(&mut a, &mut dac);
    }
    i2c.done();

    // A failed conversion and a failed write: both counted; the controller sees an invalid
    // sample and goes on.
    let code = twin.sample(None);
    let mut i2c = Mock::new(&[Transaction::write(DEFAULT_ADDRESS, bytes(code))
        .with_error(embedded_hal::i2c::ErrorKind::Bus)]);
    let mut dac = Mcp4725::new(i2c.clone(), DEFAULT_ADDRESS);
    let invalid_before = b.method().status().invalid_samples;
    b.step_hardware(&mut FakeAdc(0, true), &mut dac);
    i2c.done();
    assert_eq!(b.method().status().invalid_samples, invalid_before + 1);
    let mut d = FrameDecoder::new();
    for k in 0..10 {
        b.sample(Some(adc(k)));
    }
    let f = frames_out(&mut b, &mut d);
    let Message::Telemetry(t) = &f.last().unwrap().message else {
        panic!()
    };
    assert_eq!(
        t.hardware_errors, 2,
        "one failed conversion, one failed write"
    );
}

#[test]
fn the_vector_locks_holds_and_takes_commands() {
    let mut text = String::new();
    let cost = run(STANDARD_SAMPLES, &mut text, &mut NoClock).unwrap();
    assert_eq!(cost.samples, STANDARD_SAMPLES);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 100 + 1, "one line per period and the end line");
    assert!(
        lines[35].ends_with("L-V"),
        "locked before the beam changes: {}",
        lines[35]
    );
    assert!(
        lines[62].contains('H'),
        "holding without polarisation: {}",
        lines[62]
    );
    assert!(
        lines[99].contains('L'),
        "locked again at the end: {}",
        lines[99]
    );
    let end = lines[100];
    assert!(end.starts_with("end samples=20000"));
    // The accepted command set centre_offset_rel = 0.2; the refused one (0.01 with an unstable
    // bandwidth) changed nothing; two frames were not understood (the unknown command was
    // answered, the refusal counted nothing as damaged).
    assert!(
        end.contains(&format!("centre_offset_rel={:08x}", 0.2f32.to_bits())),
        "{end}"
    );
    assert!(end.contains("rx_errors=0"), "{end}");
}

/// Issue 18: with the output queue full of telemetry (telemetry every sample, nobody
/// reading), a command's reply still goes out: telemetry leaves room for it.
#[test]
fn a_reply_is_never_dropped_for_telemetry() {
    let mut store = MemoryStore::default();
    let mut b = board(&mut store);
    let mut d = FrameDecoder::new();
    b.receive(
        &command(7, set(&[("telemetry_every_samples", "1")])),
        &mut store,
    );
    let _ = frames_out(&mut b, &mut d);
    for round in 0..20u32 {
        for k in 0..5000 {
            b.sample(Some(adc(k)));
        }
        assert!(b.dropped_frames() > 0);
        b.receive(&command(100 + round, Command::GetSettings), &mut store);
        let r = replies(&frames_out(&mut b, &mut d));
        assert!(
            r.iter().any(|x| x.to_seq == 100 + round),
            "round {round}: no reply"
        );
    }
}

/// A crude closed loop for the period-work test: the detector follows the DAC code with
/// noise from a fixed-seed generator.
struct Loop {
    code: u16,
    rng: u32,
}

impl Loop {
    fn next(&mut self, dac: u16) -> Option<u16> {
        self.rng = self.rng.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        let noise = (self.rng >> 24) as i32 - 128;
        let x = 1600 + (dac as i32 - 2048) / 3 + noise / 8;
        self.code = x.clamp(0, 4095) as u16;
        // Now and then a failed conversion.
        if self.rng % 997 == 0 {
            None
        } else {
            Some(self.code)
        }
    }
}

/// A period's end processed on a copy away from the sample step ([`Board::period_work`]),
/// stepped with the samples taken meanwhile and handed back, gives the board, bit for bit, the
/// state of [`Board::idle`] called at the moment of the copy — whatever the delay; work that
/// comes too late (after the next period's end) or after new settings is refused.
#[test]
fn period_work_on_a_copy_is_the_same_as_idle_in_place() {
    let mut store_a = MemoryStore::default();
    let mut store_b = MemoryStore::default();
    let mut a = board(&mut store_a);
    let mut b = board(&mut store_b);
    let (mut la, mut lb) = (Loop { code: 0, rng: 7 }, Loop { code: 0, rng: 7 });
    let (mut ca, mut cb) = (Some(1600u16), Some(1600u16));
    let (mut da, mut db) = (FrameDecoder::synchronised(), FrameDecoder::synchronised());
    // The delays (samples) between the copy and the hand-back, in turn; 0 is "at once".
    let delays = [0usize, 1, 7, 33, 120, 3, 64];
    let mut pending: Option<(PeriodWork, Vec<Option<u16>>, usize)> = None;
    let mut used = 0;
    let mut refused = 0;
    let mut works = 0;
    for k in 0..20_000usize {
        let out_a = a.sample(ca);
        let out_b = b.sample(cb);
        assert_eq!(out_a, out_b, "DAC code at sample {k}");
        // B: take a period's end away, process it, replay, hand back after the delay.
        let mut due_now = false;
        if let Some((_, log, due)) = pending.as_mut() {
            log.push(cb);
            if *due == 0 {
                due_now = true;
            } else {
                *due -= 1;
            }
        } else if let Some(w) = b.period_work() {
            let delay = delays[works % delays.len()];
            works += 1;
            pending = Some((w, Vec::new(), delay));
            due_now = delay == 0;
        }
        if due_now {
            let (mut w, log, _) = pending.take().unwrap();
            w.method.idle();
            for c in &log {
                w.method.step(b.detector_volts(*c));
            }
            assert!(
                b.finish_period_work(w),
                "work handed back in time, sample {k}"
            );
            used += 1;
            // A: the same period's end, in place, at the same moment.
            assert!(a.idle());
        }
        assert_eq!(
            frames_out(&mut a, &mut da),
            frames_out(&mut b, &mut db),
            "frames after sample {k}"
        );
        ca = la.next(out_a);
        cb = lb.next(out_b);
    }
    assert!(used > 50, "{used} period ends processed on a copy");

    // Too late: the sample step processed the period itself; and stale after new settings.
    let mut store = MemoryStore::default();
    let mut c = board(&mut store);
    let mut l = Loop { code: 0, rng: 3 };
    let mut code = Some(1600);
    let mut work = None;
    for _ in 0..5_000 {
        let out = c.sample(code);
        code = l.next(out);
        if work.is_none() {
            work = c.period_work();
        }
    }
    let mut w = work.unwrap();
    w.method.idle();
    if !c.finish_period_work(w) {
        refused += 1;
    }
    let w = c.period_work().unwrap();
    let mut s = *c.settings();
    s.controller.lock_tolerance *= 1.5;
    assert!(!c.install(prepare(&s, c.hardware()).unwrap()));
    let mut w2 = w;
    w2.method.idle();
    if !c.finish_period_work(w2) {
        refused += 1;
    }
    assert_eq!(refused, 2, "late and stale work refused");
}
