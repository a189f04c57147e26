"""Reads every topic of a log with mcap-ros2-support (not our code) and prints a JSON summary."""
import json
import sys
from collections import Counter

from mcap_ros2.reader import read_ros2_messages

counts = Counter()
first = {}
for m in read_ros2_messages(sys.argv[1]):
    topic = m.channel.topic
    counts[topic] += 1
    if topic in first:
        continue
    msg = m.ros_msg
    if topic.startswith("/cannula/joints/"):
        first[topic] = {"name": list(msg.name), "position": list(msg.position), "stamp_sec": msg.header.stamp.sec}
    elif topic == "/cannula/motors/encoders":
        first[topic] = {"name": list(msg.name), "counts": list(msg.counts)}
    elif topic == "/tracker/frames":
        first[topic] = {
            "frame_number": msg.frame_number,
            "sensors": [
                {"name": s.name, "status": s.status, "port_handle": s.port_handle, "rms_error_m": s.rms_error_m,
                 "z": s.pose.position.z}
                for s in msg.sensors
            ],
        }
    elif topic == "/tracker/tip_in_reference":
        p = msg.pose
        first[topic] = {"frame_id": msg.header.frame_id,
                        "position": [p.position.x, p.position.y, p.position.z],
                        "orientation": [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]}
    elif topic == "/tf_static":
        t = msg.transforms[0]
        first[topic] = {"parent": t.header.frame_id, "child": t.child_frame_id}
print(json.dumps({"counts": counts, "first": first}))
