//! What the monitor knows, shared between the link thread (which writes it) and the web
//! server (which reads it): the link's state and counts, the last telemetry, the decimated
//! history the plots draw, and the recording.

use crate::link::LinkStats;
use echolock_board::wire::Telemetry;
use serde_json::{Value, json};
use std::collections::VecDeque;
use std::sync::{Mutex, MutexGuard};
use std::time::Instant;

/// Where the link thread finds the virtual board: its current pseudo-terminal, `None`
/// while a new one starts.
pub type BoardPath = std::sync::Arc<Mutex<Option<String>>>;

/// Width of one history bin (s of host time): the plots' resolution. At 1 kHz telemetry a
/// bin averages 100 frames.
pub const BIN_S: f64 = 0.1;

/// The link to the board, as the page shows it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkState {
    /// Waiting for the port (the virtual board is starting, or the port cannot be opened).
    Disconnected,
    /// The port is open and frames arrive.
    Live,
    /// The port is open but no frame came for [`SILENT_AFTER_S`].
    Silent,
}

/// A port open this long without a frame is shown as silent (s).
pub const SILENT_AFTER_S: f64 = 2.0;

impl LinkState {
    /// The word the page and `/api/status` show.
    pub fn word(self) -> &'static str {
        match self {
            LinkState::Disconnected => "disconnected",
            LinkState::Live => "live",
            LinkState::Silent => "silent",
        }
    }
}

/// The loop's state in telemetry `t`: `holding`, `locked` or `acquiring`.
pub fn lock_word(t: &Telemetry) -> &'static str {
    if t.holding {
        "holding"
    } else if t.locked {
        "locked"
    } else {
        "acquiring"
    }
}

/// One bin of the history: means over the telemetry frames that arrived in it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bin {
    /// Host time of the bin's start (s since the monitor started).
    pub t_s: f64,
    /// Mean |P|.
    pub polarisation: f64,
    /// Circular mean of δ (rad, in (−π, π]).
    pub phase_rad: f64,
    /// Mean sawtooth amplitude (A).
    pub amplitude_a: f64,
    /// The loop's state at the bin's last frame: 0 acquiring, 1 locked, 2 holding.
    pub state: u8,
}

impl Bin {
    /// As the page takes it: `[t_s, |P|, δ, A, state]`.
    pub fn json(&self) -> Value {
        let r = |x: f64, scale: f64| {
            if x.is_finite() {
                json!((x * scale).round() / scale)
            } else {
                Value::Null
            }
        };
        json!([
            r(self.t_s, 1e3),
            r(self.polarisation, 1e7),
            r(self.phase_rad, 1e7),
            r(self.amplitude_a, 1e7),
            self.state
        ])
    }
}

/// Sums of the bin being filled.
#[derive(Clone, Copy, Debug, Default)]
struct Accumulator {
    index: i64,
    n: u32,
    polarisation: f64,
    phase_cos: f64,
    phase_sin: f64,
    amplitude_a: f64,
    state: u8,
}

/// The decimated history: at most `capacity` bins of [`BIN_S`], oldest first, each with a
/// number that keeps counting (so that a reader can ask for what came after the last bin
/// it has).
#[derive(Debug)]
pub struct History {
    bins: VecDeque<Bin>,
    /// Number of the first bin in `bins`.
    first: u64,
    capacity: usize,
    current: Option<Accumulator>,
}

impl History {
    /// A history of at most `capacity` bins.
    pub fn new(capacity: usize) -> Self {
        History {
            bins: VecDeque::with_capacity(capacity.min(1 << 16)),
            first: 0,
            capacity: capacity.max(1),
            current: None,
        }
    }

