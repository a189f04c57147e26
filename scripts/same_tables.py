"""Two cannula binaries' error tables of the same logs, field by field: the
check that a change leaves the numbers as they were (issue 27: equal to
1e-9). Logs whose name has `peer` in it are read with the foreign ROS log's
flags (scripts/peer_bench.py's log); every other log is also compared with
`--calibration CAL` when one is given.

usage: python scripts/same_tables.py NEW_BINARY OLD_BINARY [--calibration CAL] LOG...
"""
import csv
import io
import subprocess
import sys

args = sys.argv[1:]
calibration = None
if "--calibration" in args:
    i = args.index("--calibration")
    calibration = args[i + 1]
    del args[i : i + 2]
if len(args) < 3:
    sys.exit(__doc__)
new, old, logs = args[0], args[1], args[2:]
foreign = ["--joints-topic", "/robot/joint_states", "--tip-topic", "/em/tip", "--arm", "2", "--align", "rigid"]
for joint in ["insertion", "rotation", "proximal", "distal"]:
    foreign += ["--joint-name", f"{joint}=arm2_{joint}_joint"]
cases = []
for log in logs:
    if "peer" in log:
        cases.append([log] + foreign)
    else:
        cases.append([log])
        if calibration:
            cases.append([log, "--calibration", calibration])

worst = 0.0
for case in cases:
    tables = []
    for binary in (new, old):
        o = subprocess.run([binary, "errors", *case, "--format", "csv"], capture_output=True, text=True)
        if o.returncode not in (0, 3):
            sys.exit(f"{binary} errors {' '.join(case)}: exit {o.returncode}\n{o.stderr}")
        tables.append(list(csv.reader(io.StringIO(o.stdout))))
    a, b = tables
    if len(a) != len(b) or a[0] != b[0]:
        sys.exit(f"{' '.join(case)}: {len(a)} rows against {len(b)}, or other columns")
    largest = 0.0
    for row_a, row_b in zip(a[1:], b[1:]):
        for x, y in zip(row_a, row_b):
            try:
                largest = max(largest, abs(float(x) - float(y)))
            except ValueError:
                if x != y:
                    sys.exit(f"{' '.join(case)}: {x!r} against {y!r}")
    worst = max(worst, largest)
    shown = " ".join(case[:1] + (["--calibration"] if "--calibration" in case else []))
    print(f"{shown}: {len(a) - 1} rows, largest difference {largest:.3g}")
print(f"largest difference of all: {worst:.3g}")
if worst > 1e-9:
    sys.exit("the tables differ by more than 1e-9")
