#!/usr/bin/env bash
# Issue 3 benchmark: the closed loop (spin-rotator controller + instrument simulator,
# through the raw-code interface) for N samples (default 10⁷) on one core, beside the
# vectorised numpy open-loop baseline (which computes less: no controller, no ADC/DAC).
# Targets: ≥ 10 M samples/s, and ≥ 2× the numpy baseline's rate.
#
# The machine's speed wanders (a shared virtual machine), so the two run alternately for
# ROUNDS rounds (default 5) and the median of the per-round ratios is reported.
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-1e7}"
rounds="${ROUNDS:-5}"
python3 -c "import numpy, scipy" 2>/dev/null || pip install --quiet numpy scipy
cargo build --release --quiet -p echolock-bench --bin closedloop
bin="${CARGO_TARGET_DIR:-target}/release/closedloop"
results=()
for _ in $(seq "$rounds"); do
    results+=("$(taskset -c 0 "$bin" "$n")" "$(taskset -c 0 python3 bench/openloop_numpy.py "$n")")
done
python3 - "${results[@]}" <<'PY'
import json, statistics, sys
runs = [json.loads(a) for a in sys.argv[1:]]
rust = [r["samples"] / r["seconds"] for r in runs[0::2]]
py = [p["samples"] / p["seconds"] for p in runs[1::2]]
ratios = [r / p for r, p in zip(rust, py)]
print("rounds (rust closed loop / numpy open loop, M samples/s): "
      + ", ".join(f"{r / 1e6:.1f}/{p / 1e6:.1f}" for r, p in zip(rust, py)))
print(f"closed loop {statistics.median(rust) / 1e6:.1f} M samples/s median (target >= 10), "
      f"numpy open loop {statistics.median(py) / 1e6:.1f} M samples/s: ratio {statistics.median(ratios):.2f}x median "
      f"(range {min(ratios):.2f}-{max(ratios):.2f}; target >= 2x)")
PY
