"""The cost of a piecewise reference in the fast engine: the shipped UR5 file with its sinusoid,
against the same motion as a C2 piecewise quintic (the sinusoid tabulated every 10 ms, then read
by the compiled kernels through a segment search), in this process, numba's cache warm.

    python benchmarks/bench_reference.py [--duration S] [--json OUT]

Both runs take the same steps (the two references agree to 1e-10 rad), so the ratio is the cost
per RHS evaluation of the piecewise reference over the sinusoid. Each time is the median of five.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    from armbound.control.reference import tabulate
    from armbound.io.build import load
    from armbound.sim.simulation import simulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated time [s] (default 20)")
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    a = ap.parse_args(argv)
    sine = load(ROOT / "examples" / "ur5.toml")
    c = sine.controller
    table = tabulate(c.reference, a.duration + 1.0, step=1e-2)
    piecewise = dataclasses.replace(sine, controller=dataclasses.replace(c, reference=table))
    runs = {"sinusoid": sine, "piecewise": piecewise}
    for s in runs.values():  # compile and warm
        simulate(s, 0.05)
    walls = {k: [] for k in runs}
    steps = {}
    for _ in range(5):
        for k, s in runs.items():
            t0 = time.perf_counter()
            r = simulate(s, a.duration)
            walls[k].append(time.perf_counter() - t0)
            steps[k] = (r.stats.steps, r.stats.nfev)
            assert r.complete, r.message
    med = {k: statistics.median(v) for k, v in walls.items()}
    out = {
        "duration_s": a.duration,
        "wall_s": med,
        "steps_rhs": steps,
        "ratio_piecewise_over_sinusoid": med["piecewise"] / med["sinusoid"],
        "segments": int(len(table.knots) - 1),
    }
    print(
        f"UR5, {a.duration:g} s, median of 5: sinusoid {med['sinusoid']:.3f} s, piecewise "
        f"{med['piecewise']:.3f} s ({out['segments']} segments): ratio {out['ratio_piecewise_over_sinusoid']:.3f}; "
        f"steps / RHS {steps['sinusoid']} and {steps['piecewise']}"
    )
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
