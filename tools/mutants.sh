#!/usr/bin/env bash
# Issue 21: mutation testing with cargo-mutants over the modules the issue lists, each module
# mutated in its own run and each mutant tested only with the tests of the crate that holds
# the mutated code (`--test-package`). Installs the pinned cargo-mutants once (idempotent).
#
#   tools/mutants.sh                      # every module (days on this machine: README, Tests)
#   tools/mutants.sh protocol four-point  # some, by name
#   tools/mutants.sh calibration:0/40     # a sample: shard 0 of 40 (every 40th mutant, round robin)
#   tools/mutants.sh four-point.2         # one part of a module (here the facility's reduction)
#
# Modules (name: files):
#   protocol     crates/echolock-protocol (all of it)
#   four-point   the least-squares N-point fit (analysis/src/four_point.rs), the facility's
#                reduction that calls it (facility/src/reduction.rs); the board's sequencer
#                (core/src/four_point.rs) is in `core`
#   calibration  analysis/src/calibration.rs
#   response     analysis/src/response/
#   core         core/src outside the files rewritten for issue 14
#   core-rewrite the files rewritten for issue 14 (spin_rotator/, amplitude_estimate.rs,
#                amplitude_tracker.rs, sawtooth_model.rs, model_sums.rs): not in the default
#                list; run by name
#
# Environment:
#   MUTANTS_OUT         results folder (default /tmp/echolock-mutants; one subfolder per
#                       module, cargo-mutants' `mutants.out` layout: outcomes.json, caught.txt,
#                       missed.txt, timeout.txt, unviable.txt)
#   MUTANTS_BUDGET_MIN  wall-time budget per module in minutes (default 120); a module cut
#                       off by it keeps the outcomes of the mutants it finished
#   MUTANTS_EXTRA       more cargo-mutants arguments, split at spaces, unquoted, e.g.
#                       `--re reduction.rs:(322|415):`
#                       to test again the mutants a new test should kill
#   MUTANTS_TIMEOUT     test timeout per mutant in seconds (default: cargo-mutants' own, 5×
#                       the unmutated tests' time, at least 30 s)
#
# The tree is copied to $MUTANTS_OUT/src/echolock and mutated there in place (one mutant at
# a time; cargo-mutants puts each file back after its mutant, and the next run copies the
# tree again). Builds go to $MUTANTS_TARGET_DIR (default $MUTANTS_OUT/target; kept between
# runs: the dependencies build once, the workspace's crates once per run, and each mutant
# then rebuilds what it touches). The facility tests look for the
# Cambridge data at `../shared/data/cambridge` beside the workspace root, so
# $MUTANTS_OUT/src/shared links to this checkout's `../shared` when it exists (otherwise
# those tests skip, as in a clone). Delete $MUTANTS_OUT when done: the build is ~2 GB.
#
# Only unit and integration tests run (`cargo test --lib --tests`): doc tests compile one
# program each, which would make every mutant minutes longer. In echolock-analysis (whose
# unit tests take ~50 s unoptimised, most of it in the ISF and sawtooth-bound tests) only the
# module's own tests run, by name: the unit tests of the module and the integration test
# written for it (the only integration test built for each mutant). A mutant those miss counts as missed even if another test would catch it.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"

version=27.1.0
if ! cargo mutants --version 2>/dev/null | grep -qx "cargo-mutants $version"; then
    cargo install --locked --version "$version" cargo-mutants
fi

out="${MUTANTS_OUT:-/tmp/echolock-mutants}"
budget_min="${MUTANTS_BUDGET_MIN:-120}"
timeout=(--minimum-test-timeout 30)
[ -z "${MUTANTS_TIMEOUT:-}" ] || timeout=(--timeout "$MUTANTS_TIMEOUT")
mkdir -p "$out/tmp" "$out/src/echolock"
if [ -d "$root/../shared" ]; then
    ln -sfn "$(cd "$root/../shared" && pwd)" "$out/src/shared"
