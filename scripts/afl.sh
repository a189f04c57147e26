#!/usr/bin/env bash
# Coverage-guided fuzzing with AFL++ (cargo-afl, on the stable toolchain):
# builds the instrumented harness once, fuzzes each target for SECONDS from its
# committed corpus, minimizes what it found back into fuzz/corpus/<target>/,
# copies crashes and hangs to fuzz/crashes/<target>/, and prints one Markdown
# row per target from AFL++'s fuzzer_stats.
#   bash scripts/afl.sh SECONDS [TARGET...]      (default: every target)
# Needs `cargo install cargo-afl --locked` and `cargo afl config --build`
# (AFL++ is built from its source with the system's C compiler).
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:?seconds per target}"; shift || true
export CARGO_TARGET_DIR="${CANNULA_AFL_TARGET:-$HOME/.cache/cannula-afl-target}"
export AFL_SKIP_CPUFREQ=1 AFL_I_DONT_CARE_ABOUT_MISSING_CRASHES=1 AFL_NO_UI=1 AFL_QUIET=1
cargo afl build --release --manifest-path fuzz/afl/Cargo.toml >&2
bin="$CARGO_TARGET_DIR/release/cannula-afl"
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  mapfile -t targets < <("$bin" --list)
fi
work="${CANNULA_AFL_WORK:-/tmp/cannula-afl}"
mkdir -p "$work"
echo "| target | seconds | executions | execs/s | edges found | corpus (min) | crashes | hangs | last new path before the end |"
echo "|---|---|---|---|---|---|---|---|---|"
# A TOML target's dictionary: AFL++'s TOML grammar tokens and every key and
# table name of its seeds, so that mutations spell the keys our parsers know.
afl_dicts="$(find "$HOME/.local/share/afl.rs" -path '*dictionaries/toml.dict' 2>/dev/null | head -n 1)"
toml_dict() {
  local t="$1" d="$work/$1.dict"
  : >"$d"
  [ -n "$afl_dicts" ] && cat "$afl_dicts" >>"$d"
  sed -E 's/#.*//' fuzz/corpus/"$t"/seed-* 2>/dev/null \
    | grep -oE '^\s*\[\[?[A-Za-z0-9_.]+\]\]?|[A-Za-z0-9_]+\s*=' \
    | sed -E 's/^\s+//; s/\s*=$/ =/' | sort -u \
    | awk '{gsub(/"/, "\\\""); printf "k%d=\"%s\"\n", NR, $0}' >>"$d"
  echo "$d"
}
for t in "${targets[@]}"; do
  out="$work/$t"; rm -rf "$out"
  dict=()
  case "$t" in *_toml) dict=(-x "$(toml_dict "$t")") ;; esac
  # 1 s per input at most: a parser slower than that is a hang to fix.
  cargo afl fuzz -i "fuzz/corpus/$t" -o "$out" -V "$secs" -t 1000 -m none "${dict[@]}" -- "$bin" "$t" >"$work/$t.log" 2>&1 || true
  stats="$out/default/fuzzer_stats"
  if [ ! -f "$stats" ]; then echo "| $t | failed to start: see $work/$t.log | | | | | | | |"; continue; fi
  get() { awk -F': *' -v k="$1" '$1 ~ "^"k" *$" {print $2}' "$stats"; }
  # Minimize the queue into the committed corpus (seeds kept).
  min="$work/$t.min"; rm -rf "$min"
  if cargo afl cmin -i "$out/default/queue" -o "$min" -t 1000 -m none -- "$bin" "$t" >"$work/$t.cmin.log" 2>&1; then
    find "fuzz/corpus/$t" -name 'found-*' -delete
    for f in "$min"/*; do
      [ -f "$f" ] || continue
      [ "$(stat -c %s "$f")" -le 65536 ] || continue
      cp "$f" "fuzz/corpus/$t/found-$(sha256sum "$f" | cut -c1-16)"
    done
  fi
  for kind in crashes hangs; do
    for f in "$out/default/$kind"/id:*; do
      [ -f "$f" ] || continue
      mkdir -p "fuzz/crashes/$t"
      cp "$f" "fuzz/crashes/$t/afl-$kind-$(sha256sum "$f" | cut -c1-16)"
    done
  done
  # last_find is 0 when the run found nothing beyond its seeds.
  if [ "$(get last_find)" = "0" ]; then last="none"; else last="$(( $(get last_update) - $(get last_find) )) s"; fi
  echo "| $t | $secs | $(get execs_done) | $(get execs_per_sec) | $(get edges_found) | $(ls "fuzz/corpus/$t" | wc -l) | $(get saved_crashes) | $(get saved_hangs) | ${last} |"
done