    /// Account for telemetry `t` received at host time `t_s`.
    pub fn push(&mut self, t_s: f64, t: &Telemetry) {
        let index = (t_s / BIN_S).floor() as i64;
        if self.current.is_some_and(|c| c.index != index) {
            self.close();
        }
        let c = self.current.get_or_insert(Accumulator {
            index,
            ..Accumulator::default()
        });
        // Frames before the first valid period carry NaN; they do not enter the means.
        if !(t.polarisation.is_finite() && t.phase_rad.is_finite() && t.amplitude_a.is_finite()) {
            return;
        }
        c.n += 1;
        c.polarisation += f64::from(t.polarisation);
        c.phase_cos += f64::from(t.phase_rad).cos();
        c.phase_sin += f64::from(t.phase_rad).sin();
        c.amplitude_a += f64::from(t.amplitude_a);
        c.state = if t.holding {
            2
        } else if t.locked {
            1
        } else {
            0
        };
    }

    /// Close the bin being filled (when its time is over, or the link went down).
    pub fn close(&mut self) {
        let Some(c) = self.current.take() else { return };
        if c.n == 0 {
            return;
        }
        let n = f64::from(c.n);
        if self.bins.len() == self.capacity {
            self.bins.pop_front();
            self.first += 1;
        }
        self.bins.push_back(Bin {
            t_s: c.index as f64 * BIN_S,
            polarisation: c.polarisation / n,
            phase_rad: c.phase_sin.atan2(c.phase_cos),
            amplitude_a: c.amplitude_a / n,
            state: c.state,
        });
    }

    /// Close the bin being filled if its time is over at host time `t_s` (no frame came to
    /// close it).
    pub fn tick(&mut self, t_s: f64) {
        if self
            .current
            .is_some_and(|c| c.index < (t_s / BIN_S).floor() as i64)
        {
            self.close();
        }
    }

    /// Number of the next bin to come (one past the last one closed).
    pub fn end(&self) -> u64 {
        self.first + self.bins.len() as u64
    }

    /// The bins numbered `from` and later (all that are still kept).
    pub fn since(&self, from: u64) -> impl Iterator<Item = &Bin> {
        let skip = from.saturating_sub(self.first) as usize;
        self.bins.iter().skip(skip)
    }
}

/// The recording, as the page shows it.
#[derive(Clone, Debug, Default)]
pub struct RecordingState {
    /// The file being written, if recording.
    pub path: Option<String>,
    /// Lines written to it (this recording).
    pub lines: u64,
    /// Why the last recording stopped on its own (a write error).
    pub error: Option<String>,
}

/// Everything the monitor knows.
#[derive(Debug)]
pub struct State {
    /// The link.
    pub link: LinkState,
    /// Why the link is down, or what it is waiting for.
    pub link_message: String,
    /// Counts over every connection.
    pub stats: LinkStats,
    /// Connections made to the board (1 after the first).
    pub connections: u64,
    /// The last telemetry.
    pub last: Option<Telemetry>,
    /// The board's sampling rate (Hz), from its settings, once read.
    pub sample_rate_hz: Option<f64>,
    /// Frames per second over the last second (host time).
    pub frame_rate_hz: f64,
    /// The decimated history.
    pub history: History,
    /// The recording.
    pub recording: RecordingState,
    /// The port of the board (or the virtual board's pseudo-terminal).
    pub port: Option<String>,
    /// The process of the virtual board, with `--virtual`.
    pub virtual_board_pid: Option<u32>,
    /// The board's greeting (`hello` or `pong`), as JSON.
    pub board: Option<Value>,
    /// When the monitor started (host time 0).
    pub started: Instant,
}

impl State {
    /// A monitor that has seen nothing yet, keeping `history_bins` bins.
    pub fn new(history_bins: usize) -> Self {
        State {
            link: LinkState::Disconnected,
            link_message: "connecting".into(),
            stats: LinkStats::default(),
            connections: 0,
            last: None,
            sample_rate_hz: None,
            frame_rate_hz: 0.0,
            history: History::new(history_bins),
            recording: RecordingState::default(),
            port: None,
            virtual_board_pid: None,
            board: None,
            started: Instant::now(),
        }
    }

