#!/usr/bin/env bash
# Issue 3 benchmark: the closed loop (spin-rotator controller + instrument simulator,
# through the raw-code interface) for N samples (default 10⁷) on one core, beside the
# vectorised numpy open-loop baseline (which computes less: no controller, no ADC/DAC).
# Targets: ≥ 10 M samples/s, and ≥ 2× the numpy baseline's rate.
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-1e7}"
python3 -c "import numpy, scipy" 2>/dev/null || pip install --quiet numpy scipy
cargo build --release --quiet -p echolock-bench --bin closedloop
bin="${CARGO_TARGET_DIR:-target}/release/closedloop"
rust=$(taskset -c 0 "$bin" "$n")
py=$(taskset -c 0 python3 bench/openloop_numpy.py "$n")
echo "rust closed loop: $rust"
echo "numpy open loop : $py"
python3 - "$rust" "$py" <<'PY'
import json, sys
r, p = (json.loads(a) for a in sys.argv[1:3])
rate_r = r["samples"] / r["seconds"]
rate_p = p["samples"] / p["seconds"]
print(f"closed loop {rate_r / 1e6:.1f} M samples/s (target >= 10), numpy open loop {rate_p / 1e6:.1f} M samples/s: "
      f"ratio {rate_r / rate_p:.2f}x (target >= 2x)")
PY
