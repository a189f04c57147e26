"""Largest value of one joint on a JointState topic, read with mcap-ros2-support
(not our reader). Usage: read_topic_max.py LOG TOPIC JOINT"""
import sys

from mcap_ros2.reader import read_ros2_messages

log, topic, joint = sys.argv[1:4]
best = None
for m in read_ros2_messages(log, topics=[topic]):
    msg = m.ros_msg
    i = list(msg.name).index(joint)
    v = msg.position[i]
    best = v if best is None else max(best, v)
if best is None:
    sys.exit(f"no {topic} messages in {log}")
print(best)
