#!/usr/bin/env bash
# Issue 17 benchmark: ten clients on `echolock monitor --virtual` for ten minutes of board
# time with telemetry every sample (1 kHz), at SPEED× real time (default 10: 10 000 frames
# per second through the pseudo-terminal): no gap, nothing dropped by the board, every
# client served ten events a second, the monitor's memory flat. See bench/monitor_clients.py.
#
#   CLIENTS=10 BOARD_S=600 SPEED=10 HISTORY_S=600 bench/monitor.sh
#   BIN=target/debug/echolock bench/monitor.sh     # another build (default: release)
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${BIN:-}" ]; then
    cargo build --release --quiet -p echolock-cli
    BIN="${CARGO_TARGET_DIR:-target}/release/echolock"
fi
python3 bench/monitor_clients.py "$BIN" --clients "${CLIENTS:-10}" \
    --board-s "${BOARD_S:-600}" --speed "${SPEED:-10}" --history-s "${HISTORY_S:-600}" > /tmp/echolock-bench-monitor.json || status=$?
python3 - /tmp/echolock-bench-monitor.json <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"{s['clients']} clients, {s['board_s']:.0f} s of board time at 1 kHz telemetry in {s['wall_s']:.0f} s "
      f"(--speed {s['speed']:g}, --history-s {s['history_s']:g}): {s['frames']} frames ({s['frames_expected']} expected, "
      f"{s['frames_per_wall_s']} per second), gaps {s['gaps']}, missing {s['missing_frames']}, "
      f"CRC errors {s['crc_errors']}, dropped by the board {s['board_dropped_frames']}; "
      f"recording {s['recorded_lines']} lines")
a, b = s["monitor_rss_kb_first_half"], s["monitor_rss_kb_second_half"]
print(f"monitor RSS: first half {a[0] / 1024:.1f}-{a[1] / 1024:.1f} MB, second half "
      f"{b[0] / 1024:.1f}-{b[1] / 1024:.1f} MB; virtual board {s['board_rss_kb_last'] / 1024:.1f} MB")
print(f"clients: {min(s['client_events'])}-{max(s['client_events'])} events each "
      f"({s['client_events_per_s']}/s at least), bins {min(s['client_bins'])}-{max(s['client_bins'])}, "
      f"bin gaps {s['client_bin_gaps']}, longest wait between events {s['client_longest_wait_s']} s, "
      f"errors {s['client_errors']}; exit code {s['exit_code']}")
PY
exit "${status:-0}"
