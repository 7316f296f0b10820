// The echolock monitor's page: live values and link health from the event stream
// (/api/events, ten events a second), plots of the decimated history on canvases, the
// board's settings (/api/settings, /api/keys) and the recording (/api/recording).
"use strict";

const BIN_S = 0.1;
const STATE_WORDS = ["acquiring", "locked", "holding"];
const COLOURS = { acquiring: "#c27c0e", locked: "#1f8a4c", holding: "#3b6fd1" };
// The token the monitor printed in its URL (#token=…), needed for changes when it listens
// beyond this machine.
const HASH = new URLSearchParams(location.hash.slice(1));
const TOKEN = HASH.get("token") || "";

let bins = [];        // [t_s, |P|, δ, A, state], host time, oldest first
let status = null;    // the last /api/status
let dirty = true;     // the plots need drawing
let keys = null;      // the board's keys, from /api/keys

const $ = (id) => document.getElementById(id);
const fixed = (x, n) => (x === null || x === undefined || !isFinite(x) ? "–" : Number(x).toFixed(n));

function setBadge(el, word) {
  el.textContent = word;
  el.className = "badge " + word;
}

function showStatus(s) {
  status = s;
  setBadge($("link-state"), s.link);
  setBadge($("lock-state"), s.link === "live" && s.state ? s.state : s.link === "live" ? "–" : "disconnected");
  $("polarisation").textContent = fixed(s.polarisation, 4);
  $("phase").textContent = fixed(s.phase_rad, 4);
  const ratio = s.amplitude_ratio === null ? "" : " · a/a0 " + fixed(s.amplitude_ratio, 4);
  $("amplitude").textContent = s.amplitude_a === null ? "–" : fixed(s.amplitude_a, 4) + " A" + ratio;
  $("periods").textContent = s.periods === null ? "–" : s.periods;
  $("board-time").textContent = fixed(s.t_s, 1);
  $("frames").textContent = s.frames;
  $("frame-rate").textContent = fixed(s.frame_rate_hz, 0);
  $("crc-errors").textContent = s.crc_errors;
  $("gaps").textContent = s.gaps;
  $("missing-frames").textContent = s.missing_frames;
  $("board-dropped").textContent = s.board_dropped_frames === null ? "–" : s.board_dropped_frames;
  $("connections").textContent = s.connections;
  $("port").textContent = s.port || "–";
  $("link-message").textContent = s.link === "live" ? "" : s.link_message;
  $("record").textContent = s.recording ? "stop recording" : "start recording";
  $("recording-state").textContent = s.recording
    ? `recording to ${s.recording_file} (${s.recording_lines} lines)`
    : s.recording_error ? `the recording stopped: ${s.recording_error}` : "not recording";
}

function connect() {
  const events = new EventSource("/api/events");
  events.onmessage = (e) => {
    const m = JSON.parse(e.data);
    if (m.full) bins = m.bins; else bins.push(...m.bins);
    const oldest = m.status.uptime_s - 600;
    let cut = 0;
    while (cut < bins.length && bins[cut][0] < oldest) cut++;
    if (cut) bins.splice(0, cut);
    showStatus(m.status);
    dirty = true;
  };
  events.onerror = () => {
    if (events.readyState !== EventSource.OPEN) setBadge($("link-state"), "unreachable");
  };
}

// One plot: column `col` of the bins over the last `window_s`, the line coloured by the
// loop's state, broken where bins are missing (the link was down).
function drawPlot(canvas, col, window_s, now_s) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  const left = 64, right = 8, top = 16, bottom = 18;
  const t0 = now_s - window_s;
  const shown = bins.filter((b) => b[0] >= t0 && b[col] !== null);
  let lo = Infinity, hi = -Infinity;
  for (const b of shown) { lo = Math.min(lo, b[col]); hi = Math.max(hi, b[col]); }
  if (!isFinite(lo)) { lo = 0; hi = 1; }
  const pad = Math.max((hi - lo) * 0.1, Math.abs(hi) * 1e-4, 1e-6);
  lo -= pad; hi += pad;
  const x = (t) => left + ((t - t0) / window_s) * (w - left - right);
  const y = (v) => top + (1 - (v - lo) / (hi - lo)) * (h - top - bottom);

  g.font = "11px system-ui, sans-serif";
  g.fillStyle = "#1d232b";
  g.fillText(canvas.dataset.title, left, 11);
  g.strokeStyle = "#e3e6ea";
  g.fillStyle = "#6b7480";
  g.lineWidth = 1;
  for (let i = 0; i <= 4; i++) {
    const v = lo + ((hi - lo) * i) / 4;
    const yy = Math.round(y(v)) + 0.5;
    g.beginPath(); g.moveTo(left, yy); g.lineTo(w - right, yy); g.stroke();
    g.fillText(v.toPrecision(4), 2, yy + 4);
  }
  for (let i = 0; i <= 5; i++) {
    const t = t0 + (window_s * i) / 5;
    const label = i === 5 ? "now" : `−${((window_s * (5 - i)) / 5 / 60).toFixed(window_s < 300 ? 1 : 0)} min`;
    g.fillText(label, Math.min(x(t) - 12, w - 28), h - 4);
  }

  g.lineWidth = 1.5;
  let prev = null;
  for (const b of shown) {
    if (prev && b[0] - prev[0] < 3 * BIN_S + 1e-9) {
      g.strokeStyle = COLOURS[STATE_WORDS[b[4]]] || "#1d232b";
      g.beginPath();
      g.moveTo(x(prev[0]), y(prev[col]));
      g.lineTo(x(b[0]), y(b[col]));
      g.stroke();
    }
    prev = b;
  }
}

