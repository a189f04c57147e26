#!/usr/bin/env bash
# Archive scale: record N logs on the twin (10 protocols × seeds), then time
# `cannula errors DIR` over them, with peak memory. Prints one Markdown row.
#   bash scripts/archive.sh N [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${CARGO_TARGET_DIR:-$HOME/.cache/cannula-target}/release/cannula"
n="$1"
work="${2:-$(mktemp -d)}"
dir="$work/archive-$n"
protocols=(proximal-sweep distal-sweep rotation-sweep insertion-sweep fk-proximal fk-distal fk-rotation fk-insertion combined workspace-sweep)
if [ ! -d "$dir" ]; then
  mkdir -p "$dir"
  for i in $(seq 0 $((n - 1))); do
    p=${protocols[$((i % 10))]}
    echo "$bin record --protocol $p --seed $i --start-time 0 --out $dir/$(printf '%04d' "$i")-$p.mcap"
  done | xargs -P 2 -I{} sh -c '{}'
fi
bytes=$(du -sb "$dir" | cut -f1)
tmp=$(mktemp)
/usr/bin/time -v -o "$tmp" "$bin" errors "$dir" --format parquet --out "$work/archive-$n.parquet" > /dev/null 2>&1
wall=$(awk -F': ' '/Elapsed \(wall clock\)/ {print $2}' "$tmp")
user=$(awk -F': ' '/User time/ {print $2}' "$tmp")
sys=$(awk -F': ' '/System time/ {print $2}' "$tmp")
peak=$(awk -F': ' '/Maximum resident set size/ {print $2}' "$tmp")
cpu=$(awk "BEGIN {printf \"%.1f\", $user + $sys}")
echo "| $n | $((bytes / 1048576)) MiB | $wall | $cpu | $((peak / 1024)) MiB |"
rm -f "$tmp"
