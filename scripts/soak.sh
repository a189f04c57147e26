#!/usr/bin/env bash
# Soak: record SECONDS of twin time (virtual clock) and analyze it, with peak
# memory from GNU time. Prints one Markdown row per step.
#   bash scripts/soak.sh SECONDS [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${CARGO_TARGET_DIR:-$HOME/.cache/cannula-target}/release/cannula"
secs="$1"
work="${2:-$(mktemp -d)}"
mkdir -p "$work"
proto="$work/soak-$secs.toml"
# Bend, rotate and insert in 60 s cycles for the whole span, at rest at both ends.
python3 - "$secs" > "$proto" <<'PY'
import sys
total = float(sys.argv[1])
cycles = int((total - 20) // 60)
rows = {"insertion_mm": [], "proximal_deg": [], "distal_deg": [], "rotation_deg": []}
for k in rows:
    rows[k].append((0, 0)); rows[k].append((10, 0))
for c in range(cycles):
    t0 = 10 + 60 * c
    rows["insertion_mm"] += [(t0 + 15, 10), (t0 + 45, 10), (t0 + 60, 0)]
    rows["proximal_deg"] += [(t0 + 15, 8), (t0 + 45, 8), (t0 + 60, 0)]
    rows["distal_deg"] += [(t0 + 20, 50), (t0 + 40, 50), (t0 + 60, 0)]
    rows["rotation_deg"] += [(t0 + 25, 90), (t0 + 35, 90), (t0 + 60, 0)]
end = 10 + 60 * cycles + 10
print(f'name = "soak-{int(total)}s"')
print("[joints]")
for k, pts in rows.items():
    pts.append((end, 0))
    print(f"{k} = [" + ", ".join(f"[{t}, {v}]" for t, v in pts) + "]")
PY
log="$work/soak-$secs.mcap"
measure() {
  local tmp; tmp=$(mktemp)
  /usr/bin/time -v -o "$tmp" "$@" > /dev/null 2>&1
  echo "$(awk -F': ' '/Elapsed \(wall clock\)/ {print $2}' "$tmp") $(( $(awk -F': ' '/Maximum resident set size/ {print $2}' "$tmp") / 1024 ))"
  rm -f "$tmp"
}
read -r wall peak < <(measure "$bin" record --protocol "$proto" --force --start-time 0 --out "$log")
size=$(( $(stat -c %s "$log") / 1048576 ))
echo "| record | $secs s | $size MiB | $wall | $peak MiB |"
read -r wall peak < <(measure "$bin" errors "$log" --format csv)
echo "| errors | $secs s | $size MiB | $wall | $peak MiB |"
cal=fixtures/calibrations/three-arm-tool-identify.toml
read -r wall peak < <(measure "$bin" errors "$log" --format csv --calibration "$cal")
echo "| errors --calibration | $secs s | $size MiB | $wall | $peak MiB |"
read -r wall peak < <(measure "$bin" replay "$log" --rrd "$work/soak-$secs.rrd")
echo "| replay | $secs s | $size MiB | $wall | $peak MiB |"
read -r wall peak < <(measure "$bin" replay "$log" --rrd "$work/soak-$secs-calibrated.rrd" --calibration "$cal")
echo "| replay --calibration | $secs s | $size MiB | $wall | $peak MiB |"
