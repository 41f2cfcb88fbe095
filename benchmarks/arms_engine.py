"""Wall time of the implicit engine on fixed-base example-robot-data arms, against the UR5's in
the same process (docs/results.md, "Other arms").

Each arm runs 20 s of state feedback in continuous time with the default network, a reference
of its own frequency and phase per joint (0.3 rad, or a quarter of the joint's range, about the
middle of its limits), starting 0.05 rad off it, and two sets of gains:

* ``rule``: the gains the rule chooses (the file leaves K and K1 out);
* ``copied``: K1 = 30 % of each effort and K = 10, what a file copied from another arm gives;
  light wrists against such K1 make the loop stiff.

Each is run with the implicit engine (the default) and the compiled RK45 (engine = "fast").
Reported per run: complete, wall time [s] (after a warm-up run that compiles the kernels), steps,
and the ratio of the wall time to the UR5's with the same gains and engine. A run is stopped
after ``--max-wall`` seconds (default 120) and reported with the time it reached.

    python benchmarks/arms_engine.py [--arms ur5 z1 ...] [--duration S] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: name -> robot section (URDF path inside example-robot-data where the name loads another arm)
ARMS = {
    "ur5": {"name": "ur5"},
    "ur3": {"urdf": "ur_description/urdf/ur3_robot.urdf"},
    "ur10": {"name": "ur10"},
    "ur10_limited": {"name": "ur10_limited"},
    "z1": {"name": "z1", "locked_joints": ["jointGripper"]},
    "xarm7": {"name": "xarm7"},
    "panda": {"name": "panda", "locked_joints": ["panda_finger_joint1", "panda_finger_joint2"]},
    "asr_twodof": {"name": "asr_twodof"},
    "finger_edu": {"name": "finger_edu"},
}


def _plant(robot: dict):
    """The plant of a robot section (as armbound.io.build loads it), for its limits and efforts."""
    from armbound.sim.plant import PinocchioPlant
    from armbound.sim.robots import robot_urdf

    locked = robot.get("locked_joints", [])
    if "name" in robot:
        urdf, pkg = robot_urdf(robot["name"])
        return PinocchioPlant.from_urdf(urdf, locked_joints=locked, package_dirs=[pkg])
    return PinocchioPlant.from_urdf(Path(robot["urdf"]), locked_joints=locked)


def raw_for(arm: str, gains: str, engine: str, duration: float) -> dict:
    from example_robot_data import getModelPath

    robot = dict(ARMS[arm])
    if "urdf" in robot:
        sub = robot["urdf"]
        robot["urdf"] = str(Path(getModelPath(sub)) / sub)
    plant = _plant(robot)
    lo, hi = np.asarray(plant.lower, float), np.asarray(plant.upper, float)
    finite = np.isfinite(lo) & np.isfinite(hi)
    mid = np.where(finite, 0.5 * (lo + hi), 0.0)
    amp = np.where(finite, np.minimum(0.3, 0.25 * (hi - lo)), 0.3)
    n = plant.n
    omega = [0.6 + 0.2 * i for i in range(n)]
    phase = [0.5 * i for i in range(n)]
    raw = {
        "name": f"{arm}_{gains}",
        "robot": robot,
        "reference": {
            "kind": "sinusoid",
            "amplitude": amp.tolist(),
            "omega": omega,
            "phase": phase,
            "offset": mid.tolist(),
        },
        "initial": {"q": [float(m + a * np.sin(p) + 0.05 * min(1.0, a / 0.3)) for m, a, p in zip(mid, amp, phase)]},
        "controller": {"kind": "state_feedback"},
        "network": {},
        "simulation": {"duration": duration, "engine": engine, "output_dt": 0.01},
    }
    if gains == "copied":
        raw["controller"].update(K=[10.0] * n, K1=[0.3 * float(e) for e in plant.effort_limit])
    return raw


def run(arm: str, gains: str, engine: str, duration: float, max_wall: float = 120.0) -> dict:
    from armbound.io.build import build
    from armbound.io.config import validate_scenario
    from armbound.sim.simulation import simulate

    try:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / f"{arm}.toml"
            raw = raw_for(arm, gains, engine, duration)
            setup = build(validate_scenario(raw, path), path)
            warm = build(validate_scenario(raw, path), path)
        simulate(warm, duration=0.05)
        start = time.perf_counter()

        def cap(t):  # stop a run that would take longer than max_wall (simulate keeps what it has)
            if time.perf_counter() - start > max_wall:
                raise KeyboardInterrupt

        res = simulate(setup, progress=cap)
    except Exception as exc:  # a robot armbound cannot drive yet: reported, not fatal
        return {"arm": arm, "gains": gains, "engine": engine, "error": " ".join(str(exc).split())[:200]}
    message = res.message
    if message == "interrupted":
        message = f"stopped after {max_wall:g} s of wall time at t = {res.trajectory.t[-1]:.3g} s"
    return {
        "arm": arm,
        "gains": gains,
        "engine": engine,
        "complete": res.complete,
        "message": message,
        "joints": setup.plant.n,
        "wall_s": res.wall_time,
        "steps": res.stats.steps,
        "rhs_calls": res.stats.nfev,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--engines", nargs="+", default=["implicit", "fast"], choices=["implicit", "fast"])
    ap.add_argument("--max-wall", type=float, default=120.0, help="stop a run after this wall time [s]")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    arms = ["ur5"] + [a for a in args.arms if a != "ur5"]
    rows = []
    base: dict = {}
    print(f"{'arm':<14}{'gains':<8}{'engine':<10}{'n':>3}{'wall [s]':>10}{'x UR5':>8}{'steps':>9}  note", flush=True)
    for gains in ("rule", "copied"):
        for engine in args.engines:
            for arm in arms:
                r = run(arm, gains, engine, args.duration, args.max_wall)
                if arm == "ur5" and "wall_s" in r:
                    base[(gains, engine)] = r["wall_s"]
                if "wall_s" in r and (gains, engine) in base:
                    r["ratio_to_ur5"] = r["wall_s"] / base[(gains, engine)]
                rows.append(r)
                if "error" in r:
                    print(
                        f"{arm:<14}{gains:<8}{engine:<10}{'':>3}{'':>10}{'':>8}{'':>9}  not run: {r['error']}",
                        flush=True,
                    )
                else:
                    note = "" if r["complete"] else r["message"]
                    print(
                        f"{arm:<14}{gains:<8}{engine:<10}{r['joints']:>3}{r['wall_s']:>10.2f}"
                        f"{r.get('ratio_to_ur5', float('nan')):>8.2f}{r['steps']:>9d}  {note}",
                        flush=True,
                    )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
