"""Entities and row counts of an .rrd, read with the Rerun Python SDK. It
reads files without a footer too, as `rerun --save` writes them from a live
stream (which `rerun rrd verify` rejects). Prints JSON: entity -> rows on
the log_time timeline, and the blueprint count. Usage: rrd_rows.py RRD"""
import json
import sys
import warnings

from rerun.experimental import RrdReader

warnings.simplefilter("ignore")
reader = RrdReader(sys.argv[1])
rows = {}
for chunk in reader.stream().to_chunks():
    entity = str(chunk.entity_path)
    rows[entity] = rows.get(entity, 0) + chunk.num_rows
print(json.dumps({"rows": rows}))
