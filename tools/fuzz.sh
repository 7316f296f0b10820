#!/usr/bin/env bash
# Run the coverage-guided fuzzers (fuzz/, libFuzzer via libfuzzer-sys) for a fixed budget
# each, with corpora seeded at run time from the real files (never copied into the repo):
# the Cambridge facility data (../shared/data/cambridge or $ECHOLOCK_DATA), configs/, and
# frames captured from `echolock board virtual`.
#
#   tools/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]     (default 600 s; all four targets)
#
# Stable Rust: the build passes the sanitizer-coverage flags cargo-fuzz passes with
# `--sanitizer none` (no -Z flag, no nightly). Work folder: $FUZZ_WORK (default
# /tmp/echolock-fuzz): corpora, logs; a crash is copied to fuzz/regressions/<target>/, which
# the regression tests (crates/*/tests/fuzz_regressions.rs) replay. A line per target goes to
# $FUZZ_WORK/summary.txt: executions, coverage (libFuzzer's `cov`: edges; `ft`: features),
# corpus size, crashes.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
BUDGET=${1:-600}
shift || true
TARGETS=("$@")
[ ${#TARGETS[@]} -eq 0 ] && TARGETS=(mat facility_text config frame)
WORK=${FUZZ_WORK:-/tmp/echolock-fuzz}
DATA=${ECHOLOCK_DATA:-$ROOT/../shared/data/cambridge}
[ -d "$DATA" ] || DATA=/work/shared/data/cambridge
TRIPLE=$(rustc -vV | sed -n 's/^host: //p')
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$ROOT/target}
mkdir -p "$WORK"

export RUSTFLAGS="--cfg fuzzing -Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares -Cdebug-assertions -Coverflow-checks"
cargo build --release --manifest-path fuzz/Cargo.toml --target "$TRIPLE" --bins ${FUZZ_JOBS:+-j $FUZZ_JOBS}
unset RUSTFLAGS
BIN=$CARGO_TARGET_DIR/$TRIPLE/release

seed() {
    local t=$1 c=$WORK/corpus/$t
    mkdir -p "$c"
    case $t in
    mat)
        find "$DATA" -name '*.mat' -exec cp -n {} "$c/" \; 2>/dev/null || true ;;
    facility_text)
        # First byte: the reader (0 raw CSV, 1 facility CSV, 2 loop means, 3 scan, 4 sidecar).
        local k=0
        for f in "$DATA"/dy/*_raw.csv; do [ -f "$f" ] && { printf '\0'; head -c 20000 "$f"; } >"$c/raw$k" && k=$((k + 1)); done
        for f in "$DATA"/dy/*_facility.csv; do [ -f "$f" ] && { printf '\1'; head -c 20000 "$f"; } >"$c/fac$k" && k=$((k + 1)); done
        for f in "$DATA"/dy/*_mean*.csv; do [ -f "$f" ] && { printf '\2'; cat "$f"; } >"$c/mean$k" && k=$((k + 1)); done
        for f in "$DATA"/calib/*scan*.csv; do [ -f "$f" ] && { printf '\3'; cat "$f"; } >"$c/scan$k" && k=$((k + 1)); done
        for f in "$DATA"/dy/*.json; do [ -f "$f" ] && { printf '\4'; cat "$f"; } >"$c/meta$k" && k=$((k + 1)); done
        ;;
    config)
        for f in configs/*.toml; do cp -n "$f" "$c/"; done
        "$CARGO_TARGET_DIR"/debug/echolock config show >"$c/paper.toml" 2>/dev/null || true ;;
    frame)
        # Real frames: a second of a virtual board's stream, telemetry every sample.
        if [ -x "$CARGO_TARGET_DIR/debug/echolock" ] && [ ! -s "$c/virtual.bin" ]; then
            local log=$WORK/virtual.log
            "$CARGO_TARGET_DIR"/debug/echolock board virtual --duration-s 30 >"$log" 2>&1 &
            local pid=$!
            sleep 1
            local pty
            pty=$(sed -n 's/^pty: //p' "$log" | head -1)
            [ -n "$pty" ] && timeout 2 cat "$pty" >"$c/virtual.bin" || true
            kill "$pid" 2>/dev/null || true
            wait "$pid" 2>/dev/null || true
            # Also each frame on its own.
            [ -s "$c/virtual.bin" ] && python3 - "$c" <<'PY'
import sys, os
c = sys.argv[1]
data = open(os.path.join(c, "virtual.bin"), "rb").read()
for i, f in enumerate([f for f in data.split(b"\0") if f][:64]):
    open(os.path.join(c, f"frame{i}"), "wb").write(f + b"\0")
PY
        fi
        printf '\0' >"$c/empty" ;;
    esac
}

: >"$WORK/summary.txt.new"
for t in "${TARGETS[@]}"; do
    seed "$t"
    art=$WORK/artifacts/$t/
    mkdir -p "$art"
    log=$WORK/$t.log
    echo "fuzzing $t for ${BUDGET}s (corpus $(ls "$WORK/corpus/$t" | wc -l) files)"
    set +e
    "$BIN/$t" "$WORK/corpus/$t" -max_total_time="$BUDGET" -rss_limit_mb=2048 -timeout=10 \
        -max_len=262144 -artifact_prefix="$art" -print_final_stats=1 -close_fd_mask=3 >"$log" 2>&1
    rc=$?
    set -e
    crashes=$(ls "$art" 2>/dev/null | wc -l)
    if [ "$crashes" -gt 0 ]; then
        mkdir -p "fuzz/regressions/$t"
        cp -n "$art"/* "fuzz/regressions/$t/"
    fi
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    last=$(grep -E '^#[0-9]+' "$log" | tail -1)
    cov=$(sed -n 's/.* cov: \([0-9]*\).*/\1/p' <<<"$last")
    ft=$(sed -n 's/.* ft: \([0-9]*\).*/\1/p' <<<"$last")
    corp=$(sed -n 's/.* corp: \([0-9]*\/[0-9A-Za-z]*\).*/\1/p' <<<"$last")
    line="$t: ${BUDGET}s, ${execs:-?} executions, cov ${cov:-?} edges, ft ${ft:-?}, corpus ${corp:-?}, crashes $crashes, exit $rc"
    echo "$line" | tee -a "$WORK/summary.txt.new"
done
mv "$WORK/summary.txt.new" "$WORK/summary.txt"