    /// Host time now (s since the monitor started).
    pub fn now_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// `/api/status`: the last values, the link's health and the recording.
    pub fn status_json(&self) -> Value {
        let f = |x: f32| {
            if x.is_finite() { json!(x) } else { Value::Null }
        };
        let live = self.link == LinkState::Live;
        let t = self.last.as_ref();
        let t_s = match (t, self.sample_rate_hz) {
            (Some(t), Some(fs)) if fs > 0.0 => json!(f64::from(t.sample_index) / fs),
            _ => Value::Null,
        };
        // While acquiring, the acquisition detector's error ≈ −(a/a0 − 1) gives a/a0; once
        // tracking the telemetry (protocol v2) carries no estimate of a0 (its error is 0).
        let ratio = t
            .filter(|t| t.valid && t.error.is_finite() && t.error != 0.0)
            .map(|t| json!(1.0 - f64::from(t.error)))
            .unwrap_or(Value::Null);
        json!({
            "link": self.link.word(),
            "link_message": self.link_message,
            "port": self.port,
            "virtual_board_pid": self.virtual_board_pid,
            "board": self.board,
            "state": if live { t.map(lock_word) } else { None },
            "polarisation": t.map(|t| f(t.polarisation)),
            "phase_rad": t.map(|t| f(t.phase_rad)),
            "amplitude_a": t.map(|t| f(t.amplitude_a)),
            "amplitude_ratio": ratio,
            "locked": t.map(|t| t.locked),
            "holding": t.map(|t| t.holding),
            "valid": t.map(|t| t.valid),
            "periods": t.map(|t| t.periods),
            "sample_index": t.map(|t| t.sample_index),
            "t_s": t_s,
            "sample_rate_hz": self.sample_rate_hz,
            "frames": self.stats.frames,
            "frame_rate_hz": (self.frame_rate_hz * 10.0).round() / 10.0,
            "crc_errors": self.stats.crc_errors,
            "decode_errors": self.stats.decode_errors,
            "gaps": self.stats.gaps,
            "missing_frames": self.stats.missing_frames,
            "board_dropped_frames": t.map(|t| t.dropped_frames),
            "resets": self.stats.resets,
            "connections": self.connections,
            "recording": self.recording.path.is_some(),
            "recording_file": self.recording.path,
            "recording_lines": self.recording.lines,
            "recording_error": self.recording.error,
            "uptime_s": (self.now_s() * 1e3).round() / 1e3,
        })
    }
}

/// The state behind a lock that a panicking holder cannot poison for the others.
#[derive(Debug)]
pub struct Shared(Mutex<State>);

impl Shared {
    /// Share `state`.
    pub fn new(state: State) -> Self {
        Shared(Mutex::new(state))
    }

    /// The state, locked.
    pub fn lock(&self) -> MutexGuard<'_, State> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tel(p: f32, d: f32) -> Telemetry {
        Telemetry {
            polarisation: p,
            phase_rad: d,
            amplitude_a: 0.5,
            locked: true,
            ..Telemetry::default()
        }
    }

    #[test]
    fn bins_average_and_stay_bounded() {
        let mut h = History::new(3);
        // Two frames in bin 0, δ on both sides of ±π: the circular mean is π.
        h.push(0.01, &tel(0.3, 3.1));
        h.push(0.05, &tel(0.5, -3.1));
        h.push(0.15, &tel(0.1, 0.0));
        assert_eq!(h.since(0).count(), 1);
        let b = h.since(0).next().unwrap();
        assert!((b.polarisation - 0.4).abs() < 1e-6);
        assert!((b.phase_rad.abs() - std::f64::consts::PI).abs() < 1e-6);
        assert_eq!(b.state, 1);
        for k in 2..10 {
            h.push(k as f64 * BIN_S + 0.01, &tel(0.2, 0.0));
        }
        h.tick(100.0);
        assert_eq!(h.since(0).count(), 3);
        assert_eq!(h.end(), 10);
        assert_eq!(h.since(8).count(), 2);
        assert_eq!(h.since(0).count(), 3);
        // NaN frames (before the first period) are left out of the means.
        let mut h = History::new(3);
        h.push(0.0, &tel(f32::NAN, 0.0));
        h.close();
        assert_eq!(h.end(), 0);
    }
}
