"""Wall time of the recommended 120 s learning run (the default "learning" design) on the shipped
UR5 and Panda, against the same 120 s with the former "high_gain" design and with adaptation off,
all in this process, on the fast engine, numba's cache warm.

    python benchmarks/bench_learning.py [--duration S] [--json OUT]

Each time is the median of three runs, but the high_gain one is a single run (it takes minutes).
The ratios are high_gain / learning and off / learning.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _setups(path: Path):
    from armbound.io.build import build
    from armbound.io.config import read_toml, validate_scenario
    from armbound.studies import compare

    raw = read_toml(path)
    learning = build(validate_scenario(raw, path), path)
    raw["network"] = {"design": "high_gain"}
    high = build(validate_scenario(raw, path), path)
    return {"learning": learning, "high_gain": high, "off": compare.variant(learning, "off")}


def main(argv=None) -> int:
    from armbound.sim.simulation import simulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=120.0, help="simulated time [s] (default 120)")
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    args = ap.parse_args(argv)
    results = {}
    for robot in ("ur5", "panda"):
        setups = _setups(ROOT / "examples" / f"{robot}.toml")
        simulate(setups["learning"], duration=0.05)  # fill numba's cache
        row = {}
        for name, setup in setups.items():
            walls, res = [], None
            for _ in range(1 if name == "high_gain" else 3):
                t0 = time.perf_counter()
                res = simulate(setup, duration=args.duration)
                walls.append(time.perf_counter() - t0)
            row[name] = {
                "wall_s": statistics.median(walls),
                "rhs_calls": res.stats.nfev,
                "steps": res.stats.steps,
                "complete": res.complete,
            }
        row["high_gain_over_learning"] = row["high_gain"]["wall_s"] / row["learning"]["wall_s"]
        row["off_over_learning"] = row["off"]["wall_s"] / row["learning"]["wall_s"]
        results[robot] = row
        print(
            f"{robot}: {args.duration:g} s simulated; learning {row['learning']['wall_s']:.2f} s "
            f"({row['learning']['rhs_calls']} RHS calls), high_gain {row['high_gain']['wall_s']:.2f} s "
            f"({row['high_gain']['rhs_calls']}), off {row['off']['wall_s']:.2f} s ({row['off']['rhs_calls']}); "
            f"high_gain / learning {row['high_gain_over_learning']:.2f}, off / learning "
            f"{row['off_over_learning']:.2f}",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps({"duration_s": args.duration, "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
