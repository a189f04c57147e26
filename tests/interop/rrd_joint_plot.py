"""Checks that a replay's joint plot draws every joint sample of the log: the
log read with mcap-ros2-support, the .rrd with the Rerun SDK. The plot may
leave out rows inside a run of equal values (its line is straight there), so
the check is on the line the viewer draws: at every sample's stamp
(`device_time`), the plotted polyline, interpolated between its rows, equals
the sample's position (scaled to display units), and every plotted row is a
sample's. An entity holds several series, one scalar each per row: SERIES is
found by its name in the entity's static `SeriesLines:names` (the legend).
Prints JSON: samples, plotted rows, largest difference.
Usage: rrd_joint_plot.py LOG TOPIC JOINT_NAME RRD ENTITY SERIES SCALE"""
import bisect
import json
import sys
import warnings

from mcap_ros2.reader import read_ros2_messages
from rerun.experimental import RrdReader

warnings.simplefilter("ignore")
log, topic, name, rrd, entity, series, scale = sys.argv[1:8]
scale = float(scale)

samples = []
for m in read_ros2_messages(log, topics=[topic]):
    msg = m.ros_msg
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    samples.append((stamp, msg.position[list(msg.name).index(name)] * scale))

names, columns = None, []
for chunk in RrdReader(rrd).stream().to_chunks():
    if str(chunk.entity_path) != entity:
        continue
    batch = chunk.to_record_batch()
    if "SeriesLines:names" in batch.schema.names:
        names = [n for row in batch.column("SeriesLines:names").to_pylist() if row for n in row]
    if "device_time" in batch.schema.names:
        columns.append((batch.column("device_time").cast("int64").to_pylist(),
                        batch.column("Scalars:scalars").to_pylist()))
if names is None or series not in names:
    sys.exit(f"{entity} names no series {series!r} (its SeriesLines:names: {names})")
k = names.index(series)
rows = []
for times, values in columns:
    for t, v in zip(times, values):
        if len(v) != len(names):
            sys.exit(f"{entity}: a row of {len(v)} scalars for {len(names)} series")
        rows.append((t, v[k]))
rows.sort()
if not rows or not samples:
    sys.exit(f"no rows ({len(rows)}) or no samples ({len(samples)})")

t_rows = [t for t, _ in rows]
worst = 0.0
for t, want in samples:
    k = bisect.bisect_left(t_rows, t)
    if k < len(rows) and t_rows[k] == t:
        got = rows[k][1]
    elif 0 < k < len(rows):
        (t0, v0), (t1, v1) = rows[k - 1], rows[k]
        got = v0 + (v1 - v0) * (t - t0) / (t1 - t0)
    else:
        sys.exit(f"sample at {t} ns lies outside the plotted rows ({t_rows[0]}..{t_rows[-1]})")
    worst = max(worst, abs(got - want))
stamps = {t for t, _ in samples}
strays = [t for t in t_rows if t not in stamps]
if strays:
    sys.exit(f"{len(strays)} plotted rows are no sample's, the first at {strays[0]} ns")
print(json.dumps({"samples": len(samples), "rows": len(rows), "max_abs_diff": worst}))
