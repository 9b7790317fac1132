#!/usr/bin/env bash
# The whole `eha friction-id fit` command (reading included) on a 1 M-sample log, static and
# memory models, against the same static fit in Python (bench/friction_scipy.py: pandas,
# scipy's savgol_filter and least_squares), interleaved in one invocation, 3 rounds; prints
# each time and the medians.
#
#   bench/friction.sh [PYTHON]     (PYTHON with pandas, pyarrow and scipy; default python3)
set -euo pipefail
cd "$(dirname "$0")/.."
py=${1:-python3}
eha=target/release/eha
cargo build --release -q --bin eha
log=runs/bench-friction-sine200
if [ ! -f "$log/summary.json" ]; then
    rm -rf "$log"
    $eha up launch/friction-sine.toml --lockstep --duration 200 --out "$log" \
        --set viewer.mode=off > /dev/null
fi
out=$(mktemp -d)
secs() { /usr/bin/time -f %e "$@" 2>&1 >/dev/null | tail -1; }
declare -A t
for round in 1 2 3; do
    t[static]+="$(secs $eha friction-id fit "$log" --model static --out "$out/s.toml") "
    t[memory]+="$(secs $eha friction-id fit "$log" --model memory --out "$out/m.toml") "
    if $py -c 'import pandas, pyarrow, scipy' 2>/dev/null; then
        t[scipy]+="$(secs $py bench/friction_scipy.py "$log") "
    fi
done
for k in static memory scipy; do
    [ -n "${t[$k]:-}" ] || { echo "$k: not run (no pandas, pyarrow and scipy for $py)"; continue; }
    med=$(echo ${t[$k]} | tr ' ' '\n' | sort -n | sed -n 2p)
    echo "$k: ${t[$k]}s; median $med s"
done
rm -rf "$out"
