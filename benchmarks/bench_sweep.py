"""Speed-up of `armbound sweep` on this machine: a 16-case sweep on the local Dask cluster (one
process per core) against the same cases run one after the other in one process.

    python benchmarks/bench_sweep.py [--sweep FILE] [--json OUT]

Both runs start warm: numba's cache is filled first, and the sequential run goes second. The
ratio is sequential wall time / sweep wall time, both measured here in one process.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    from armbound.studies.sweep import load_sweep, run_case, run_sweep

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", type=Path, default=ROOT / "examples" / "sweeps" / "ur5_k1_payload.toml")
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    args = ap.parse_args(argv)
    sweep = load_sweep(args.sweep)
    run_case(str(sweep.base), sweep.cases[0].params, 0.05)  # fill numba's cache
    out = Path(tempfile.mkdtemp())
    try:
        t0 = time.perf_counter()
        rows = run_sweep(sweep, out / "sweep", progress=False, figures=False)
        t_sweep = time.perf_counter() - t0
    finally:
        shutil.rmtree(out)
    t0 = time.perf_counter()
    alone = [
        run_case(str(sweep.base), c.params, sweep.duration, sweep.window, sweep.learning_gain) for c in sweep.cases
    ]
    t_seq = time.perf_counter() - t0
    same = all([j["rms_z1"] for j in a["joints"]] == [j["rms_z1"] for j in r["joints"]] for a, r in zip(alone, rows))
    res = {
        "cases": len(sweep.cases),
        "cores": os.cpu_count(),
        "sweep_wall_s": t_sweep,
        "sequential_wall_s": t_seq,
        "speedup": t_seq / t_sweep,
        "same_metrics": same,
        "sweep_file": str(args.sweep.relative_to(ROOT)),
    }
    print(
        f"{res['cases']} cases on {res['cores']} cores: sweep {t_sweep:.1f} s, one by one {t_seq:.1f} s, "
        f"speed-up {res['speedup']:.2f}x; identical metrics: {same}"
    )
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
