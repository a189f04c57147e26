#!/usr/bin/env bash
# Makes what the end-to-end tests need from outside Cargo: the
# interoperability venv ($CANNULA_VENV, from tests/interop/requirements.txt),
# Foxglove's node modules ($CANNULA_NODE, from tests/interop/package.json)
# and Debian's Chromium. Each is made only when missing or stale: the venv
# keeps a copy of the requirements it was made from, the node directory one
# of package.json. The tests call this for each part on first use
# (tests/cli/util.rs: `python`, `node_modules`, `chromium`); .ci/run starts
# it for all three beside the build, so that the downloads wait on the
# network while the compiler has the cores.
#
#   bash scripts/test-env.sh [venv] [node] [chromium]    (no part: all three)
set -euo pipefail
cd "$(dirname "$0")/.."

parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(venv node chromium)
for part in "${parts[@]}"; do
  case "$part" in
    venv | node | chromium) ;;
    *) echo "unknown part '$part' (venv, node or chromium)" >&2; exit 2 ;;
  esac
done
wants() { [[ " ${parts[*]} " == *" $1 "* ]]; }

venv="${CANNULA_VENV:-$HOME/.cache/cannula-venv}"
node="${CANNULA_NODE:-$HOME/.cache/cannula-node}"
chromium="${CANNULA_CHROMIUM:-/usr/bin/chromium}"
start=$SECONDS

requirements=tests/interop/requirements.txt
if ! wants venv; then
  :
elif [ -x "$venv/bin/python" ] && cmp -s "$requirements" "$venv/cannula-requirements.txt"; then
  echo "venv: ready at $venv"
else
  [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
  "$venv/bin/python" -m pip install -q -r "$requirements"
  cp "$requirements" "$venv/cannula-requirements.txt"
  echo "venv: made at $venv ($((SECONDS - start)) s)"
fi

manifest=tests/interop/package.json
if ! wants node; then
  :
elif [ -d "$node/node_modules" ] && cmp -s "$manifest" "$node/package.json"; then
  echo "node modules: ready at $node"
else
  mkdir -p "$node"
  cp "$manifest" "$node/package.json"
  if ! npm install --no-audit --no-fund --no-package-lock --prefix "$node" >/dev/null; then
    # A half-made install is redone next time.
    rm -f "$node/package.json"
    echo "npm install failed" >&2
    exit 1
  fi
  echo "node modules: made at $node ($((SECONDS - start)) s)"
fi

if ! wants chromium; then
  :
elif [ -x "$chromium" ]; then
  echo "chromium: $chromium"
elif command -v apt-get >/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >/dev/null
  apt-get install -y -q --no-install-recommends chromium fonts-dejavu-core >/dev/null
  echo "chromium: installed ($((SECONDS - start)) s)"
else
  echo "chromium: missing, and no apt-get; the report's browser test will say so" >&2
fi
echo "${parts[*]}: ready in $((SECONDS - start)) s"
