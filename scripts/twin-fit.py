#!/usr/bin/env python3
"""How the twin's default magnitudes were chosen: a bounded Levenberg–Marquardt
fit of the twin's physical parameters to the paper's 11 rows (RMSE and MAE),
on log ratios, with finite-difference Jacobians from `cannula demo --json`.

    python3 scripts/twin-fit.py [--seeds 1] [--iterations 6] [--start FILE.toml] > fitted.toml

Each parameter has bounds that keep it physical (docs/twin.md says why); the
fit only chooses magnitudes inside them, never a mechanism. The result is a
TOML of overrides for `--twin-config`; the shipped defaults are its values,
rounded. Needs a release build.
"""

import argparse
import concurrent.futures as cf
import json
import math
import os
import subprocess
import sys
import tempfile

import numpy as np

BIN = os.environ.get("CANNULA_BIN") or os.path.join(
    os.environ.get("CARGO_TARGET_DIR", os.path.expanduser("~/.cache/cannula-target")), "release", "cannula"
)

# name (vector components as name[i]), lower bound, upper bound, step for the Jacobian
PARAMS = [
    ("insertion_gain_error", -0.15, 0.15, 0.01),
    ("insertion_backlash_m", 0.0, 2e-3, 1e-4),
    ("axial_pullback_m_per_rad", 0.0, 4e-3, 2e-4),
    ("proximal_backlash_m", 0.0, 0.3e-3, 2e-5),
    ("proximal_lever_error", -0.15, 0.15, 0.01),
    ("proximal_compliance", 0.0, 0.3, 0.01),
    ("distal_backlash_m", 0.0, 0.5e-3, 2e-5),
    ("distal_lever_error", -0.15, 0.15, 0.01),
    ("distal_compliance", 0.0, 0.3, 0.01),
    ("coupling_rad_per_rad", 0.0, 0.3, 0.01),
    ("coupling_friction_rad", 0.0, 0.1, 0.005),
    ("distal_twist_rad_per_rad", -1.5, 1.5, 0.05),
    ("rotation_slack_m", 0.9e-3, 3e-3, 1e-4),
    ("rotation_windup_m_per_rad", 0.0, 8e-3, 3e-4),
    ("tip_sensor_rotation_rad[0]", -0.09, 0.09, 0.005),
    ("tip_sensor_rotation_rad[1]", -0.09, 0.09, 0.005),
    ("tip_sensor_rotation_rad[2]", -0.5, 0.5, 0.02),
    ("bend_length_scale", 0.9, 1.15, 0.01),
    ("tip_sensor_offset_m[0]", -2e-3, 2e-3, 1e-4),
    ("tip_sensor_offset_m[1]", -2e-3, 2e-3, 1e-4),
    ("tip_sensor_offset_m[2]", -3e-3, 1e-3, 1e-4),
]


def config_text(values, base):
    cfg = dict(base)
    for (name, *_), v in zip(PARAMS, values):
        if name.endswith("]"):
            key, i = name[:-1].split("[")
            vec = list(cfg.get(key, [0.0, 0.0, 0.0]))
            vec[int(i)] = float(v)
            cfg[key] = vec
        else:
            cfg[name] = float(v)
    lines = []
    for k, v in cfg.items():
        if isinstance(v, list):
            lines.append(f"{k} = [{', '.join(repr(float(x)) for x in v)}]")
        else:
            lines.append(f"{k} = {v!r}")
    return "\n".join(lines) + "\n"


def rows(seed, text):
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "twin.toml")
        with open(path, "w") as f:
            f.write(text)
        out = subprocess.run(
            [BIN, "demo", "--json", "--no-calibration", "--seed", str(seed), "--out", d, "--twin-config", path],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        return json.loads(out)["rows"]


def residuals(values, base, seeds, pool):
    text = config_text(values, base)
    runs = list(pool.map(lambda s: rows(s, text), seeds))
    r = []
    for i, row in enumerate(runs[0]):
        rmse = sum(run[i]["rmse"] for run in runs) / len(runs)
        mae = sum(run[i]["mae"] for run in runs) / len(runs)
        r += [math.log(rmse / row["paper_rmse"]), math.log(mae / row["paper_mae"])]
    return np.array(r)


def main():
    import tomllib

    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--start")
    ap.add_argument("--best", help="write the best configuration so far here after each iteration")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    base = tomllib.loads(subprocess.run([BIN, "demo", "--show-twin-config"], capture_output=True, text=True).stdout)
    if args.start:
        base.update(tomllib.load(open(args.start, "rb")))

    def get(name):
        if name.endswith("]"):
            key, i = name[:-1].split("[")
            return float(base[key][int(i)])
        return float(base[name])

    x = np.array([min(max(get(n), lo), hi) for n, lo, hi, _ in PARAMS])
    lo = np.array([p[1] for p in PARAMS])
    hi = np.array([p[2] for p in PARAMS])
    step = np.array([p[3] for p in PARAMS])
    lam = 1.0
    with cf.ThreadPoolExecutor(2) as pool:
        r = residuals(x, base, seeds, pool)
        print(f"start: cost {r @ r:.4f}", file=sys.stderr)
        for it in range(args.iterations):
            # Jacobian by forward differences, two evaluations at a time.
            def column(j):
                xj = x.copy()
                h = step[j] if x[j] + step[j] <= hi[j] else -step[j]
                xj[j] += h
                return (residuals(xj, base, seeds, cf.ThreadPoolExecutor(1)) - r) / h

            with cf.ThreadPoolExecutor(2) as cols:
                jac = np.array(list(cols.map(column, range(len(x))))).T
            # Scale columns by the step so that the damping is in step units.
            js = jac * step
            g = js.T @ r
            jtj = js.T @ js
            improved = False
            for _ in range(6):
                dx = -np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-9), g) * step
                xn = np.clip(x + dx, lo, hi)
                rn = residuals(xn, base, seeds, pool)
                if rn @ rn < r @ r:
                    x, r = xn, rn
                    lam = max(lam / 3, 1e-4)
                    improved = True
                    break
                lam *= 4
            print(f"iteration {it + 1}: cost {r @ r:.4f} (lambda {lam:.3g})", file=sys.stderr)
            worst = sorted(range(len(r)), key=lambda i: -abs(r[i]))[:4]
            print("  worst: " + ", ".join(f"{i // 2}:{'rmse' if i % 2 == 0 else 'mae'} {r[i]:+.2f}" for i in worst),
                  file=sys.stderr)
            if args.best:
                with open(args.best, "w") as f:
                    f.write(config_text(x, {}))
            if not improved:
                break
    print(config_text(x, {}), end="")


if __name__ == "__main__":
    main()
