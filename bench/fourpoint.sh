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
rs_reduce=$(target/release/fourpoint_reduce "$DATA")
py_reduce=$(python3 bench/fourpoint_reduce.py "$DATA")
rs_fit=$(target/release/calibration_fit "$DATA")
py_fit=$(python3 bench/calibration_fit.py "$DATA")
printf '%s\n%s\n%s\n%s\n' "$rs_reduce" "$py_reduce" "$rs_fit" "$py_fit" > bench/results/fourpoint.json
python3 - "$rs_reduce" "$py_reduce" "$rs_fit" "$py_fit" <<'PY'
import json, sys
rr, pr, rf, pf = (json.loads(a) for a in sys.argv[1:])
def row(what, rust, py):
    print(f"  {what:<44} {rust*1e3:10.3f} ms {py*1e3:10.3f} ms {py/rust:8.1f}×")
print(f"  {'':<44} {'Rust':>13} {'baseline':>13} {'speed-up':>9}")
print(f"dy018713, {rr['sets']} four-point sets ({pr['impl']}):")
row("reduction (fits, pooled noise, errors, means)", rr["reduce_s"], pr["reduce_s"])
row("load (CSV + JSON) + reduction", rr["load_s"] + rr["reduce_s"], pr["load_s"] + pr["reduce_s"])
print(f"    max normalised difference from the facility: Rust {rr['max_normalised_diff_vs_facility']:.1e}, numpy {pr['max_normalised_diff_vs_facility']:.1e}")
print(f"calibration scan, {rf['points']} points ({pf['impl']}):")
row("FFT start + fit + covariance", rf["fit_s"], pf["fit_s"])
row("  (curve_fit alone, from a given start)", rf["fit_s"], pf["curve_fit_only_s"])
print(f"    omega0: Rust {rf['omega0_rad_per_a']:.4f} ± {rf['omega0_rad_per_a_err']:.4f}, scipy {pf['omega0_rad_per_a']:.4f} ± {pf['omega0_rad_per_a_err']:.4f} rad/A")
ok = pr["reduce_s"] / rr["reduce_s"] >= 10 and pf["curve_fit_only_s"] / rf["fit_s"] >= 10
print("targets (≥ 10× each):", "met" if ok else "NOT met")
PY
