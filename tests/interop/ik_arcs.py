"""IK checked with the arc model of arcs.py (homogeneous transforms, not
our POE): `targets N SEED` prints N random reachable targets of arms 1 and
2 (random joints within the limits, some at a limit or straight) as JSON;
`check FILE` reads [{arm, target_mm, joints}] with the joints our `ik`
returned and prints, for each, the arc model's tip distance to the target
(mm) and whether the joints are within the limits."""
import json
import sys

import numpy as np

from arcs import arm_angle, tip

LIMITS = {  # mm or degrees, as the robot file gives them
    "insertion_mm": (0.0, 40.0),
    "rotation_deg": (-360.0, 360.0),
    "proximal_deg": (0.0, 30.0),
    "distal_deg": (-75.0, 75.0),
}


def tip_mm(arm, j):
    t = tip(arm_angle(arm), j["insertion_mm"] * 1e-3, np.radians(j["rotation_deg"]),
            np.radians(j["proximal_deg"]), np.radians(j["distal_deg"]))
    return (t[:3, 3] * 1e3).tolist()


if sys.argv[1] == "targets":
    n, rng = int(sys.argv[2]), np.random.default_rng(int(sys.argv[3]))
    out = []
    for k in range(n):
        j = {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in LIMITS.items()}
        if k % 5 == 1:  # a joint at a limit
            name = list(LIMITS)[k % 4]
            j[name] = LIMITS[name][k % 2]
        if k % 5 == 2:  # near straight: the singular pose
            j["proximal_deg"] = float(rng.uniform(0, 1e-3))
            j["distal_deg"] = float(rng.uniform(-1e-3, 1e-3))
        arm = 1 + k % 2
        out.append({"arm": arm, "target_mm": tip_mm(arm, j)})
    print(json.dumps(out))
else:
    rows = json.load(open(sys.argv[2]))
    out = []
    for r in rows:
        p = np.array(tip_mm(r["arm"], r["joints"]))
        inside = all(lo - 1e-9 <= r["joints"][k] <= hi + 1e-9 for k, (lo, hi) in LIMITS.items())
        out.append({"distance_mm": float(np.linalg.norm(p - np.array(r["target_mm"]))), "within_limits": inside})
    print(json.dumps(out))
