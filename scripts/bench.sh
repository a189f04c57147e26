#!/usr/bin/env bash
# Whole-command benchmarks: record, errors and replay on the twin's logs, and an
# archive of 100 logs. Prints a Markdown table for BENCHMARKS.md.
#   bash scripts/bench.sh [WORKDIR]
# Needs a release build (cargo build --release) and GNU time (/usr/bin/time).
set -euo pipefail
cd "$(dirname "$0")/.."
target="${CARGO_TARGET_DIR:-$HOME/.cache/cannula-target}"
bin="$target/release/cannula"
work="${1:-$(mktemp -d)}"
mkdir -p "$work"
[ -x "$bin" ] || { echo "build first: cargo build --release" >&2; exit 1; }

# best-of-N wall and CPU seconds of a command
measure() {
  local best_wall=999999 best_cpu=0 n="$1"; shift
  for _ in $(seq "$n"); do
    local out tmp
    tmp=$(mktemp)
    /usr/bin/time -f "%e %U %S" -o "$tmp" "$@" > /dev/null 2>&1 || true
    out=$(tail -1 "$tmp")
    rm -f "$tmp"
    local wall cpu
    wall=$(echo "$out" | awk '{print $1}')
    cpu=$(echo "$out" | awk '{printf "%.2f", $2 + $3}')
    if awk "BEGIN {exit !($wall < $best_wall)}"; then best_wall=$wall; best_cpu=$cpu; fi
  done
  echo "$best_wall $best_cpu"
}

messages() { "$bin" info "$1" | awk '/^  \// {s += $3} END {print s}'; }

echo "| what | log | messages | wall (s) | CPU (s) | messages/s |"
echo "|---|---|---:|---:|---:|---:|"
for p in fk-distal proximal-sweep combined; do
  log="$work/$p.mcap"
  read -r wall cpu < <(measure 3 "$bin" record --protocol "$p" --force --start-time 0 --out "$log")
  m=$(messages "$log")
  echo "| record | $p | $m | $wall | $cpu | $(awk "BEGIN {printf \"%.0f\", $m / $wall}") |"
done
for p in fk-distal proximal-sweep combined; do
  log="$work/$p.mcap"
  m=$(messages "$log")
  read -r wall cpu < <(measure 5 "$bin" errors "$log" --format csv)
  echo "| errors | $p | $m | $wall | $cpu | $(awk "BEGIN {printf \"%.0f\", $m / $wall}") |"
  read -r wall cpu < <(measure 3 "$bin" replay "$log" --rrd "$work/$p.rrd")
  echo "| replay | $p | $m | $wall | $cpu | $(awk "BEGIN {printf \"%.0f\", $m / $wall}") |"
done

# An archive of 100 logs: every built-in protocol, different seeds.
archive="$work/archive"
if [ ! -d "$archive" ]; then
  mkdir -p "$archive"
  protocols=(proximal-sweep distal-sweep rotation-sweep insertion-sweep fk-proximal fk-distal fk-rotation fk-insertion combined workspace-sweep)
  for i in $(seq 0 99); do
    p=${protocols[$((i % 10))]}
    "$bin" record --protocol "$p" --seed "$i" --start-time 0 --out "$archive/$(printf '%03d' "$i")-$p.mcap"
  done
fi
m=0
for f in "$archive"/*.mcap; do m=$((m + $(messages "$f"))); done
read -r wall cpu < <(measure 3 "$bin" errors "$archive" --format parquet --out "$work/archive.parquet")
echo "| errors | archive of 100 logs | $m | $wall | $cpu | $(awk "BEGIN {printf \"%.0f\", $m / $wall}") |"
