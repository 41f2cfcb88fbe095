"""What the live view costs the integration when no page is open (docs/cli.md, "Watching a run
live").

For each gains file: the simulation (:func:`armbound.sim.simulation.simulate`) without the live
view (plain), with its ``samples`` callback alone (no server), and with the live view as
``--live`` runs it (its server listening on 127.0.0.1, no page connected), interleaved in one
process (each first, second and third in turn) after a warm-up of each, ``--repeats`` times.
Reported: the median wall time of each [s], the median of the per-repeat ratios to plain, and
whether the runs' time series are identical.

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
    idle = _view(setup, duration)  # the callback alone: no server
    view = _view(setup, duration)
    view.start()
    callbacks = {"plain": None, "callback": idle.samples, "live": view.samples}
    try:
        for f in callbacks.values():  # warm-up: the kernels' cache
            simulate(setup, duration, samples=f)
        walls: dict[str, list[float]] = {k: [] for k in callbacks}
        same = True
        names = list(callbacks)
        for k in range(repeats):
            order = names[k % 3 :] + names[: k % 3]  # each first, second and third in turn
            q = {}
            for which in order:
                t0 = time.perf_counter()
                r = simulate(setup, duration, samples=callbacks[which])
                walls[which].append(time.perf_counter() - t0)
                q[which] = r.trajectory.q
            same = same and all(np.array_equal(q["plain"], q[w]) for w in names)
    finally:
        view.close()
    ratio = {w: [a / b for a, b in zip(walls[w], walls["plain"])] for w in ("callback", "live")}
    return {
        "file": path,
        "duration_s": duration,
        "repeats": repeats,
        "plain_wall_s": statistics.median(walls["plain"]),
        "callback_wall_s": statistics.median(walls["callback"]),
        "live_wall_s": statistics.median(walls["live"]),
        "callback_ratio_median": statistics.median(ratio["callback"]),
        "ratio_median": statistics.median(ratio["live"]),
        "ratios": [round(x, 4) for x in ratio["live"]],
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
            f"ratio {row['ratio_median']:.3f} (median of {args.repeats}: {row['ratios']}); the callback "
            f"alone (no server) {row['callback_wall_s']:.3f} s, ratio {row['callback_ratio_median']:.3f}; "
            f"identical q: {row['identical_q']}",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
