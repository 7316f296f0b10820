#!/usr/bin/env bash
# Issue 7 benchmark: `echolock compare` with its defaults (1800 s of beam time, 24 runs per
# method and case: 144 simulated runs) on one thread and on two, side by side. The baseline
# is the same command on one thread. Targets: the defaults in under a minute, and at least
# 1.7x faster on two threads than on one.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet -p echolock-cli
bin="${CARGO_TARGET_DIR:-target}/release/echolock"
one=$("$bin" compare --threads 1 --json)
two=$("$bin" compare --threads 2 --json)
python3 - "$one" "$two" <<'PY'
import json, sys
a, b = (json.loads(x) for x in sys.argv[1:3])
same = a["methods"] == b["methods"]
w1, w2 = a["wall_seconds"], b["wall_seconds"]
print(f"compare (defaults, {6 * a['runs']} runs): 1 thread {w1:.1f} s, 2 threads {w2:.1f} s: "
      f"speed-up {w1 / w2:.2f}x (target >= 1.7x); under a minute: {'yes' if w2 < 60 else 'NO'}; "
      f"results identical on 1 and 2 threads: {'yes' if same else 'NO'}")
PY
