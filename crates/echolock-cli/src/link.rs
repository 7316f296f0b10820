//! The host's end of the board link: opening a serial port (a real one or a pseudo-terminal),
//! sending a command and waiting for its reply, and frames as JSON (the logger's file format).

use crate::error::CliError;
use echolock_board::BoardSettings;
use echolock_board::wire::{Frame, FrameDecoder, Message, Outcome, Reply};
use echolock_protocol::{Command, DecodeError, MAX_WIRE_BYTES, SettingsSource, encode};
use serde_json::{Value, json};

use std::time::{Duration, Instant};

/// Default baud rate (USB CDC and pseudo-terminals ignore it; a UART needs it).
pub const DEFAULT_BAUD: u32 = 115_200;

/// Open `path` for the link: raw 8N1, exclusive, reads time out after 100 ms.
pub fn open(path: &str, baud: u32) -> Result<Box<dyn serialport::SerialPort>, CliError> {
    if baud == 0 {
        return Err(CliError::input("--baud = 0: must be a positive baud rate"));
    }
    serialport::new(path, baud)
        .timeout(Duration::from_millis(100))
        .open()
        .map_err(|e| {
            let hint = if e.to_string().contains("exclusive") {
                " (another program, e.g. `echolock log`, has it open)"
            } else {
                ""
            };
            CliError::input(format!("--port {path}: {e}{hint}"))
        })
}

/// Send `command` as frame `seq` and wait up to `timeout` for the board's reply to it
/// (telemetry in between is skipped).
pub fn request(
    port: &mut dyn serialport::SerialPort,
    seq: u32,
    command: Command,
    timeout: Duration,
) -> Result<Reply, CliError> {
    let _ = port.clear(serialport::ClearBuffer::Input);
    let mut wire = [0u8; MAX_WIRE_BYTES];
    let n = encode_command(seq, command, &mut wire)?;
    port.write_all(&wire[..n])
        .and_then(|_| port.flush())
        .map_err(|e| CliError::failure(format!("writing to the board: {e}")))?;
    let mut decoder = FrameDecoder::new();
    let deadline = Instant::now() + timeout;
    // Large reads: with telemetry every sample the reply may come behind a megabyte of it.
    let mut buf = [0u8; 1 << 16];
    while Instant::now() < deadline {
        let n = match port.read(&mut buf) {
            Ok(0) => return Err(CliError::failure("the board closed the link")),
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
            Err(e) => return Err(CliError::failure(format!("reading from the board: {e}"))),
        };
        for &b in &buf[..n] {
            if let Some(Ok(Frame {
                message: Message::Reply(r),
                ..
            })) = decoder.push(b)
                && r.to_seq == seq
            {
                return Ok(r);
            }
        }
    }
    Err(CliError::failure(format!(
        "no answer from the board within {:.1} s",
        timeout.as_secs_f64()
    )))
}

/// `command` as frame `seq` on the wire (in `wire`); returns its length in bytes.
pub fn encode_command(
    seq: u32,
    command: Command,
    wire: &mut [u8; MAX_WIRE_BYTES],
) -> Result<usize, CliError> {
    encode(
        &Frame {
            seq,
            message: Message::Command(command),
        },
        wire,
    )
    .map_err(|_| CliError::input("the command does not fit in one frame"))
}

/// A sequence number for a host command that an earlier session is unlikely to have used.
pub fn fresh_seq() -> u32 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos() ^ d.as_secs() as u32)
        .unwrap_or(0);
    t ^ std::process::id().rotate_left(16)
}

fn f(x: f32) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

fn source(s: SettingsSource) -> &'static str {
    match s {
        SettingsSource::Stored => "stored",
        SettingsSource::Defaults => "defaults",
        SettingsSource::StoredInvalid => "stored-invalid",
    }
}

/// The settings as a flat JSON object, key = value as `board set` takes them.
pub fn settings_json(s: &BoardSettings) -> Value {
    let mut m = serde_json::Map::new();
    for k in echolock_board::keys() {
        let mut text = String::new();
        if s.write_text(k.name, &mut text).is_none() {
            continue;
        }
        let v = match (text.parse::<i64>(), text.parse::<f64>()) {
            (Ok(n), _) => json!(n),
            (_, Ok(x)) if x.is_finite() => json!(x),
            _ => match text.as_str() {
                "true" => json!(true),
                "false" => json!(false),
                _ => json!(text),
            },
        };
        m.insert(k.name.to_string(), v);
    }
    Value::Object(m)
}

