#!/usr/bin/env bash
# Apparatus-response benchmark (issue 5): analyse and fit a 100 000-sample square-wave trace
# with echolock (bench/src/bin/response_fit.rs) and with numpy FFT + scipy least_squares
# (bench/response_fit.py), on the same trace, side by side; check that both give the same
# parameters. Needs numpy and scipy (pip install numpy scipy).
#
# The machine's speed wanders (a shared virtual machine): the two run in turn for ROUNDS
# rounds (default 5), and the speed-up is the median of the per-round ratios. Each run
# reports the best (fastest) and the median of its repeats. The headline ratio is of the
# best times, as with `timeit` and as `bench/openloop.sh` does (best of three): on this
# machine the same binary alternates between two speeds for stretches of 0.1 s to seconds
# (1.6 ms and 2.7 ms for the same analysis, in consecutive windows), which a median of a
# short run samples at random; the ratio of the medians is printed too. Rust runs twice per round: on one thread (`--threads 1`, like numpy's
# FFT, which is single-threaded; also what `echolock response fit` chooses for traces under
# 400 000 samples) and on two (`--threads 2`, the per-segment spectra split over the cores;
# the result is the same bit for bit).
#
#   bench/run-response-fit.sh [REPEATS_RUST] [REPEATS_PYTHON]
set -euo pipefail
cd "$(dirname "$0")/.."
out=bench/results
mkdir -p "$out"
trace="$out/response_trace.csv"
rounds="${ROUNDS:-5}"
cargo build --release -p echolock-bench --bin response_fit --quiet
bin="${CARGO_TARGET_DIR:-target}/release/response_fit"
"$bin" --write-trace "$trace" --repeats 1 >/dev/null
for k in $(seq "$rounds"); do
    "$bin" --trace "$trace" --repeats "${1:-50}" --threads 1 >"$out/response_rust1_$k.json"
    "$bin" --trace "$trace" --repeats "${1:-50}" --threads 2 >"$out/response_rust_$k.json"
    python3 bench/response_fit.py "$trace" --repeats "${2:-20}" >"$out/response_python_$k.json"
done
python3 - "$out" "$rounds" <<'EOF'
import json, statistics, sys
out, rounds = sys.argv[1], int(sys.argv[2])
rs = [json.load(open(f"{out}/response_rust_{k}.json")) for k in range(1, rounds + 1)]
r1 = [json.load(open(f"{out}/response_rust1_{k}.json")) for k in range(1, rounds + 1)]
ps = [json.load(open(f"{out}/response_python_{k}.json")) for k in range(1, rounds + 1)]
ratios = [p["min_s"] / r["min_s"] for r, p in zip(rs, ps)]
ratios1 = [p["min_s"] / r["min_s"] for r, p in zip(r1, ps)]
mratios = [p["median_s"] / r["median_s"] for r, p in zip(rs, ps)]
mratios1 = [p["median_s"] / r["median_s"] for r, p in zip(r1, ps)]
r, p = rs[0], ps[0]
med = statistics.median
print("apparatus response: analyse + fit %d samples (%d harmonics), %d alternating rounds" % (r["samples"], r["harmonics_used"], rounds))
for name, runs in ((r1[0]["implementation"] + ", 1 thread", r1),
                   (r["implementation"] + ", %d threads" % r["threads"], rs),
                   (p["implementation"], ps)):
    print("  %-58s best %7.2f ms, median %7.2f ms" % (name, 1e3 * med(x["min_s"] for x in runs), 1e3 * med(x["median_s"] for x in runs)))
for label, best, mid in (("1 thread", ratios1, mratios1), ("%d threads" % r["threads"], ratios, mratios)):
    print("  speed-up, %-9s %.1fx (best times; rounds %.1f-%.1fx; target >= 10x); medians %.1fx (rounds %.1f-%.1fx)"
          % (label + ":", med(best), min(best), max(best), med(mid), min(mid), max(mid)))
print("  rust under 50 ms: %s" % (max(x["median_s"] for x in rs + r1) < 0.05))
worst = 0.0
for a, b in zip(r1, rs):
    for method in ("joint", "paper"):
        if a[method] != b[method]:
            sys.exit("1 thread and %d threads gave different results" % b["threads"])
for method in ("joint", "paper"):
    for k in ("dc_gain", "f1_hz", "f2_hz", "tau_s"):
        a, b, e = r[method][k], p[method][k], r[method + "_err"][k]
        worst = max(worst, abs(a - b) / e)
        print("  %-5s %-7s rust %.10g  python %.10g  (difference %.1e sigma)" % (method, k, a, b, abs(a - b) / e))
print("  largest difference between the implementations: %.1e sigma" % worst)
if worst > 1e-3:
    sys.exit("the two implementations disagree")
EOF
