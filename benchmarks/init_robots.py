"""`armbound init` followed by `armbound run` on every example-robot-data robot armbound can drive.

For each robot `armbound robots` lists as drivable, writes the gains file `armbound init` writes
(state feedback), runs it for 10 s (or ``--duration``) through the command line, and records
whether init succeeded, the run's status, whether every torque stayed inside its bounds, and the
worst joint's max |z1| over the run's metrics window. Prints a table and writes
benchmarks/results_init_robots.json.

    python benchmarks/init_robots.py [--duration S]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
from pathlib import Path

from armbound.cli import main
from armbound.sim.robots import describe, known_robots

HERE = Path(__file__).parent


def run_one(name: str, folder: Path, duration: float) -> dict:
    gains = folder / f"{name}.toml"
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["init", name, "-o", str(gains)])
    if code != 0:
        return {"robot": name, "init": False, "error": err.getvalue().strip().splitlines()[0]}
    out = folder / f"run_{name}"
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        code = main(
            [
                "run",
                str(gains),
                "--duration",
                str(duration),
                "--no-progress",
                "--no-figures",
                "--no-motion",
                "-o",
                str(out),
            ]
        )
    m = json.loads((out / "metrics.json").read_text())
    return {
        "robot": name,
        "init": True,
        "status": code,
        "complete": m["complete"],
        "within_bounds": all(j["within_bounds"] for j in m["joints"]),
        "worst_max_abs_z1": max(j["max_abs_z1"] or 0.0 for j in m["joints"]),
        "window_s": m["window_s"],
        "joints": len(m["joints"]),
    }


def main_() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated time per robot [s]")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in known_robots():
            if describe(name).problem is not None:
                continue
            row = run_one(name, Path(tmp), args.duration)
            rows.append(row)
            if row["init"]:
                print(
                    f"{name:28s} status {row['status']}  inside bounds {row['within_bounds']}  "
                    f"worst max|z1| {row['worst_max_abs_z1']:.3g}"
                )
            else:
                print(f"{name:28s} init refused: {row['error']}")
    ran = [r for r in rows if r["init"]]
    print(
        f"{len(ran)} of {len(rows)} drivable robots: init wrote a file that runs; "
        f"{sum(r['complete'] and r['within_bounds'] for r in ran)} complete and inside their bounds"
    )
    (HERE / "results_init_robots.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main_()
