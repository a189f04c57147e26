"""What a lab would write instead of cannula: read a ROS 2 MCAP log with
mcap-ros2-support, evaluate the tool's forward kinematics vectorized in numpy at
the tracker's stamps, fit the tracked tip onto the model (rigid, SVD), print the
RMSE / MAE / max per axis and of the norm (mm), and, with --rrd, write the
overlays (tracked and model tip per axis, the 3D paths, the errors) with
rerun-sdk. It is the obvious vectorized implementation, not a slow one on
purpose; scripts/peer_bench.py times cannula against it.

usage: peer_pipeline.py LOG.mcap [--rrd OUT.rrd] [--arm 2] [--joints /robot/joint_states] [--tip /em/tip]
       [--names arm2_insertion_joint,arm2_rotation_joint,arm2_proximal_joint,arm2_distal_joint]
"""
import argparse
import json

import numpy as np
from mcap_ros2.reader import read_ros2_messages

# The three-arm tool (m, rad), as tests/interop/arcs.py and the paper give it.
W0, LS, LP, LPD, LD, LT = 2.3e-3, 330e-3, 5.6e-3, 8.8e-3, 5.6e-3, 3.8e-3

p = argparse.ArgumentParser()
p.add_argument("log")
p.add_argument("--rrd")
p.add_argument("--arm", type=int, default=2)
p.add_argument("--joints", default="/robot/joint_states")
p.add_argument("--tip", default="/em/tip")
p.add_argument("--names", default="arm2_insertion_joint,arm2_rotation_joint,arm2_proximal_joint,arm2_distal_joint")
args = p.parse_args()
wanted = args.names.split(",")

# --- read ---------------------------------------------------------------------
joint_t, joint_q, tip_t, tip_p = [], [], [], []
index = None
for m in read_ros2_messages(args.log, topics=[args.joints, args.tip]):
    msg = m.ros_msg
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    if m.channel.topic == args.joints:
        if index is None:
            index = [list(msg.name).index(n) for n in wanted]
        joint_t.append(stamp)
        joint_q.append([msg.position[i] for i in index])
    else:
        pos = msg.pose.position
        tip_t.append(stamp)
        tip_p.append((pos.x, pos.y, pos.z))
joint_t = np.asarray(joint_t, dtype=np.int64)
joint_q = np.asarray(joint_q)
tip_t = np.asarray(tip_t, dtype=np.int64)
tip_p = np.asarray(tip_p)
order = np.argsort(joint_t, kind="stable")
joint_t, joint_q = joint_t[order], joint_q[order]
order = np.argsort(tip_t, kind="stable")
tip_t, tip_p = tip_t[order], tip_p[order]

# --- associate: joints interpolated at the tracker stamps inside the joint span -
inside = (tip_t >= joint_t[0]) & (tip_t <= joint_t[-1])
tip_t, tip_p = tip_t[inside], tip_p[inside]
t0 = joint_t[0]
q = np.stack([np.interp(tip_t - t0, joint_t - t0, joint_q[:, k]) for k in range(4)], axis=1)


# --- forward kinematics, vectorized over samples ---------------------------------
def rz(a):
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (4, 4))
    m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1] = c, -s, s, c
    m[..., 2, 2] = m[..., 3, 3] = 1
    return m


def translation(x, y, z, n):
    m = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    m[:, 0, 3], m[:, 1, 3], m[:, 2, 3] = x, y, z
    return m


def arc(length, th, toward):
    """Constant-curvature arcs of bend `th` (one per sample) toward `toward`."""
    small = np.abs(th) < 1e-9
    safe = np.where(small, 1.0, th)
    u = np.where(small, length * th / 2, length / safe * (1 - np.cos(th)))
    z = np.where(small, length, length / safe * np.sin(th))
    c, s = np.cos(th), np.sin(th)
    planar = np.zeros(th.shape + (4, 4))
    planar[:, 0, 0], planar[:, 0, 2], planar[:, 0, 3] = c, s, u
    planar[:, 1, 1] = 1
    planar[:, 2, 0], planar[:, 2, 2], planar[:, 2, 3] = -s, c, z
    planar[:, 3, 3] = 1
    a = np.full(th.shape, toward)
    return rz(a) @ planar @ rz(-a)


n = len(q)
phi = np.radians(60.0) + (args.arm - 1) * 2 * np.pi / 3
ins, rot, prox, dist = q.T
base_from_tip = (
    translation(W0 * np.cos(phi), W0 * np.sin(phi), LS + ins, n)
    @ rz(phi + rot)
    @ arc(LP, prox, np.pi / 2)
    @ translation(0, 0, LPD, n)
    @ arc(LD, dist, -np.pi / 2)
    @ translation(0, 0, LT, n)
)
model = base_from_tip[:, :3, 3]

# --- register (rigid, SVD) and the errors -----------------------------------------
ca, cb = tip_p.mean(0), model.mean(0)
H = (tip_p - ca).T @ (model - cb)
U, S, Vt = np.linalg.svd(H)
d = np.sign(np.linalg.det(Vt.T @ U.T))
R = Vt.T @ np.diag([1, 1, d]) @ U.T
tracked = tip_p @ R.T + (cb - R @ ca)
e = (tracked - model) * 1e3
norm = np.linalg.norm(e, axis=1)
rows = {}
for name, col in [("x", e[:, 0]), ("y", e[:, 1]), ("z", e[:, 2]), ("norm", norm)]:
    rows[name] = {
        "rmse": float(np.sqrt(np.mean(col**2))),
        "mae": float(np.mean(np.abs(col))),
        "max": float(np.max(np.abs(col))),
        "samples": int(len(col)),
    }
print(json.dumps(rows))

# --- the overlays ------------------------------------------------------------------
if args.rrd:
    import rerun as rr

    rr.init("peer_pipeline", spawn=False)
    rr.save(args.rrd)
    seconds = (tip_t - t0) * 1e-9
    times = [rr.TimeColumn("time", duration=seconds)]
    for i, axis in enumerate("xyz"):
        rr.send_columns(f"plots/tip/{axis}/tracked", indexes=times, columns=rr.Scalars.columns(scalars=tracked[:, i] * 1e3))
        rr.send_columns(f"plots/tip/{axis}/model", indexes=times, columns=rr.Scalars.columns(scalars=model[:, i] * 1e3))
        rr.send_columns(f"plots/error/{axis}", indexes=times, columns=rr.Scalars.columns(scalars=e[:, i]))
    rr.send_columns("plots/error/norm", indexes=times, columns=rr.Scalars.columns(scalars=norm))
    rr.send_columns("world/tip/tracked", indexes=times, columns=rr.Points3D.columns(positions=tracked))
    rr.send_columns("world/tip/model", indexes=times, columns=rr.Points3D.columns(positions=model))
    rr.log("world/tip/tracked_path", rr.LineStrips3D([tracked]), static=True)
    rr.log("world/tip/model_path", rr.LineStrips3D([model]), static=True)
    rr.disconnect()
