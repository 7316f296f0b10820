#!/usr/bin/env python3
"""Ten clients on `echolock monitor --virtual` for ten minutes of board time at 1 kHz
telemetry (issue 17): frames keep up (no gap, nothing dropped by the board), every client
gets its events, the monitor's memory stays flat.

Starts `echolock monitor --virtual --speed SPEED --record FILE`, sets
`telemetry_every_samples = 1` (a frame every sample: 1000 frames per second of board time)
through `POST /api/settings`, opens CLIENTS event streams (`/api/events`, what each page
reads), and samples the monitor's resident memory (VmRSS of the monitor process and, apart,
of its virtual board) every 5 s until BOARD_S seconds of board time have passed since the
change. Then SIGINT; the monitor's summary, /api/status and the clients' counts are printed
as JSON.

Standard library only. Usage: bench/monitor.sh (builds the binary), or
    python3 bench/monitor_clients.py BIN [--clients 10] [--board-s 600] [--speed 10] [--history-s 600]
"""

import argparse
import http.client
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time


def rss_kb(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def get(host, port, path):
    c = http.client.HTTPConnection(host, port, timeout=10)
    c.request("GET", path)
    r = c.getresponse()
    body = r.read()
    c.close()
    return json.loads(body)


def post(host, port, path, body):
    c = http.client.HTTPConnection(host, port, timeout=10)
    c.request("POST", path, body=json.dumps(body),
              headers={"Content-Type": "application/json"})
    r = c.getresponse()
    data = r.read()
    c.close()
    if r.status != 200:
        raise SystemExit(f"POST {path}: {r.status} {data!r}")
    return json.loads(data)


class Client(threading.Thread):
    """One page's event stream: counts events and bins, and checks that the bins follow
    each other (0.1 s apart, none missing) and that the stream never stalls."""

    def __init__(self, host, port, stop):
        super().__init__(daemon=True)
        self.host, self.port, self.stop = host, port, stop
        self.events = 0
        self.bins = 0
        self.bin_gaps = 0
        self.longest_wait_s = 0.0
        self.error = None

    def run(self):
        try:
            c = http.client.HTTPConnection(self.host, self.port, timeout=30)
            c.request("GET", "/api/events")
            r = c.getresponse()
            last_t = None
            last_event = time.monotonic()
            started = None
            while not self.stop.is_set():
                line = r.fp.readline()
                if not line:
                    break
                if not line.startswith(b"data: "):
                    continue
                now = time.monotonic()
                if started is not None:
                    self.longest_wait_s = max(self.longest_wait_s, now - last_event)
                started = started or now
                last_event = now
                m = json.loads(line[6:])
                self.events += 1
                for b in m["bins"]:
                    if last_t is not None and not m["full"] and abs(b[0] - last_t - 0.1) > 1e-6:
                        self.bin_gaps += 1
                    last_t = b[0]
                    self.bins += 1
            c.close()
        except Exception as e:  # noqa: BLE001 - reported in the summary
            self.error = repr(e)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bin")
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--board-s", type=float, default=600.0)
    ap.add_argument("--speed", type=float, default=10.0)
    ap.add_argument("--history-s", type=float, default=600.0)
    a = ap.parse_args()

    rec = tempfile.NamedTemporaryFile(prefix="echolock-bench-monitor-", suffix=".jsonl", delete=False).name
    mon = subprocess.Popen(
        [a.bin, "monitor", "--virtual", "--speed", str(a.speed), "--listen", "127.0.0.1:0",
         "--record", rec, "--history-s", str(a.history_s)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    url = mon.stdout.readline().strip()
    hostport = url.removeprefix("http://").split("/")[0]
    host, port = hostport.rsplit(":", 1)
    port = int(port)

    for _ in range(100):
        s = get(host, port, "/api/status")
        if s["link"] == "live" and s["sample_index"] is not None:
            break
        time.sleep(0.1)
    post(host, port, "/api/settings", {"telemetry_every_samples": 1})
    time.sleep(0.5)
    s0 = get(host, port, "/api/status")
    start_t_s, start_frames, start_gaps = s0["t_s"], s0["frames"], s0["gaps"]
    start_dropped = s0["board_dropped_frames"]

    stop = threading.Event()
    clients = [Client(host, port, stop) for _ in range(a.clients)]
    for c in clients:
        c.start()

    samples = []  # (wall s, board s, monitor RSS kB, board RSS kB, frame rate)
    t0 = time.monotonic()
    while True:
        s = get(host, port, "/api/status")
        samples.append((round(time.monotonic() - t0, 1), s["t_s"], rss_kb(mon.pid),
                        rss_kb(s["virtual_board_pid"]) if s["virtual_board_pid"] else None,
                        s["frame_rate_hz"]))
        if s["t_s"] is not None and s["t_s"] - start_t_s >= a.board_s:
            break
        if mon.poll() is not None:
            raise SystemExit("the monitor ended early")
        time.sleep(5)
    end = get(host, port, "/api/status")
    stop.set()
    mon.send_signal(signal.SIGINT)
    rest = mon.stdout.read()
    code = mon.wait()
    for c in clients:
        c.join(timeout=5)

    wall_s = time.monotonic() - t0
    board_s = end["t_s"] - start_t_s
    frames = end["frames"] - start_frames
    rss = [x[2] for x in samples if x[2]]
    half = len(rss) // 2
    lines = sum(1 for _ in open(rec))
    os.unlink(rec)
    summary = {
        "clients": a.clients,
        "speed": a.speed,
        "history_s": a.history_s,
        "board_s": round(board_s, 1),
        "wall_s": round(wall_s, 1),
        "frames": frames,
        "frames_expected": round(board_s * 1000),
        "frames_per_wall_s": round(frames / wall_s),
        "gaps": end["gaps"] - start_gaps,
        "missing_frames": end["missing_frames"],
        "crc_errors": end["crc_errors"],
        "board_dropped_frames": end["board_dropped_frames"] - start_dropped,
        "recorded_lines": lines,
        "monitor_rss_kb_first_half": [min(rss[:half]), max(rss[:half])],
        "monitor_rss_kb_second_half": [min(rss[half:]), max(rss[half:])],
        "board_rss_kb_last": samples[-1][3],
        "client_events": [c.events for c in clients],
        "client_events_per_s": round(min(c.events for c in clients) / wall_s, 2),
        "client_bins": [c.bins for c in clients],
        "client_bin_gaps": sum(c.bin_gaps for c in clients),
        "client_longest_wait_s": round(max(c.longest_wait_s for c in clients), 3),
        "client_errors": [c.error for c in clients if c.error],
        "exit_code": code,
        "monitor_summary": rest.strip(),
        "samples": samples,
    }
    print(json.dumps(summary, indent=1))
    ok = (summary["gaps"] == 0 and summary["board_dropped_frames"] == 0 and code == 0
          and not summary["client_errors"])
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
