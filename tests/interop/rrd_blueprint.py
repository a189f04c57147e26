"""Reads an .rrd's blueprint with the Rerun Python SDK: each view's
components (ViewBlueprint, EyeControls3D, TimeAxis, VisibleTimeRanges) by
entity, and each container's (ContainerBlueprint: kind, display name, active
tab), as JSON; with the log, also the first and last header stamp of its
JointState and PoseStamped messages, ns, read with mcap-ros2-support.
Usage: rrd_blueprint.py RRD [LOG.mcap]"""
import json
import sys

from rerun.experimental import RrdReader

reader = RrdReader(sys.argv[1])
(blueprint,) = reader.blueprints()
store = reader.store(store=blueprint)
out, containers = {}, {}
for chunk in store.stream():
    path = str(chunk.entity_path)
    into = out if path.startswith("/view/") else containers if path.startswith("/container/") else None
    if into is None:
        continue
    batch = chunk.to_record_batch()
    for name in batch.schema.names:
        if ":" not in name:
            continue
        values = batch.column(name).to_pylist()
        if values and values[-1] is not None:
            into.setdefault(path, {})[name] = values[-1]
stamps = None
if len(sys.argv) > 2:
    from mcap_ros2.reader import read_ros2_messages

    for m in read_ros2_messages(sys.argv[2]):
        if m.channel.topic.startswith("/cannula/joints/") or m.channel.topic == "/tracker/tip_in_reference":
            s = m.ros_msg.header.stamp
            t = s.sec * 1_000_000_000 + s.nanosec
            stamps = [t, t] if stamps is None else [min(stamps[0], t), max(stamps[1], t)]
print(json.dumps({"views": out, "containers": containers, "stamps_ns": stamps}, default=str))
