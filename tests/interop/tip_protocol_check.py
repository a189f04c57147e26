"""Checks a recorded tip-space protocol with tools that are not ours: reads
the protocol file's tip_mm waypoints (tomllib), the log's commanded joints
of arm 1 (mcap-ros2-support) at each waypoint's time, and puts them through
the arc model of arcs.py. Prints, per waypoint, the distance (mm) from the
waypoint to the arc model's tip. Usage: tip_protocol_check.py PROTOCOL.toml LOG"""
import json
import sys
import tomllib

import numpy as np
from mcap_ros2.reader import read_ros2_messages

from arcs import arm_angle, tip

protocol = tomllib.load(open(sys.argv[1], "rb"))
arm = protocol.get("arm", 1)
stamps, rows = [], []
for m in read_ros2_messages(sys.argv[2], topics=["/cannula/joints/commanded"]):
    s = m.ros_msg.header.stamp
    stamps.append(s.sec * 1_000_000_000 + s.nanosec)
    by_name = dict(zip(m.ros_msg.name, m.ros_msg.position))
    rows.append([by_name[f"arm{arm}/{j}"] for j in ("insertion", "rotation", "proximal", "distal")])
stamps = np.array(stamps)
out = []
for t, x, y, z in protocol["tip_mm"]:
    k = int(np.argmin(np.abs(stamps - (stamps[0] + round(t * 1e9)))))
    ins, rot, prox, dist = rows[k]
    p = tip(arm_angle(arm), ins, rot, prox, dist)[:3, 3] * 1e3
    out.append({"t_s": t, "at_ns": int(stamps[k] - stamps[0]), "distance_mm": float(np.linalg.norm(p - [x, y, z]))})
print(json.dumps(out))
