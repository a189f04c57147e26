"""Lists the entities, components and timelines of an .rrd with the Rerun Python SDK."""
import json
import sys

from rerun.experimental import RrdReader

reader = RrdReader(sys.argv[1])
schema = reader.store().schema()
entities = {}
for c in schema.component_columns():
    entities.setdefault(str(c.entity_path), []).append(str(c.component))
print(json.dumps({
    "entities": entities,
    "timelines": [c.name for c in schema.index_columns()],
    "blueprints": len(reader.blueprints()),
}))
