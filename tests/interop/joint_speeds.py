"""The fastest each joint moves on a JointState topic, |dq|/dt between
consecutive messages by their header stamps, and the events of one kind, read
with mcap-ros2-support (not our reader).
Usage: joint_speeds.py LOG TOPIC [EVENT_KIND]
Prints one line per joint, `name speed last` (SI per second, and its last
value, SI), then `events N`."""
import sys

from mcap_ros2.reader import read_ros2_messages

log, topic = sys.argv[1:3]
kind = sys.argv[3] if len(sys.argv) > 3 else None
last = {}
fastest = {}
for m in read_ros2_messages(log, topics=[topic]):
    msg = m.ros_msg
    # Integer ns: a float of Unix seconds resolves only about 0.2 µs.
    t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    for name, q in zip(msg.name, msg.position):
        if name in last:
            t0, q0 = last[name]
            if t > t0:
                fastest[name] = max(fastest.get(name, 0.0), abs(q - q0) / ((t - t0) * 1e-9))
        last[name] = (t, q)
if not last:
    sys.exit(f"no {topic} messages in {log}")
for name in sorted(last):
    print(name, repr(fastest.get(name, 0.0)), repr(last[name][1]))
events = 0
if kind:
    for m in read_ros2_messages(log, topics=["/cannula/events"]):
        if m.ros_msg.kind == kind:
            events += 1
print("events", events)
