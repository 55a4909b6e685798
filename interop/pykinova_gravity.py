#!/usr/bin/env python3
"""Gen3 gravity torques from an outside model, pyKinovaGen3 0.2.0 (PyPI, MIT).

Draws 120 poses (fixed seed; j2, j4, j6 within the Gen3 joint limits, the
rest uniform in [-pi, pi]) and computes pyKinovaGen3's gravity term
`kinova_gen3.dynamics.gravity.gravity(q)` (arm links only, no hand,
g = 9.80665 m/s^2). Its conventions are ours as they stand: the same joint
zeros and axis directions (no angle offsets) and the same sign (the torque
each actuator applies about its own +z to hold the pose, tau = dV/dq), so
no conversion is applied.

  --write PATH  write the fixture {"source", "g", "poses": [{"q", "tau"}]}
  --check PATH  recompute tau at the fixture's q; exit 1 if any differs by
                more than 1e-9 N*m (the max is printed either way)

CI (interop/run.sh) runs `--check tests/fixtures/pykinova_gravity.json` in
the interop venv (interop/requirements.txt pins pyKinovaGen3); the Rust test
suite reads the same fixture and requires `Gen3::gravity_torques(q, &[])`
within 0.02 N*m of it (src/arm.rs).
"""

import argparse
import json
import sys
from importlib.metadata import version

import numpy as np
from kinova_gen3.dynamics.gravity import gravity

SOURCE = "pyKinovaGen3 0.2.0"
G = 9.80665  # pyKinovaGen3 hard-codes this value
SEED = 20240607
N_POSES = 120
# Joint limits (deg) where the Gen3 has them; the others turn continuously.
LIMITS_DEG = [180.0, 128.9, 180.0, 147.8, 180.0, 120.3, 180.0]
TOLERANCE = 1e-9


def poses():
    lim = np.radians(LIMITS_DEG)
    return np.random.default_rng(SEED).uniform(-lim, lim, size=(N_POSES, 7))


def holding_torque(q):
    # pyKinovaGen3's G(q) already is our holding torque about each joint's +z.
    return [float(t) for t in gravity(q)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", metavar="PATH")
    mode.add_argument("--check", metavar="PATH")
    args = ap.parse_args()
    if version("pyKinovaGen3") != "0.2.0":
        sys.exit(f"need pyKinovaGen3 0.2.0, found {version('pyKinovaGen3')}")

    if args.write:
        fixture = {
            "source": SOURCE,
            "g": G,
            "poses": [{"q": [float(v) for v in q], "tau": holding_torque(q)} for q in poses()],
        }
        with open(args.write, "w") as f:
            json.dump(fixture, f, indent=1)
            f.write("\n")
        print(f"wrote {len(fixture['poses'])} poses to {args.write}")
        return 0

    with open(args.check) as f:
        fixture = json.load(f)
    if fixture["source"] != SOURCE or fixture["g"] != G or len(fixture["poses"]) != N_POSES:
        print(f"{args.check}: unexpected source, g or pose count")
        return 1
    worst = max(
        abs(a - b)
        for p in fixture["poses"]
        for a, b in zip(holding_torque(np.array(p["q"])), p["tau"], strict=True)
    )
    print(f"max |tau - fixture| = {worst:.3e} N*m over {N_POSES} poses (limit {TOLERANCE:g})")
    return 0 if worst <= TOLERANCE else 1


if __name__ == "__main__":
    sys.exit(main())
