#!/usr/bin/env bash
# Issue 21: the five hand mutations of the issue, each applied to a copy of the committed
# tree and tested with the tests of the crate that holds the mutated code
# (`cargo test -p CRATE`); each must FAIL. Prints one line per mutation and exits 1 if any
# survives. Uses a build folder of its own (MUTATIONS_TARGET_DIR, default
# /tmp/echolock-mutations-target) so that the copies do not rebuild the main one.
#
#   tools/mutations.sh            # all five (≈ 10 min on two cores, the first time)
#   tools/mutations.sh crc gamma  # some, by name
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
export CARGO_TARGET_DIR="${MUTATIONS_TARGET_DIR:-/tmp/echolock-mutations-target}"

# name | crate | file | text | replacement (fixed strings)
mutations=(
    "lockin-phase|echolock-core|crates/echolock-core/src/spin_rotator/sample.rs|sin_cos_turns(tick.turns - 0.5)|sin_cos_turns(tick.turns - 0.5 + 0.0005)"
    "var-c|echolock-analysis|crates/echolock-analysis/src/four_point.rs|(s[0][0] - 2.0 * p_re * s[0][2] + p_re * p_re * s[2][2])|(s[0][0])"
    "gamma|echolock-physics|crates/echolock-physics/src/constants.rs|= 2.037_894_569e8;|= 2.037_894_569e8 * 1.0001;"
    "sim-omega|echolock-sim|crates/echolock-sim/src/instrument.rs|omega_p: g * self.b_p,|omega_p: g * self.b_p * 1.001,"
    "crc|echolock-protocol|crates/echolock-protocol/src/frame.rs|crc::CRC_32_ISO_HDLC|crc::CRC_32_BZIP2"
)
want=("$@")
survived=0
for m in "${mutations[@]}"; do
    IFS='|' read -r name crate file text repl <<<"$m"
    if [ ${#want[@]} -gt 0 ] && [[ ! " ${want[*]} " == *" $name "* ]]; then
        continue
    fi
    copy=$(mktemp -d /tmp/echolock-mutant-XXXXXX)
    git -C "$root" archive HEAD | tar -x -C "$copy"
    python3 - "$copy/$file" "$text" "$repl" <<'PY'
import sys
path, text, repl = sys.argv[1:]
s = open(path, encoding="utf-8").read()
n = s.count(text)
if n != 1:
    sys.exit(f"tools/mutations.sh: {path}: the text to mutate occurs {n} times, not once: {text!r}")
open(path, "w", encoding="utf-8").write(s.replace(text, repl))
PY
    if (cd "$copy" && cargo test -q -p "$crate" >"$copy/test.log" 2>&1); then
        echo "SURVIVED $name ($crate): its tests pass with the mutation (log: $copy/test.log)"
        survived=$((survived + 1))
    else
        failed=$(grep -E "^test .* FAILED|panicked at" "$copy/test.log" | head -1 || true)
        echo "caught   $name ($crate): ${failed:-the build failed}"
        rm -rf "$copy"
    fi
done
if [ "$survived" -gt 0 ]; then
    echo "$survived mutation(s) survived"
    exit 1
fi
echo "all mutations caught"
