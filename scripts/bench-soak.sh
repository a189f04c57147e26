#!/usr/bin/env bash
# The fault soak of the bench: MINUTES of `cannula emulate bench` with a fault
# a minute (Aurora unplug, board stall, bad CRC, board NAK, a flood of forged
# datagrams, a replayed datagram) while `record` takes keyed UDP commands.
# Prints the checks as JSON (tests/interop/bench_soak.py says what each is).
#   bash scripts/bench-soak.sh MINUTES [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${CARGO_TARGET_DIR:-$HOME/.cache/cannula-target}/release/cannula"
py="${CANNULA_VENV:-$HOME/.cache/cannula-venv}/bin/python"
exec "$py" tests/interop/bench_soak.py "$bin" "$1" "${2:-$(mktemp -d)}"
