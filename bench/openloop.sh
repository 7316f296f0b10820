#!/usr/bin/env bash
# Issue 2 benchmark: the open-loop signal chain of the default instrument for N samples
# (default 10⁷), Rust simulator (bench/src/bin/openloop.rs) against the vectorised
# numpy/scipy baseline (bench/openloop_numpy.py), side by side, one core each.
# Also checks that the simulator's memory does not grow with N.
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-1e7}"
python3 -c "import numpy, scipy" 2>/dev/null || pip install --quiet numpy scipy
cargo build --release --quiet -p echolock-bench --bin openloop
bin="${CARGO_TARGET_DIR:-target}/release/openloop"
rust=$(taskset -c 0 "$bin" "$n")
py=$(taskset -c 0 python3 bench/openloop_numpy.py "$n")
small=$(taskset -c 0 "$bin" 1e5)
echo "rust : $rust"
echo "numpy: $py"
python3 - "$rust" "$py" "$small" <<'PY'
import json, sys
r, p, s = (json.loads(a) for a in sys.argv[1:4])
print(f"samples {r['samples']:.0f}: rust {r['seconds']:.3f} s ({r['ns_per_sample']:.1f} ns/sample), "
      f"numpy {p['seconds']:.3f} s ({p['seconds'] / p['samples'] * 1e9:.1f} ns/sample): "
      f"rust is {p['seconds'] / r['seconds'] * r['samples'] / p['samples']:.2f}x faster (target >= 5x)")
print(f"peak RSS: {s['peak_rss_kib']} KiB at 1e5 samples, {r['peak_rss_kib']} KiB at {r['samples']:.0e}")
PY