fi
# One copy of the tree (tracked and untracked files, not ignored ones), mutated in place:
# its path stays the same from run to run, so the workspace's crates are built once and
# each mutant rebuilds only what it touches. Only files whose content differs are copied;
# then every source file of the workspace's crates is touched, because cargo-mutants puts a
# file back with its old time: the previous run's last mutant would otherwise stay built,
# and the next baseline would test it (within a run each mutant's own write rebuilds).
src="$out/src/echolock"
git ls-files -z --cached --others --exclude-standard |
    while IFS= read -r -d '' f; do
        if [ -f "$f" ] && ! cmp -s "$f" "$src/$f"; then
            mkdir -p "$src/$(dirname "$f")"
            cp "$f" "$src/$f"
        fi
    done
find "$src/crates" -name '*.rs' -exec touch {} +
export TMPDIR="$out/tmp"
export CARGO_TARGET_DIR="${MUTANTS_TARGET_DIR:-$out/target}"

a=crates/echolock-analysis/src
c=crates/echolock-core/src
loop_files=("$c/spin_rotator/**" "$c/amplitude_estimate.rs" "$c/amplitude_tracker.rs"
    "$c/sawtooth_model.rs" "$c/model_sums.rs")

# name → one line per part: the cargo-mutants arguments that select it | the test targets
# built for each mutant | the test-name filters
module_args() {
    case "$1" in
    protocol) echo "-p echolock-protocol --test-package echolock-protocol|--lib --tests|" ;;
    four-point)
        echo "-p echolock-analysis -f $a/four_point.rs --test-package echolock-analysis|--lib --test four_point_efficiency|four_point"
        echo "-p echolock-facility -f crates/echolock-facility/src/reduction.rs --test-package echolock-facility|--lib --tests|"
        ;;
    calibration) echo "-p echolock-analysis -f $a/calibration.rs --test-package echolock-analysis|--lib --test calibration_golden|calibration:: matches_scipy_curve_fit" ;;
    response) echo "-p echolock-analysis -f $a/response/** --test-package echolock-analysis|--lib --test response_properties|response:: never_panics" ;;
    core)
        local ex=""
        for f in "${loop_files[@]}"; do ex+=" -e $f"; done
        echo "-p echolock-core -f $c/** $ex --test-package echolock-core|--lib --tests|"
        ;;
    core-rewrite)
        local fs=""
        for f in "${loop_files[@]}"; do fs+=" -f $f"; done
        echo "-p echolock-core $fs --test-package echolock-core|--lib --tests|"
        ;;
    *)
        echo "tools/mutants.sh: unknown module '$1' (protocol four-point calibration response core core-rewrite)" >&2
        return 1
        ;;
    esac
}

modules=("$@")
[ ${#modules[@]} -gt 0 ] || modules=(protocol four-point calibration response core)
# The globs in the arguments are for cargo-mutants, not the shell.
set -f
status=0
for spec in "${modules[@]}"; do
    m="${spec%%:*}"
    shard=()
    [ "$m" = "$spec" ] || shard=(--shard "${spec#*:}" --sharding round-robin)
    # four-point.2: only the second part of a module
    only_part=""
    case "$m" in *.*) only_part="${m#*.}" m="${m%%.*}" ;; esac
    part=0
    while IFS='|' read -r args targets filters; do
        part=$((part + 1))
        dir="$out/$m-$part"
        if [ -n "$only_part" ] && [ "$part" != "$only_part" ]; then
            continue
        fi
        echo "== $spec ($args; $targets; tests: ${filters:-all}) → $dir"
        # shellcheck disable=SC2086 # $args, $targets, $filters and $MUTANTS_EXTRA are lists
        timeout --signal=INT "${budget_min}m" cargo mutants -d "$src" --in-place $args "${shard[@]}" ${MUTANTS_EXTRA:-} \
            "${timeout[@]}" --build-timeout 900 \
            --no-shuffle --output "$dir" -- $targets -- $filters || status=$?
        o="$dir/mutants.out"
        for k in caught missed timeout unviable; do
            printf '%s %s: %s\n' "$m-$part" "$k" "$( (cat "$o/$k.txt" 2>/dev/null || true) | wc -l)"
        done
    done < <(module_args "$m")
done
# cargo-mutants exits 2 when a mutant was missed, 3 on timeouts, 4 when the tree fails
# without mutations; 124 is the budget running out.
exit "$status"
