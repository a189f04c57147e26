"""A plant that is not the twin, for `cannula calibrate`: logs written with
mcap-ros2-support (not our code) from an independent forward kinematics
(constant-curvature arcs composed as homogeneous transforms, not POE).

Arm 1 of the three-arm tool. The plant's joints are the commands delayed by
DELAY_S, scaled by a gain per joint, and passed through a centred play
(backlash: the output stays within half the width of its input, and moves
only when pushed) on each bend; the tracked tip is that FK seen from a
tracker reference placed by a known rigid transform, with white noise.

Two motions, from different seeds: train.mcap and heldout.mcap. truth.json
holds the plant's parameters and the noise floor: the error of the true
model on the held-out noisy data, registered at home as cannula does, and
rigidly (least-squares SE(3) of the positions, `--align rigid`).

With --identity-orientation every tip pose's orientation is the identity:
a position-only tracker logged as a PoseStamped, as other writers do.

usage: calibration_plant.py OUTDIR [--identity-orientation]
"""
import json
import os
import sys

import numpy as np
from mcap_ros2.writer import Writer as Ros2Writer

sys.path.insert(0, os.path.dirname(__file__))
out_dir = sys.argv[1]
IDENTITY = "--identity-orientation" in sys.argv[2:]

from arcs import JOINT_STATE, POSE_STAMPED, arm_angle, quat  # noqa: E402
from arcs import tip as arm_tip  # noqa: E402

PHI = arm_angle(1)


def tip(ins, rot, prox, dist):
    return arm_tip(PHI, ins, rot, prox, dist)


DELAY_S = 0.120
GAIN = {"insertion": 1.0, "rotation": 1.0, "proximal": 0.95, "distal": 1.08}
PLAY_RAD = {"proximal": np.radians(2.0), "distal": np.radians(3.0)}
NOISE_M = 0.02e-3
ORIENTATION_NOISE_RAD = np.radians(0.01)
JOINT_HZ, TIP_HZ, PLANT_HZ = 100.0, 40.0, 1000.0
REST_S, DURATION_S = 3.0, 150.0
JOINTS = ["insertion", "rotation", "proximal", "distal"]
RANGES = {
    "insertion": (0.0, 0.020),
    "rotation": (np.radians(-90), np.radians(90)),
    "proximal": (0.0, np.radians(25)),
    "distal": (np.radians(-45), np.radians(45)),
}


def waypoints(seed):
    """Random waypoints every 4 s within the ranges, every joint at once, from rest."""
    rng = np.random.default_rng(seed)
    times = np.arange(REST_S, DURATION_S - 4.0, 4.0)
    values = {j: rng.uniform(*RANGES[j], len(times)) for j in JOINTS}
    for j in JOINTS:
        values[j][0] = 0.0
        values[j][-1] = 0.0
    return times, values


def commanded(t, times, values):
    """Cosine interpolation between waypoints; zero before the first."""
    out = []
    for j in JOINTS:
        v = values[j]
        if t <= times[0]:
            out.append(0.0)
            continue
        if t >= times[-1]:
            out.append(v[-1])
            continue
        k = np.searchsorted(times, t) - 1
        s = (t - times[k]) / (times[k + 1] - times[k])
        w = (1 - np.cos(np.pi * s)) / 2
        out.append(v[k] + (v[k + 1] - v[k]) * w)
    return np.array(out)


def plant(times, values):
    """True joints on a fine grid: delayed, gained, through the centred plays."""
    grid = np.arange(0.0, DURATION_S + 1e-9, 1 / PLANT_HZ)
    q = np.array([commanded(t - DELAY_S, times, values) for t in grid])
    for k, j in enumerate(JOINTS):
        q[:, k] *= GAIN[j]
        half = PLAY_RAD.get(j, 0.0) / 2
        if half > 0:
            y = q[0, k]
            for i in range(len(grid)):
                y = min(max(y, q[i, k] - half), q[i, k] + half)
                q[i, k] = y
    return grid, q


def rot_from_quat(q):
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def small_rotation(v):
    a = np.linalg.norm(v)
    if a < 1e-15:
        return np.eye(3)
    k = v / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


