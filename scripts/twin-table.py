#!/usr/bin/env python3
"""The twin against the paper: the 11 rows of `cannula demo` over seeds, and
how each row moves when one twin parameter changes.

    python3 scripts/twin-table.py [--seeds 1,2,3] [--config FILE.toml]
    python3 scripts/twin-table.py --sensitivity [--seeds 1,2,3] > table.md

Without --sensitivity it prints each row's mean over the seeds beside the paper,
with the ratio, and exits 1 if a row is outside 25 % (mean) or 40 % (any seed).
With --sensitivity it scales every real-valued parameter of the twin by 0.5 and
1.5 in turn (parameters that are 0 are set to ±50 % of nothing, so they are
skipped) and prints, for each, the relative change of every row's RMSE as a
Markdown table (docs/twin.md keeps one). Needs a release build.
"""

import argparse
import concurrent.futures as cf
import json
import os
import subprocess
import sys
import tempfile
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.environ.get("CANNULA_BIN") or os.path.join(
    os.environ.get("CARGO_TARGET_DIR", os.path.expanduser("~/.cache/cannula-target")), "release", "cannula"
)


def demo(seed, config_text):
    with tempfile.TemporaryDirectory() as d:
        cmd = [BIN, "demo", "--json", "--no-calibration", "--seed", str(seed), "--out", d]
        if config_text is not None:
            path = os.path.join(d, "twin.toml")
            with open(path, "w") as f:
                f.write(config_text)
            cmd += ["--twin-config", path]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        return json.loads(out)["rows"]


def table(seeds, config_text, jobs):
    with cf.ThreadPoolExecutor(jobs) as ex:
        runs = list(ex.map(lambda s: demo(s, config_text), seeds))
    rows = []
    for i, r in enumerate(runs[0]):
        rmse = [run[i]["rmse"] for run in runs]
        mae = [run[i]["mae"] for run in runs]
        rows.append(dict(r, rmse=sum(rmse) / len(rmse), mae=sum(mae) / len(mae), rmse_seeds=rmse, mae_seeds=mae))
    return rows


def defaults():
    out = subprocess.run([BIN, "demo", "--show-twin-config"], check=True, capture_output=True, text=True).stdout
    return tomllib.loads(out)


def toml_value(v):
    if isinstance(v, list):
        return "[" + ", ".join(repr(float(x)) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--config")
    ap.add_argument("--sensitivity", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    base_text = open(args.config).read() if args.config else None
    base = table(seeds, base_text, args.jobs)
    if not args.sensitivity:
        bad = 0
        print(f"{'row':<22} {'paper':>13} {'twin (mean)':>15} {'ratio':>11}  per seed RMSE")
        for r in base:
            ratio = (r["rmse"] / r["paper_rmse"], r["mae"] / r["paper_mae"])
            seed_ok = all(
                abs(x / r["paper_rmse"] - 1) <= 0.40 and abs(y / r["paper_mae"] - 1) <= 0.40
                for x, y in zip(r["rmse_seeds"], r["mae_seeds"])
            )
            ok = all(abs(x - 1) <= 0.25 for x in ratio) and seed_ok
            bad += not ok
            label = f"{r['kind']} {r['row']} {r['axis'] if r['kind'] == 'tip' else ''}".strip()
            print(
                f"{label:<22} {r['paper_rmse']:6.2f} {r['paper_mae']:6.2f} {r['rmse']:7.2f} {r['mae']:7.2f}"
                f" {ratio[0]:5.2f} {ratio[1]:5.2f}  {' '.join(f'{x:.2f}' for x in r['rmse_seeds'])}"
                f"{'' if ok else '  <-- out of band'}"
            )
        sys.exit(1 if bad else 0)
    params = defaults()
    if base_text:
        params.update(tomllib.loads(base_text))
    names = [k for k, v in params.items() if isinstance(v, (float, list)) and not isinstance(v, bool)]
    short = [f"{r['row'][:4]} {r['axis'][:4] if r['kind'] == 'tip' else 'j'}" for r in base]
    print("| parameter | × | " + " | ".join(short) + " |")
    print("|---|---|" + "---|" * len(base))
    for name in names:
        v = params[name]
        if (isinstance(v, float) and v == 0.0) or (isinstance(v, list) and not any(v)):
            continue
        for f in (0.5, 1.5):
            scaled = [x * f for x in v] if isinstance(v, list) else v * f
            text = "\n".join(f"{k} = {toml_value(scaled if k == name else val)}" for k, val in params.items())
            rows = table(seeds, text, args.jobs)
            cells = [f"{(r['rmse'] / b['rmse'] - 1) * 100:+.0f} %" for r, b in zip(rows, base)]
            print(f"| `{name}` | {f} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
