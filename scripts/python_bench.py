"""The Python module's speed (issue 28), in one run:
- `Robot.fk` on 10**6 poses against the vectorized numpy FK a lab would
  write (constant-curvature arcs as 4x4 products, batched over samples, as
  scripts/peer_pipeline.py does), with their largest difference;
- `cannula.errors()` on a combined log against the CLI's `errors --format
  parquet` of it, whole processes (median of N).
Usage: python scripts/python_bench.py CANNULA_BIN COMBINED.mcap [--runs N]"""
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests", "interop"))
from arcs import LD, LP, LPD, LS, LT, W0, arm_angle  # noqa: E402

import cannula  # noqa: E402

binary, combined = sys.argv[1], sys.argv[2]
runs = int(sys.argv[sys.argv.index("--runs") + 1]) if "--runs" in sys.argv else 5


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


def numpy_fk(arm, q):
    n, phi = len(q), arm_angle(arm)
    ins, rot, prox, dist = q.T
    return (
        translation(W0 * np.cos(phi), W0 * np.sin(phi), LS + ins, n)
        @ rz(phi + rot)
        @ arc(LP, prox, np.pi / 2)
        @ translation(0, 0, LPD, n)
        @ arc(LD, dist, -np.pi / 2)
        @ translation(0, 0, LT, n)
        @ rz(np.full(n, -phi))
    )


def best(f):
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


robot = cannula.Robot.load()
lo, hi = np.array(robot.joint_limits(1)).T
q = np.random.default_rng(1).uniform(lo, hi, size=(10**6, 4))
t_np, p_np = best(lambda: numpy_fk(1, q))
t_rs, p_rs = best(lambda: robot.fk(1, q))
print(f"| `Robot.fk`, 10^6 poses | {t_rs * 1e3:.1f} ms | numpy {t_np * 1e3:.1f} ms | "
      f"{t_np / t_rs:.1f}x | largest difference {np.abs(p_np - p_rs).max():.2e} m |")

with tempfile.TemporaryDirectory() as d:
    out = os.path.join(d, "t.parquet")
    t_cli, _ = best(lambda: subprocess.run([binary, "errors", combined, "--format", "parquet", "--out", out], check=True))
    t_py, _ = best(lambda: cannula.errors(combined))
print(f"| `cannula.errors()`, combined log | {t_py * 1e3:.1f} ms | CLI {t_cli * 1e3:.1f} ms (whole process) | "
      f"{t_py / t_cli:.2f} of the CLI's time | |")
