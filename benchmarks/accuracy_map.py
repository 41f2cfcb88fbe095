"""The map from ``simulation.accuracy`` [rad] to the engines' tolerances, measured (docs/method.md,
"Integration engines"; docs/results.md, "Accuracy").

For each scenario it integrates a tight solution q_tight (the implicit engine at rtol 1e-10,
atol 1e-12) and then runs each engine at a ladder of tolerances rtol (atol = rtol x ATOL_RATIO),
on a 0.01 s output grid, and records max |q - q_tight| over the run (IV-C where |q3| >= 0.2 m:
near q3 = 0 its loop chatters with sensitive dependence on initial conditions, docs/method.md,
"Deviations from the paper") and the wall time (one run, after a warm-up that compiles or loads
the kernels). The ratio error / rtol is what the rule rtol = c x accuracy must bound: the rule
holds on a scenario when c x error / rtol <= 1 at every tolerance of the ladder it covers.

Scenarios: the shipped files (the paper's IV-A, IV-B, IV-C, examples/ur5.toml,
examples/panda.toml, examples/panda_cartesian.toml) and arms that do not ship: what
``armbound init`` writes for the Z1, the xArm7 and the Kinova Gen3 (state feedback; the gain
rule's gains), and the xArm7 with copied gains of benchmarks/bench_engine.py (K1 = 30 % of each
effort, K = 10: a stiff loop). RK45 (engine = "fast") is run on IV-A, IV-B, IV-C and the UR5
only (FAST_ON): on the others its steps sit at its stability limit.

    python benchmarks/accuracy_map.py [--duration S] [--scenarios B UR5 ...] [--engines implicit fast]
        [--json benchmarks/results_accuracy_map.json]

A benchmark, not a test: it asserts nothing.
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_engine import FILES as ENGINE_FILES  # noqa: E402
from bench_engine import TIGHT_TOL, on_grid, setup_of  # noqa: E402

from armbound.io.build import load  # noqa: E402
from armbound.io.starter import gains_file  # noqa: E402
from armbound.sim.simulation import simulate  # noqa: E402

#: bench_engine's files (IV-A, IV-B, IV-C, the UR5, the Panda) and the Panda's Cartesian path.
FILES = {**ENGINE_FILES, "Panda_cartesian": ROOT / "examples" / "panda_cartesian.toml"}
#: Not shipped: ``armbound init ROBOT`` (state feedback, the rule's gains).
INIT = {"init_z1": "z1", "init_xarm7": "xarm7", "init_kinova": "kinova"}
SCENARIOS = (*FILES, *INIT, "xArm7_copied")
#: Where RK45 (engine = "fast") is measured too. On the others its steps sit at its stability
#: limit: the tracking design's feedback gain on the Panda files and init's arms (the Panda:
#: 363,136 steps for 20 s at rtol 1e-3, 75 s), the copied xArm7 (262,442 steps, docs/results.md).
FAST_ON = ("A", "B", "C", "UR5")
RTOLS = (3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 1e-6)
ATOL_RATIO = 1e-2


def _setup(key: str, engine: str, rtol: float, atol: float, folder: Path):
    if key in ENGINE_FILES or key == "xArm7_copied":
        return setup_of("xArm7" if key == "xArm7_copied" else key, engine, (rtol, atol))
    if key in INIT:
        path = folder / f"{key}.toml"
        if not path.exists():
            path.write_text(gains_file(INIT[key], out=path))
        return on_grid(load(path), engine, (rtol, atol))
    return on_grid(load(FILES[key]), engine, (rtol, atol))


def _duration(key: str, folder: Path, cap: float) -> float:
    s = _setup(key, "implicit", *TIGHT_TOL, folder)
    return min(s.simulation.duration, cap)


def bench(key: str, engines: list[str], cap: float, folder: Path) -> dict:
    duration = _duration(key, folder, cap)
    t0 = time.perf_counter()
    tight = simulate(_setup(key, "implicit", *TIGHT_TOL, folder), duration=duration)
    tight_wall = time.perf_counter() - t0
    q_tight = tight.trajectory.q
    away = np.abs(q_tight[:, 2]) >= 0.2 if key == "C" else np.ones(len(q_tight), bool)
    rows = []
    for engine in engines:
        simulate(_setup(key, engine, 1e-6, 1e-8, folder), duration=0.05)  # compile or load
        for rtol in RTOLS:
            atol = rtol * ATOL_RATIO
            res = simulate(_setup(key, engine, rtol, atol, folder), duration=duration)
            q = res.trajectory.q
            err = float(np.abs(q - q_tight)[away].max()) if q.shape == q_tight.shape else float("nan")
            rows.append(
                {
                    "engine": engine,
                    "rtol": rtol,
                    "atol": atol,
                    "complete": res.complete,
                    "wall_s": res.wall_time,
                    "steps": res.stats.steps,
                    "max_dq_vs_tight": err,
                    "error_over_rtol": err / rtol,
                }
            )
            print(
                f"{key:<16}{engine:<9}{rtol:>8.0e}{res.wall_time:>9.3f}{res.stats.steps:>9d}{err:>11.2e}"
                f"{err / rtol:>9.3f}",
                flush=True,
            )
    return {
        "scenario": key,
        "duration_s": duration,
        "compared": "|q3| >= 0.2 m" if key == "C" else "all samples",
        "tight": {"rtol": TIGHT_TOL[0], "atol": TIGHT_TOL[1], "steps": tight.stats.steps, "wall_s": tight_wall},
        "runs": rows,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="at most this much simulated time [s]")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    ap.add_argument("--engines", nargs="+", default=["implicit", "fast"], choices=["implicit", "fast"])
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    args = ap.parse_args(argv)
    print(f"{'scenario':<16}{'engine':<9}{'rtol':>8}{'wall [s]':>9}{'steps':>9}{'|q-q_t|':>11}{'err/rtol':>9}")
    out = []
    with tempfile.TemporaryDirectory() as d:
        for key in args.scenarios:
            engines = [e for e in args.engines if e == "implicit" or key in FAST_ON]
            out.append(bench(key, engines, args.duration, Path(d)))
            if args.json:
                args.json.write_text(json.dumps({"atol_ratio": ATOL_RATIO, "scenarios": out}, indent=2) + "\n")
    worst: dict[str, float] = {}
    for r in out:
        for row in r["runs"]:
            if np.isfinite(row["error_over_rtol"]):
                worst[row["engine"]] = max(worst.get(row["engine"], 0.0), row["error_over_rtol"])
    for engine, w in worst.items():
        print(f"{engine}: worst max |q - q_tight| / rtol = {w:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
