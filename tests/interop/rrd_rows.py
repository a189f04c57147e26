"""Entities and row counts of an .rrd, read with the Rerun Python SDK. It
reads files without a footer too, as `rerun --save` writes them from a live
stream (which `rerun rrd verify` rejects). Prints JSON: entity -> rows on
the log_time timeline, and the blueprint count; with --sums, also each
scalar entity's sum of values. Usage: rrd_rows.py RRD [--sums]"""
import json
import sys
import warnings

from rerun.experimental import RrdReader

warnings.simplefilter("ignore")
reader = RrdReader(sys.argv[1])
rows, sums = {}, {}
for chunk in reader.stream().to_chunks():
    entity = str(chunk.entity_path)
    rows[entity] = rows.get(entity, 0) + chunk.num_rows
    if "--sums" in sys.argv[2:]:
        batch = chunk.to_record_batch()
        if "Scalars:scalars" in batch.schema.names:
            values = batch.column("Scalars:scalars").to_pylist()
            sums[entity] = sums.get(entity, 0.0) + sum(sum(v) for v in values if v)
print(json.dumps({"rows": rows, "sums": sums}))
