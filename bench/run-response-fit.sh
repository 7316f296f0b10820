#!/usr/bin/env bash
# Apparatus-response benchmark (issue 5): analyse and fit a 100 000-sample square-wave trace
# with echolock (bench/src/bin/response_fit.rs) and with numpy FFT + scipy least_squares
# (bench/response_fit.py), on the same trace, side by side; check that both give the same
# parameters. Needs numpy and scipy (pip install numpy scipy).
#
#   bench/run-response-fit.sh [REPEATS_RUST] [REPEATS_PYTHON]
set -euo pipefail
cd "$(dirname "$0")/.."
out=bench/results
mkdir -p "$out"
trace="$out/response_trace.csv"
cargo build --release -p echolock-bench --bin response_fit --quiet
./target/release/response_fit --write-trace "$trace" --repeats "${1:-50}" >"$out/response_rust.json"
python3 bench/response_fit.py "$trace" --repeats "${2:-20}" >"$out/response_python.json"
python3 - "$out/response_rust.json" "$out/response_python.json" <<'EOF'
import json, sys
r, p = (json.load(open(f)) for f in sys.argv[1:3])
print("apparatus response: analyse + fit %d samples (%d harmonics)" % (r["samples"], r["harmonics_used"]))
print("  %-58s median %8.2f ms   min %8.2f ms" % (r["implementation"], 1e3 * r["median_s"], 1e3 * r["min_s"]))
print("  %-58s median %8.2f ms   min %8.2f ms" % (p["implementation"], 1e3 * p["median_s"], 1e3 * p["min_s"]))
print("  speed-up: %.1fx (medians), %.1fx (minima); rust under 50 ms: %s" % (p["median_s"] / r["median_s"], p["min_s"] / r["min_s"], r["median_s"] < 0.05))
worst = 0.0
for method in ("joint", "paper"):
    for k in ("dc_gain", "f1_hz", "f2_hz", "tau_s"):
        a, b, e = r[method][k], p[method][k], r[method + "_err"][k]
        worst = max(worst, abs(a - b) / e)
        print("  %-5s %-7s rust %.10g  python %.10g  (difference %.1e sigma)" % (method, k, a, b, abs(a - b) / e))
print("  largest difference between the implementations: %.1e sigma" % worst)
if worst > 1e-3:
    sys.exit("the two implementations disagree")
EOF
