"""Learning per pass: the frozen gain after 1, 2, 5 and 20 passes of a periodic reference.

    python benchmarks/passes.py [--passes 1 2 5 20] [--json OUT] FILE [FILE ...]

For each gains file (a sinusoidal reference: one pass is its period), the network learns for N
passes; then, as `armbound compare` does, the final state continues along the reference for one
more pass two ways, with the final weights frozen and with none (gamma = 0 both), and the
frozen gain is RMS(zero) / RMS(frozen) of z1 over that pass, the geometric mean over the
joints. The twin gain is RMS(twin) / RMS(nn) over the last pass of the learning run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _rms(result, t0: float, t1: float) -> np.ndarray:
    tr = result.trajectory
    m = (tr.t >= t0) & (tr.t <= t1)
    return np.sqrt(np.mean(tr.z1[m] ** 2, axis=0))


def main(argv=None) -> int:
    from armbound.io.build import load
    from armbound.sim.simulation import simulate
    from armbound.studies import compare

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--passes", nargs="+", type=int, default=[1, 2, 5, 20])
    ap.add_argument("--twin", action="store_true", help="also run the one-node twin")
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    args = ap.parse_args(argv)
    results = {}
    for f in args.files:
        setup = load(f, meshes_required=False)
        period = setup.controller.reference.period()
        if period is None:
            raise SystemExit(f"{f}: the reference has no period")
        row = {"period_s": period, "design": None}
        net = setup.controller.network
        row["feedback"] = bool(net.feedback is not None and np.any(net.feedback))
        for n in args.passes:
            d = n * period
            res = simulate(setup, duration=d)
            if not res.complete:
                row[str(n)] = {"error": res.message}
                continue
            out = {}
            rms = {}
            for name in ("frozen", "zero"):
                v = compare.variant(setup, name, d, res.final_state, d)
                rms[name] = _rms(simulate(v, duration=period), 0.0, period)
            out["frozen_gain"] = compare.geometric_mean_ratio(rms["zero"], rms["frozen"])
            if args.twin:
                twin = simulate(compare.variant(setup, "twin", d), duration=d)
                out["twin_gain"] = compare.geometric_mean_ratio(_rms(twin, d - period, d), _rms(res, d - period, d))
            row[str(n)] = out
            print(
                f"{f.name}: {n} passes of {period:.3g} s: " + ", ".join(f"{k} {v:.3g}" for k, v in out.items()),
                flush=True,
            )
        results[str(f)] = row
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
