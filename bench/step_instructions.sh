#!/usr/bin/env bash
# Instructions per SpinRotator::step on x86-64, counted by callgrind inside `step_once` only
# (repeatable: it counts instructions, not time, whatever else the machine is doing).
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-1000000}"
cargo build --release --quiet -p echolock-bench --bin step_instructions
bin="${CARGO_TARGET_DIR:-target}/release/step_instructions"
refs=$(valgrind --tool=callgrind --toggle-collect='*step_once*' --callgrind-out-file=/dev/null \
    "$bin" "$n" 2>&1 | sed -n 's/.*refs: *//p' | tr -d ',')
python3 -c "import sys; r, n = int(sys.argv[1]), int(sys.argv[2]); print(f'SpinRotator::step: {r} instructions in {n} steps = {r / n:.1f} per step (target <= 200)')" "$refs" "$n"