ang = np.radians(35.0)
axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
ref_from_base = np.eye(4)
ref_from_base[:3, :3] = small_rotation(axis * ang)
ref_from_base[:3, 3] = [0.05, -0.02, -0.31]
T0 = 1_700_000_000.0
names = ["arm1_insertion_joint", "arm1_rotation_joint", "arm1_proximal_joint", "arm1_distal_joint"]


def write(path, seed):
    times, values = waypoints(seed)
    grid, q_true = plant(times, values)
    rng = np.random.default_rng(100 + seed)
    joint_t = np.arange(0.0, DURATION_S + 1e-9, 1 / JOINT_HZ)
    tip_t = np.arange(0.0, DURATION_S - 0.2, 1 / TIP_HZ) + 0.0013
    true_base = []
    tracked = []
    events = [(t, "j", commanded(t, times, values)) for t in joint_t]
    for t in tip_t:
        i = int(round(t * PLANT_HZ))
        g = tip(*q_true[i])
        m = ref_from_base @ g
        m[:3, 3] += rng.normal(0, NOISE_M, 3)
        m[:3, :3] = m[:3, :3] @ small_rotation(rng.normal(0, ORIENTATION_NOISE_RAD, 3))
        true_base.append(g)
        tracked.append(m)
        events.append((t, "p", m))
    events.sort(key=lambda e: (e[0], e[1]))
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED)
        for t, kind, value in events:
            ns = int(round((T0 + t) * 1e9))
            st = {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}
            if kind == "j":
                w.write_message("/robot/joint_states", js, {
                    "header": {"stamp": st, "frame_id": ""},
                    "name": names, "position": list(value), "velocity": [], "effort": [],
                }, log_time=ns, publish_time=ns)
            else:
                qq = [0.0, 0.0, 0.0, 1.0] if IDENTITY else quat(value)
                w.write_message("/em/tip", ps, {
                    "header": {"stamp": st, "frame_id": "em_reference"},
                    "pose": {"position": {"x": value[0, 3], "y": value[1, 3], "z": value[2, 3]},
                             "orientation": {"x": qq[0], "y": qq[1], "z": qq[2], "w": qq[3]}},
                }, log_time=ns + 2_000_000, publish_time=ns)
        w.finish()
    # The noise floor: the true model, registered at home the way cannula
    # does (mean tracked pose before the commands move, onto the true home).
    first_move = times[0]
    home = [k for k, t in enumerate(tip_t) if t < first_move]
    p_home = np.mean([tracked[k][:3, 3] for k in home], axis=0)
    qs = np.array([quat(tracked[k]) for k in home])
    qs[np.sum(qs * qs[0], axis=1) < 0] *= -1
    r_home = rot_from_quat(qs.sum(0))
    ref_from_tip_home = np.eye(4)
    ref_from_tip_home[:3, :3] = r_home
    ref_from_tip_home[:3, 3] = p_home
    base_from_ref = tip(0, 0, 0, 0) @ np.linalg.inv(ref_from_tip_home)
    e = np.array([(base_from_ref @ m)[:3, 3] - g[:3, 3] for m, g in zip(tracked, true_base)]) * 1e3
    home_floor = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
    # Rigid: Kabsch of the tracked positions onto the true ones.
    a = np.array([m[:3, 3] for m in tracked])
    b = np.array([g[:3, 3] for g in true_base])
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    e = ((a - ca) @ r.T + cb - b) * 1e3
    return home_floor, float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


write(os.path.join(out_dir, "train.mcap"), 1)
floor, rigid_floor = write(os.path.join(out_dir, "heldout.mcap"), 2)
with open(os.path.join(out_dir, "truth.json"), "w") as f:
    json.dump({
        "delay_s": DELAY_S,
        "gain": GAIN,
        "play_rad": PLAY_RAD,
        "noise_m": NOISE_M,
        "heldout_floor_norm_mm": floor,
        "heldout_rigid_floor_norm_mm": rigid_floor,
        "identity_orientation": IDENTITY,
    }, f, indent=1)
