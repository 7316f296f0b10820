#!/usr/bin/env bash
# Issue 2 benchmark: the open-loop signal chain (sawtooth → envelope·cos → Poisson → delay →
# two poles → white noise) for N samples (default 10⁷), Rust simulator
# (bench/src/bin/openloop.rs, the default instrument configured to that chain) against the
# vectorised numpy/scipy baseline (bench/openloop_numpy.py), side by side, one core each.
# Also times the full default instrument (AC coupling, L/R, drift, the controller's drive),
# which numpy does not compute, and checks that memory does not grow with N.
#
# The machine's speed wanders (a shared virtual machine), so the two run alternately for
# ROUNDS rounds (default 5) and the median of the per-round ratios is reported.
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-1e7}"
rounds="${ROUNDS:-5}"
python3 -c "import numpy, scipy" 2>/dev/null || pip install --quiet numpy scipy
cargo build --release --quiet -p echolock-bench --bin openloop
bin="${CARGO_TARGET_DIR:-target}/release/openloop"
results=()
for _ in $(seq "$rounds"); do
    results+=("$(taskset -c 0 "$bin" "$n")" "$(taskset -c 0 python3 bench/openloop_numpy.py "$n")")
done
small=$(taskset -c 0 "$bin" 1e5)
full=$(taskset -c 0 "$bin" "$n" full)
python3 - "$small" "$full" "${results[@]}" <<'PY'
import json, statistics, sys
s = json.loads(sys.argv[1])
full = json.loads(sys.argv[2])
runs = [json.loads(a) for a in sys.argv[3:]]
r_ns = [r["seconds"] / r["samples"] * 1e9 for r in runs[0::2]]
p_ns = [p["seconds"] / p["samples"] * 1e9 for p in runs[1::2]]
ratios = [p / r for r, p in zip(r_ns, p_ns)]
print("rounds (rust / numpy, ns per sample): " + ", ".join(f"{r:.1f}/{p:.1f}" for r, p in zip(r_ns, p_ns)))
print(f"samples {runs[0]['samples']:.0f}: rust {statistics.median(r_ns):.1f} ns/sample, numpy {statistics.median(p_ns):.1f} ns/sample (medians): "
      f"rust is {statistics.median(ratios):.2f}x faster (median of the rounds' ratios; range {min(ratios):.2f}-{max(ratios):.2f}; target >= 5x)")
# The machine switches between a fast and a slow speed independently for the two sides, so
# the rounds' ratios mix the modes; the best times (as timeit reports) compare the two at
# their fast speed.
print(f"best times: rust {min(r_ns):.1f}, numpy {min(p_ns):.1f} ns/sample: ratio {min(p_ns) / min(r_ns):.2f}x")
print(f"full default instrument (not in the numpy chain): {full['ns_per_sample']:.1f} ns/sample")
print(f"peak RSS: {s['peak_rss_kib']} KiB at 1e5 samples, {runs[0]['peak_rss_kib']} KiB at {runs[0]['samples']:.0e}")
PY
