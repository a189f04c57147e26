"""cannula against the pipeline a lab would write (scripts/peer_pipeline.py), in
one run: makes a ROS 2 log (120 s, or --duration SECONDS) with mcap-ros2-support (arm 2, JointState at
100 Hz, PoseStamped at 40 Hz; tests/interop/foreign_log.py), then times whole
processes, alternating ours and theirs, and prints the medians and their ratio
as a Markdown table for BENCHMARKS.md. It also checks both give the same table.

usage: python scripts/peer_bench.py [WORKDIR] [--runs N] [--duration SECONDS] [--before BINARY]
--before times another cannula binary (the commit before's) in the same
alternation, so that a change's ratio and the one it replaces come from one run.
Runs with the interoperability venv's Python ($CANNULA_VENV, made by the tests)
and the release binary in $CARGO_TARGET_DIR (default ~/.cache/cannula-target).
"""
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

here = os.path.dirname(os.path.abspath(__file__))
repo = os.path.dirname(here)
home = os.path.expanduser("~")
target = os.environ.get("CARGO_TARGET_DIR", os.path.join(home, ".cache/cannula-target"))
venv = os.environ.get("CANNULA_VENV", os.path.join(home, ".cache/cannula-venv"))
binary = os.path.join(target, "release/cannula")
python = os.path.join(venv, "bin/python")
def option(name, default):
    return type(default)(sys.argv[sys.argv.index(name) + 1]) if name in sys.argv else default


runs = option("--runs", 7)
duration_s = option("--duration", 120)
before = option("--before", "")
positional = [
    a
    for i, a in enumerate(sys.argv[1:], 1)
    if not a.startswith("--") and sys.argv[i - 1] not in ("--runs", "--duration", "--before")
]
work = positional[0] if positional else tempfile.mkdtemp(prefix="peer-bench-")
os.makedirs(work, exist_ok=True)
needed = [(binary, "cargo build --release"), (python, "the tests (they make the venv)")]
if before:
    needed.append((before, "build the commit before into another target directory"))
for path, what in needed:
    if not os.path.exists(path):
        sys.exit(f"{path} is missing: run {what} first")

log = os.path.join(work, "peer.mcap")
subprocess.run(
    [python, os.path.join(repo, "tests/interop/foreign_log.py"), log, os.path.join(work, "expected.json"),
     "--seconds", str(duration_s), "--joint-hz", "100"],
    check=True,
)
foreign = ["--joints-topic", "/robot/joint_states", "--tip-topic", "/em/tip", "--arm", "2", "--align", "rigid"]
for joint in ["insertion", "rotation", "proximal", "distal"]:
    foreign += ["--joint-name", f"{joint}=arm2_{joint}_joint"]
peer = [python, os.path.join(here, "peer_pipeline.py"), log]


def command(name, exe, rrd):
    if name == "errors":
        return [exe, "errors", log, *foreign, "--format", "json"]
    return [exe, "replay", log, *foreign, "--rrd", os.path.join(work, rrd)]


# Each: ours, the peer's, and the commit before's (or None).
commands = {
    "errors": (command("errors", binary, ""), peer, before and command("errors", before, "")),
    "replay": (
        command("replay", binary, "ours.rrd"),
        [*peer, "--rrd", os.path.join(work, "peer.rrd")],
        before and command("replay", before, "before.rrd"),
    ),
}


def timed(cmd):
    start = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return time.perf_counter() - start, out


# The two agree before anything is timed.
_, ours_json = timed(commands["errors"][0])
_, peer_json = timed(peer)
ours_norm = next(r for r in json.loads(ours_json) if r["kind"] == "tip" and r["axis"] == "norm" and r["segment"] == "all")
peer_norm = json.loads(peer_json)["norm"]
assert ours_norm["samples"] == peer_norm["samples"], (ours_norm, peer_norm)
assert abs(ours_norm["rmse"] - peer_norm["rmse"]) < 1e-3, (ours_norm, peer_norm)
if before:
    # The commit before gives the same rows, to 1e-9.
    old_rows = json.loads(timed(commands["errors"][2])[1])
    for a, b in zip(json.loads(ours_json), old_rows, strict=True):
        assert a.keys() == b.keys(), (a, b)
        for k in a:
            same = abs(a[k] - b[k]) <= 1e-9 if isinstance(a[k], float) else a[k] == b[k]
            assert same, (k, a, b)

times = {name: ([], [], []) for name in commands}
for _ in range(runs):
    for name, cmds in commands.items():
        for cmd, out in zip(cmds, times[name]):
            if cmd:
                out.append(timed(cmd)[0])

print(f"log: {log} ({duration_s} s, {ours_norm['samples']:,} associated PoseStamped, {os.path.getsize(log) / 2**20:.1f} MiB); "
      f"{runs} alternating runs each; "
      f"norm RMSE ours {ours_norm['rmse']:.4f} mm, theirs {peer_norm['rmse']:.4f} mm")
print()
if before:
    print(f"before: {before}")
    print()
    print("| command | cannula (median) | before (median) | peer pipeline (median) | ratio | ratio before |")
    print("|---|---:|---:|---:|---:|---:|")
else:
    print("| command | cannula (median) | peer pipeline (median) | ratio |")
    print("|---|---:|---:|---:|")
for name, (ours, theirs, old) in times.items():
    a, b = statistics.median(ours), statistics.median(theirs)
    if before:
        c = statistics.median(old)
        print(f"| {name} | {a * 1e3:.1f} ms | {c * 1e3:.1f} ms | {b * 1e3:.0f} ms | {b / a:.1f}× | {b / c:.1f}× |")
    else:
        print(f"| {name} | {a * 1e3:.1f} ms | {b * 1e3:.0f} ms | {b / a:.1f}× |")
