#!/usr/bin/env bash
# Issue 4 benchmarks, Rust and the numpy/scipy baselines side by side:
#   * reducing dy018713 (3604 four-point sets) — target ≥ 10× faster than vectorised numpy;
#   * fitting a 151-point calibration scan — target ≥ 10× faster than scipy's curve_fit.
# Needs python3 with numpy and scipy, and the Cambridge data in ../shared/data/cambridge
# (or give the folder as the first argument). Results also go to bench/results/fourpoint.json.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${1:-../shared/data/cambridge}"
if [ ! -f "$DATA/README.md" ]; then
    echo "bench/fourpoint.sh: the Cambridge data are not at $DATA" >&2
    exit 2
fi
python3 -c "import numpy, scipy" 2>/dev/null || {
    echo "bench/fourpoint.sh: needs numpy and scipy (pip install numpy scipy)" >&2
    exit 2
}
cargo build --release -q -p echolock-bench --bin fourpoint_reduce --bin calibration_fit
mkdir -p bench/results
# The machine's speed wanders (a shared virtual machine): the four programs run in turn for
# ROUNDS rounds (default 5), and the speed-ups are the medians of the per-round ratios.
rounds="${ROUNDS:-5}"
bin="${CARGO_TARGET_DIR:-target}/release"
all=()
for _ in $(seq "$rounds"); do
    all+=("$("$bin/fourpoint_reduce" "$DATA")" "$(python3 bench/fourpoint_reduce.py "$DATA")"
          "$("$bin/calibration_fit" "$DATA")" "$(python3 bench/calibration_fit.py "$DATA")")
done
printf '%s\n' "${all[@]}" > bench/results/fourpoint.json
python3 - "${all[@]}" <<'PY'
import json, statistics, sys
runs = [json.loads(a) for a in sys.argv[1:]]
rounds = [runs[i:i + 4] for i in range(0, len(runs), 4)]
med = statistics.median
def row(what, rust, py):
    ratios = [p / r for r, p in zip(rust, py)]
    print(f"  {what:<44} {med(rust)*1e3:10.3f} ms {med(py)*1e3:10.3f} ms {med(ratios):8.1f}×   (rounds {min(ratios):.1f}–{max(ratios):.1f}×)")
    return med(ratios)
rr, pr, rf, pf = rounds[0]
print(f"  {'':<44} {'Rust':>13} {'baseline':>13} {'speed-up':>9}   medians of {len(rounds)} alternating rounds")
print(f"dy018713, {rr['sets']} four-point sets ({pr['impl']}):")
red = row("reduction (fits, pooled noise, errors, means)", [r[0]["reduce_s"] for r in rounds], [r[1]["reduce_s"] for r in rounds])
row("load (CSV + JSON) + reduction", [r[0]["load_s"] + r[0]["reduce_s"] for r in rounds], [r[1]["load_s"] + r[1]["reduce_s"] for r in rounds])
print(f"    max normalised difference from the facility: Rust {rr['max_normalised_diff_vs_facility']:.1e}, numpy {pr['max_normalised_diff_vs_facility']:.1e}")
print(f"calibration scan, {rf['points']} points ({pf['impl']}):")
row("FFT start + fit + covariance", [r[2]["fit_s"] for r in rounds], [r[3]["fit_s"] for r in rounds])
fit = row("  (curve_fit alone, from a given start)", [r[2]["fit_s"] for r in rounds], [r[3]["curve_fit_only_s"] for r in rounds])
print(f"    omega0: Rust {rf['omega0_rad_per_a']:.4f} ± {rf['omega0_rad_per_a_err']:.4f}, scipy {pf['omega0_rad_per_a']:.4f} ± {pf['omega0_rad_per_a_err']:.4f} rad/A")
print("targets (≥ 10× each):", "met" if red >= 10 and fit >= 10 else "NOT met")
PY
