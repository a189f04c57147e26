"""MD5 of a joint topic's positions, read with mcap-ros2-support (not our
code), and the message count: two logs whose digests agree moved the same
joints. Usage: joint_digest.py LOG TOPIC. Prints JSON."""
import hashlib
import json
import sys

from mcap_ros2.reader import read_ros2_messages

digest, count = hashlib.md5(), 0
for m in read_ros2_messages(sys.argv[1], topics=[sys.argv[2]]):
    digest.update(repr(list(m.ros_msg.position)).encode())
    count += 1
print(json.dumps({"md5": digest.hexdigest(), "messages": count}))
