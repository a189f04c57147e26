"""Entities and row counts of an .rrd, read with the Rerun Python SDK. It
reads files without a footer too, as `rerun --save` writes them from a live
stream (which `rerun rrd verify` rejects). Prints JSON: entity -> rows on
the log_time timeline and static rows (a plot's legend, its static series
names and colours, is not counted); with --sums, also each scalar entity's
sum of values (of every series in its rows).

With --plotted, the rows are those that change what the viewer shows, in
log-time order: of a plotted series, a row is left out when it lies inside a
run of equal values (the line between the run's ends passes through it); of
a line strip (a backbone, shown latest-at), when it equals the row before.
A replay written in windows keeps a few such rows at its windows' edges;
with --plotted, it and a whole replay compare equal when they draw the same.
Usage: rrd_rows.py RRD [--sums] [--plotted]"""
import json
import sys
import warnings

from rerun.experimental import RrdReader

warnings.simplefilter("ignore")
reader = RrdReader(sys.argv[1])
flags = sys.argv[2:]
rows, sums = {}, {}
series = {}  # entity -> (component, [(log_time, order read, value)]) for --plotted
order = 0
for chunk in reader.stream().to_chunks():
    entity = str(chunk.entity_path)
    batch = chunk.to_record_batch()
    names = batch.schema.names
    components = [n for n in names if ":" in n]
    if components and all(n.startswith("SeriesLines:") for n in components):
        continue  # a plot's legend (static names and colours), not rows
    component = next((c for c in ("Scalars:scalars", "LineStrips3D:strips") if c in names), None)
    if "--plotted" in flags and component and "log_time" in names:
        times = batch.column("log_time").cast("int64").to_pylist()
        values = batch.column(component).to_pylist()
        got = series.setdefault(entity, (component, []))[1]
        for t, v in zip(times, values):
            if v is not None:
                got.append((t, order, v))
                order += 1
        continue
    rows[entity] = rows.get(entity, 0) + chunk.num_rows
    if "--sums" in flags and component == "Scalars:scalars":
        values = batch.column(component).to_pylist()
        sums[entity] = sums.get(entity, 0.0) + sum(sum(v) for v in values if v)
for entity, (component, got) in series.items():
    got.sort(key=lambda r: (r[0], r[1]))
    values = [v for _, _, v in got]
    if component == "LineStrips3D:strips":
        kept = [v for k, v in enumerate(values) if k == 0 or v != values[k - 1]]
    else:
        n = len(values)
        kept = [v for k, v in enumerate(values)
                if k == 0 or k == n - 1 or v != values[k - 1] or v != values[k + 1]]
    rows[entity] = rows.get(entity, 0) + len(kept)
    if "--sums" in flags and component == "Scalars:scalars":
        sums[entity] = sums.get(entity, 0.0) + sum(sum(v) for v in kept if v)
print(json.dumps({"rows": rows, "sums": sums}))
