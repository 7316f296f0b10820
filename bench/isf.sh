#!/usr/bin/env bash
# Issue 15 benchmark, Rust and the scipy baseline side by side: 48 raw dy files read,
# reduced from the raw four-point readings, P(t) formed and the ISF fitted (plus the
# Chudley–Elliott fit), on one core — target < 0.5 s for Rust.
# Needs the Cambridge data in ../shared/data/cambridge (or give the isf folder as the first
# argument) and python3 with numpy and scipy (PYTHON=/path/to/venv/bin/python to choose; the
# header of tools/isf_reference.py says how to make the venv). Results go to
# bench/results/isf.json.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${1:-../shared/data/cambridge/isf}"
PY="${PYTHON:-python3}"
if [ ! -d "$DATA/ir111_125K" ]; then
    echo "bench/isf.sh: the ISF data are not at $DATA" >&2
    exit 2
fi
"$PY" -c "import numpy, scipy" 2>/dev/null || {
    echo "bench/isf.sh: $PY needs numpy and scipy (see tools/isf_reference.py)" >&2
    exit 2
}
cargo build --release -q -p echolock-bench --bin isf_pipeline
mkdir -p bench/results
rounds="${ROUNDS:-5}"
bin="${CARGO_TARGET_DIR:-target}/release"
all=()
# One core: the machine's speed wanders, so the two sides alternate for ROUNDS rounds.
for _ in $(seq "$rounds"); do
    all+=("$(taskset -c 0 "$bin/isf_pipeline" "$DATA" 48 5)" "$(taskset -c 0 "$PY" bench/isf_pipeline.py "$DATA" 48 1)")
done
printf '%s\n' "${all[@]}" > bench/results/isf.json
"$PY" - "${all[@]}" <<'PY'
import json, statistics, sys
runs = [json.loads(a) for a in sys.argv[1:]]
rust, py = runs[0::2], runs[1::2]
med = statistics.median
r = [x["best_s"] for x in rust]
p = [x["best_s"] for x in py]
ratios = [b / a for a, b in zip(r, p)]
print(f"48 raw dy files: read + four-point reduction + P(t) + ISF fit + Chudley–Elliott, one core, {len(r)} alternating rounds")
print(f"  Rust  {med(r)*1e3:8.1f} ms (rounds {min(r)*1e3:.1f}–{max(r)*1e3:.1f})   target < 500 ms: {'met' if med(r) < 0.5 else 'NOT met'}")
print(f"  scipy {med(p)*1e3:8.1f} ms (rounds {min(p)*1e3:.1f}–{max(p)*1e3:.1f})")
print(f"  speed-up {med(ratios):.1f}× (rounds {min(ratios):.1f}–{max(ratios):.1f}×)")
print(f"  τ: Rust {rust[0]['tau_ps']:.6f} ps, scipy {py[0]['tau_ps']:.6f} ps; Σα: {rust[0]['alpha_sum_per_ps']:.9f} against {py[0]['alpha_sum_per_ps']:.9f} ps⁻¹")
PY