function draw() {
  if (dirty && status) {
    dirty = false;
    const window_s = Number($("window").value);
    for (const id of ["plot-polarisation", "plot-phase", "plot-amplitude"]) {
      const c = $(id);
      drawPlot(c, Number(c.dataset.column), window_s, status.uptime_s);
    }
  }
  requestAnimationFrame(draw);
}

// ---- settings ----

function message(text, kind) {
  const m = $("settings-message");
  m.textContent = text;
  m.className = kind;
}

async function api(path, body) {
  const init = body === undefined ? {} : {
    method: "POST",
    headers: { "Content-Type": "application/json", "X-Echolock-Token": TOKEN },
    body: JSON.stringify(body),
  };
  const r = await fetch(path, init);
  let v = null;
  try { v = await r.json(); } catch (_) { v = { error: `HTTP ${r.status}` }; }
  return { ok: r.ok, status: r.status, v };
}

function fillSettings(settings) {
  const body = $("settings").tBodies[0];
  if (!body.rows.length) {
    for (const k of keys) {
      const tr = body.insertRow();
      tr.id = "row-" + k.key;
      tr.title = k.doc + (k.allowed ? " — " + k.allowed : "") + (k.restarts ? " (a change restarts the method)" : "");
      const name = tr.insertCell(); name.className = "key"; name.textContent = k.key;
      const cell = tr.insertCell();
      let input;
      if (k.takes.includes(" | ")) {
        input = document.createElement("select");
        for (const word of k.takes.split(" | ")) {
          const o = document.createElement("option");
          o.value = o.textContent = word;
          input.appendChild(o);
        }
      } else {
        input = document.createElement("input");
        input.type = "text";
        input.spellcheck = false;
      }
      input.id = "setting-" + k.key;
      input.dataset.key = k.key;
      input.addEventListener("input", () => {
        input.classList.toggle("changed", input.value !== input.dataset.orig);
        tr.classList.remove("refused");
      });
      cell.appendChild(input);
      const unit = tr.insertCell(); unit.className = "unit"; unit.textContent = k.unit;
    }
  }
  for (const [key, value] of Object.entries(settings)) {
    const input = $("setting-" + key);
    if (!input) continue;
    input.value = input.dataset.orig = String(value);
    input.classList.remove("changed");
    input.closest("tr").classList.remove("refused");
  }
}

async function loadSettings() {
  if (!keys) {
    const k = await api("/api/keys");
    if (!k.ok) { message(k.v.error, "error"); return; }
    keys = k.v;
  }
  const s = await api("/api/settings");
  if (!s.ok) { message("cannot read the settings: " + s.v.error, "error"); return; }
  fillSettings(s.v);
}

async function applySettings(e) {
  e.preventDefault();
  const changes = {};
  for (const input of document.querySelectorAll("#settings [data-key]")) {
    if (input.value !== input.dataset.orig) changes[input.dataset.key] = input.value.trim();
  }
  if (!Object.keys(changes).length) { message("nothing changed", ""); return; }
  message("sending…", "");
  const r = await api("/api/settings", changes);
  if (r.ok) {
    fillSettings(r.v.settings);
    const what = Object.entries(changes).map(([k, v]) => `${k} = ${v}`).join(", ");
    message(`applied: ${what}${r.v.restarted ? " (the method restarted)" : ""}`, "ok");
  } else {
    message(r.v.error || `HTTP ${r.status}`, "error");
    if (r.v.key) {
      const row = $("row-" + r.v.key);
      if (row) row.classList.add("refused");
    }
  }
}

async function toggleRecording() {
  const r = await api("/api/recording", { recording: !(status && status.recording) });
  if (!r.ok) $("recording-state").textContent = r.v.error;
}

window.addEventListener("DOMContentLoaded", () => {
  // `#window=60` picks the plots' window (s) from the URL.
  if (HASH.get("window")) $("window").value = HASH.get("window");
  $("settings-form").addEventListener("submit", applySettings);
  $("reload").addEventListener("click", () => { message("", ""); loadSettings(); });
  $("record").addEventListener("click", toggleRecording);
  $("window").addEventListener("change", () => { dirty = true; });
  window.addEventListener("resize", () => { dirty = true; });
  connect();
  loadSettings();
  requestAnimationFrame(draw);
});
