"""Writes a ROS 2 MCAP log the way another lab's system would (mcap-ros2-support, not our
code), and computes the expected error table independently of cannula.

Arm 2 of the three-arm tool moves through known joint motion; the "tracked" tip comes
from an independent forward kinematics (planar constant-curvature arcs, not POE) of
joints that lag the commands by LAG_S and have a gain error, plus white noise, seen
from a reference frame placed by a known rigid transform. The expected table is the
per-axis RMSE / MAE / max after a least-squares rigid fit (numpy SVD).

usage: foreign_log.py OUT.mcap EXPECTED.json [--no-tip] [--lz4] [--seconds S] [--joint-hz HZ]
(defaults: 60 s, joints at 50 Hz; scripts/peer_bench.py makes 120 s at 100 Hz)
"""
import json
import sys

import os

import numpy as np
from mcap_ros2.writer import Writer as Ros2Writer

sys.path.insert(0, os.path.dirname(__file__))

out, expected_path = sys.argv[1], sys.argv[2]
no_tip = "--no-tip" in sys.argv
from mcap.writer import CompressionType

compression = CompressionType.LZ4 if "--lz4" in sys.argv else CompressionType.ZSTD

from arcs import JOINT_STATE, POSE_STAMPED, arm_angle, quat
from arcs import tip as arm_tip

PHI = arm_angle(2)


def tip(ins, rot, prox, dist):
    return arm_tip(PHI, ins, rot, prox, dist)


def commanded(t):
    """Smooth known motion within the limits."""
    ins = 0.015 * (1 - np.cos(2 * np.pi * t / 40)) / 2
    rot = np.radians(120) * np.sin(2 * np.pi * t / 60)
    prox = np.radians(25) * (1 - np.cos(2 * np.pi * t / 30)) / 2
    dist = np.radians(60) * np.sin(2 * np.pi * t / 25)
    return np.array([ins, rot, prox, dist])


T0 = 1_700_000_000.0
def flag(name, default):
    return float(sys.argv[sys.argv.index(name) + 1]) if name in sys.argv else default


DURATION, JOINT_HZ, TIP_HZ, LAG_S, GAIN = flag("--seconds", 60.0), flag("--joint-hz", 50.0), 40.0, 0.030, 1.04
rng = np.random.default_rng(7)
# reference_from_base: a known rigid placement of the tracker's reference sensor.
ang = np.radians(35.0)
axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
R = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
ref_from_base = np.eye(4)
ref_from_base[:3, :3] = R
ref_from_base[:3, 3] = [0.05, -0.02, -0.31]

names = ["other_joint", "arm2_insertion_joint", "arm2_rotation_joint", "arm2_proximal_joint", "arm2_distal_joint"]


def stamp(t):
    ns = int(round((T0 + t) * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, ns


joint_t = np.arange(0, DURATION + 1e-9, 1 / JOINT_HZ)
joint_q = np.array([commanded(t) for t in joint_t])
tip_t = np.arange(0.5, DURATION - 0.5, 1 / TIP_HZ) + 0.0031
with open(out, "wb") as f:
    w = Ros2Writer(f, compression=compression)
    js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
    ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED)
    events = [(t, "j", q) for t, q in zip(joint_t, joint_q)]
    if not no_tip:
        for t in tip_t:
            true_q = commanded(t - LAG_S) * GAIN
            true_q[2] = min(true_q[2], np.radians(30))
            p = ref_from_base @ tip(*true_q)
            p[:3, 3] += rng.normal(0, 0.05e-3, 3)
            events.append((t, "p", p))
    events.sort(key=lambda e: e[0])
    for t, kind, value in events:
        st, ns = stamp(t)
        if kind == "j":
            w.write_message("/robot/joint_states", js, {
                "header": {"stamp": st, "frame_id": ""},
                "name": names,
                "position": [0.123] + list(value),
                "velocity": [],
                "effort": [],
            }, log_time=ns, publish_time=ns)
        else:
            q = quat(value)
            w.write_message("/em/tip", ps, {
                "header": {"stamp": st, "frame_id": "em_reference"},
                "pose": {"position": {"x": value[0, 3], "y": value[1, 3], "z": value[2, 3]},
                         "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}},
            }, log_time=ns + 2_000_000, publish_time=ns)
    w.finish()

if no_tip:
    sys.exit(0)

# The expected table, computed here: model tip at each tracker stamp from
# linearly interpolated joints, tracked positions fitted onto it by SVD.
tracked = []
model = []
for t in tip_t:
    q = np.array([np.interp(t, joint_t, joint_q[:, k]) for k in range(4)])
    model.append(tip(*q)[:3, 3])
# Re-read the noisy tracked positions exactly as written (same RNG sequence).
rng = np.random.default_rng(7)
for t in tip_t:
    true_q = commanded(t - LAG_S) * GAIN
    true_q[2] = min(true_q[2], np.radians(30))
    p = ref_from_base @ tip(*true_q)
    p[:3, 3] += rng.normal(0, 0.05e-3, 3)
    tracked.append(p[:3, 3])
A, B = np.array(tracked), np.array(model)
ca, cb = A.mean(0), B.mean(0)
H = (A - ca).T @ (B - cb)
U, S, Vt = np.linalg.svd(H)
d = np.sign(np.linalg.det(Vt.T @ U.T))
Rf = Vt.T @ np.diag([1, 1, d]) @ U.T
fitted = (Rf @ A.T).T + (cb - Rf @ ca)
e = (fitted - B) * 1e3
rows = {}
for i, axis in enumerate("xyz"):
    rows[axis] = {"rmse": float(np.sqrt(np.mean(e[:, i] ** 2))), "mae": float(np.mean(np.abs(e[:, i]))),
                  "max": float(np.max(np.abs(e[:, i]))), "samples": len(e)}
n = np.linalg.norm(e, axis=1)
rows["norm"] = {"rmse": float(np.sqrt(np.mean(n ** 2))), "mae": float(np.mean(n)), "max": float(np.max(n)), "samples": len(e)}
with open(expected_path, "w") as f:
    json.dump(rows, f)
