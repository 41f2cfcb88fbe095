"""What the live view costs the integration when no page is open (docs/cli.md, "Watching a run
live").

For each gains file: the simulation (:func:`armbound.sim.simulation.simulate`) with and without
the live view's ``samples`` callback, the live view's server listening on 127.0.0.1 with no page
connected, A and B interleaved in one process after a warm-up of each, ``--repeats`` times.
Reported: the median wall time of each [s] and the median of the per-pair ratios live / plain,
and whether the two runs' time series are identical.

    python benchmarks/live_overhead.py [FILE ...] [--duration S] [--repeats N] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from armbound.io.build import load
from armbound.sim.simulation import simulate
from armbound.viz import live

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ["examples/paper_state_feedback.toml", "examples/ur5_sampled.toml", "examples/panda.toml"]


def _view(setup, duration: float) -> live.LiveView:
    p, c = setup.plant, setup.controller
    robot = {"urdf": str(p.urdf_path), "package_dirs": list(p.package_dirs), "locked_joints": list(p.locked_joints)}
    scene = live.LiveScene(robot, lambda t: c.reference(t).q, duration, setup.q0, c.torque_lower, c.torque_upper)
    return live.LiveView(scene)


def measure(path: str, duration: float, repeats: int) -> dict:
    setup = load(ROOT / path if not Path(path).is_absolute() else path)
    view = _view(setup, duration)
    view.start()
    try:
        simulate(setup, duration)  # warm-up: the kernels' cache
        simulate(setup, duration, samples=view.samples)
        plain, watched, ratios = [], [], []
        same = True
        for k in range(repeats):
            order = ("plain", "live") if k % 2 == 0 else ("live", "plain")
            walls = {}
            for which in order:
                t0 = time.perf_counter()
                r = simulate(setup, duration, samples=view.samples if which == "live" else None)
                walls[which] = time.perf_counter() - t0
                if which == "plain":
                    q_plain = r.trajectory.q
                else:
                    q_live = r.trajectory.q
            same = same and bool(np.array_equal(q_plain, q_live))
            plain.append(walls["plain"])
            watched.append(walls["live"])
            ratios.append(walls["live"] / walls["plain"])
    finally:
        view.close()
    return {
        "file": path,
        "duration_s": duration,
        "repeats": repeats,
        "plain_wall_s": statistics.median(plain),
        "live_wall_s": statistics.median(watched),
        "ratio_median": statistics.median(ratios),
        "ratios": [round(x, 4) for x in ratios],
        "identical_q": same,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", default=DEFAULT)
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows = []
    for f in args.files:
        row = measure(f, args.duration, args.repeats)
        rows.append(row)
        print(
            f"{f}: plain {row['plain_wall_s']:.3f} s, live (no page) {row['live_wall_s']:.3f} s, "
            f"ratio {row['ratio_median']:.3f} (median of {args.repeats}: {row['ratios']}), "
            f"identical q: {row['identical_q']}",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