/// An outcome as JSON.
pub fn outcome_json(o: &Outcome) -> Value {
    match o {
        Outcome::Pong(i) => json!({"outcome": "pong", "firmware": i.firmware.as_str(),
            "hardware": i.hardware.as_str(), "protocol_version": i.protocol_version,
            "settings_source": source(i.settings_source)}),
        Outcome::Settings(s) => json!({"outcome": "settings", "settings": settings_json(s)}),
        Outcome::Applied {
            settings,
            restarted,
            stored,
        } => json!({"outcome": "applied", "restarted": restarted, "stored": stored,
            "settings": settings_json(settings)}),
        Outcome::Refused(r) => json!({"outcome": "refused", "key": r.key.as_str(),
            "reason": r.reason.as_str(), "limit": r.limit.map(f)}),
    }
}

/// One frame as a JSON object (one line of the logger's file).
pub fn frame_json(frame: &Frame, t_host_s: f64) -> Value {
    let mut v = match &frame.message {
        Message::Telemetry(t) => json!({
            "kind": "telemetry",
            "sample_index": t.sample_index,
            "adc_code": t.adc_code,
            "dac_code": t.dac_code,
            "method": t.method.map(|m| m.word()),
            "amplitude_a": f(t.amplitude_a),
            "error": f(t.error),
            "polarisation": f(t.polarisation),
            "phase_rad": f(t.phase_rad),
            "offset_v": f(t.offset_v),
            "locked": t.locked,
            "holding": t.holding,
            "valid": t.valid,
            "periods": t.periods,
            "invalid_samples": t.invalid_samples,
            "overruns": t.overruns,
            "hardware_errors": t.hardware_errors,
            "dropped_frames": t.dropped_frames,
        }),
        Message::Hello(i) => json!({"kind": "hello", "firmware": i.firmware.as_str(),
            "hardware": i.hardware.as_str(), "protocol_version": i.protocol_version,
            "settings_source": source(i.settings_source)}),
        Message::Reply(r) => {
            let mut o = outcome_json(&r.outcome);
            o["kind"] = json!("reply");
            o["to_seq"] = json!(r.to_seq);
            o
        }
        Message::Command(_) => json!({"kind": "command"}),
    };
    v["seq"] = json!(frame.seq);
    v["t_host_s"] = json!((t_host_s * 1e6).round() / 1e6);
    v
}

/// Counts of what a receiver saw on the link.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames accepted.
    pub frames: u64,
    /// Blocks dropped as corrupted (CRC mismatch, bad COBS, wrong length).
    pub crc_errors: u64,
    /// Intact frames not understood (another protocol version, unknown message).
    pub decode_errors: u64,
    /// Discontinuities in the board's sequence numbers.
    pub gaps: u64,
    /// Frames missing in those gaps.
    pub missing_frames: u64,
    /// Board resets seen (a `Hello` restarting the sequence).
    pub resets: u64,
    last_seq: Option<u32>,
}

impl LinkStats {
    /// A new connection to the board: the next frame's number is not compared with the
    /// last one of the previous connection (the counts go on).
    pub fn new_session(&mut self) {
        self.last_seq = None;
    }

    /// Account for one decoder result.
    pub fn note(&mut self, r: &Result<Frame, DecodeError>) {
        match r {
            Ok(f) => {
                self.frames += 1;
                let restart = matches!(f.message, Message::Hello(_));
                match self.last_seq {
                    Some(last) if restart && f.seq != last.wrapping_add(1) => self.resets += 1,
                    Some(_) if restart => {}
                    Some(last) => {
                        let expected = last.wrapping_add(1);
                        if f.seq != expected {
                            self.gaps += 1;
                            self.missing_frames += f.seq.wrapping_sub(expected) as u64;
                        }
                    }
                    None => {}
                }
                self.last_seq = Some(f.seq);
            }
            Err(DecodeError::Unsynchronised) => {}
            Err(e) if e.is_corruption() => self.crc_errors += 1,
            Err(_) => self.decode_errors += 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use echolock_board::wire::Telemetry;

    fn tel(seq: u32) -> Result<Frame, DecodeError> {
        Ok(Frame {
            seq,
            message: Message::Telemetry(Telemetry::default()),
        })
    }

    #[test]
    fn gaps_and_errors_are_counted() {
        let mut s = LinkStats::default();
        for r in [
            Err(DecodeError::Unsynchronised),
            tel(7),
            tel(8),
            Err(DecodeError::Crc),
            tel(10),
            Err(DecodeError::Version(3)),
            tel(11),
            tel(15),
        ] {
            s.note(&r);
        }
        assert_eq!(s.frames, 5);
        assert_eq!(s.crc_errors, 1);
        assert_eq!(s.decode_errors, 1);
        assert_eq!(s.gaps, 2);
        assert_eq!(s.missing_frames, 1 + 3);
        let v = frame_json(&tel(3).unwrap(), 1.5);
        assert_eq!(v["kind"], "telemetry");
        assert_eq!(v["seq"], 3);
    }
}
