#!/usr/bin/env python3
"""Two or more cannula binaries on one command, run in turn (A, B, A, B, ...).

    python3 scripts/ab_bench.py COMMAND LOG RUNS BIN... [--flags "FLAGS"]

COMMAND is `errors` (its table goes to a scratch file) or `replay` (each
binary writes, and so replaces, an .rrd of its own, as a user's second
replay does). FLAGS are added to every run: for the peer bench's foreign
log, `--joints-topic /robot/joint_states --tip-topic /em/tip --arm 2
--align rigid --joint-name insertion=arm2_insertion_joint ...`.

Prints, per binary, the wall-clock median, mean and minimum, and the median
CPU time (user + system, from wait4). On a machine whose speed drifts
between minutes, runs taken in turn compare binaries; blocks of runs one
after the other (hyperfine's) compare the minutes they ran in.
"""

import argparse
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("command", choices=["errors", "replay"])
    p.add_argument("log")
    p.add_argument("runs", type=int)
    p.add_argument("binaries", nargs="+")
    p.add_argument("--flags", default="", help="added to every run (one string)")
    a = p.parse_args()
    flags = shlex.split(a.flags)
    work = tempfile.mkdtemp(prefix="cannula-ab-")
    try:
        return run(a, flags, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def run(a, flags, work) -> int:
    times = {b: ([], []) for b in a.binaries}
    for _ in range(a.runs):
        for k, binary in enumerate(a.binaries):
            out = os.path.join(work, f"{k}.rrd" if a.command == "replay" else f"{k}.txt")
            dest = ["--rrd", out] if a.command == "replay" else ["--out", out]
            start = time.perf_counter()
            proc = subprocess.Popen(
                [binary, a.command, a.log, *flags, *dest],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            _, status, usage = os.wait4(proc.pid, 0)
            wall = time.perf_counter() - start
            if os.waitstatus_to_exitcode(status) != 0:
                print(f"{binary} {a.command} {a.log}: exit {os.waitstatus_to_exitcode(status)}", file=sys.stderr)
                print(proc.stderr.read().decode(errors="replace"), file=sys.stderr)
                return 1
            times[binary][0].append(wall * 1e3)
            times[binary][1].append((usage.ru_utime + usage.ru_stime) * 1e3)
    for binary, (wall, cpu) in times.items():
        print(
            f"{binary}: wall median {statistics.median(wall):.2f} ms "
            f"(mean {statistics.mean(wall):.2f}, min {min(wall):.2f}), "
            f"CPU median {statistics.median(cpu):.2f} ms, {len(wall)} runs"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
