#!/usr/bin/env bash
# The README's test command N times in a row (default 20), one line per run:
#   bash scripts/test-loop.sh [N] > loop.txt
# A flaky test shows as a FAIL line; each run's output is kept in $TMPDIR.
set -uo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/cannula-target}"
export CANNULA_VENV="${CANNULA_VENV:-$HOME/.cache/cannula-venv}"
n="${1:-20}"
logs="$(mktemp -d)"
for i in $(seq 1 "$n"); do
  s=$(date +%s)
  if cargo test --release --workspace > "$logs/run-$i.log" 2>&1; then r=pass; else r=FAIL; fi
  counts=$(grep -h '^test result' "$logs/run-$i.log" | awk '{p+=$4; f+=$6} END {print p" passed, "f" failed"}')
  echo "run $i: $r in $(($(date +%s) - s)) s ($counts; $logs/run-$i.log)"
done
