"""Tracking on a path run once: the three network designs (learning, high_gain, tracking) on the
Panda's pick-and-place path run once (10 s, no repeat), the shipped UR5 for one period of its
reference, and init's files for three arms that do not ship (Kinova, Z1, xArm7), one period.

    python benchmarks/one_shot.py [--json OUT] [--designs learning high_gain tracking]

Each gains file's ``[network]`` section is replaced by ``design = "..."`` alone and its
``simulation.duration`` by the path's length, so that high_gain lays its centres over the run
as it would on such a file. The figure is max |z1| over every joint after 1 s [rad] (the first
second is the start from init's 0.05 rad offset), and for the Panda the end-effector position
error [m] from ``armbound run``'s metrics.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = ("learning", "high_gain", "tracking")
ONE_PERIOD = 6.3  # [s]: one period of a 1 rad/s sinusoid


def _file(text: str, design: str, duration: float, repeat: bool | None = None) -> str:
    """``text`` with its [network] section replaced by the design alone and the run's duration."""
    out, skip = [], False
    for line in text.splitlines():
        if line.startswith("["):
            skip = line.strip() == "[network]"
        if not skip:
            out.append(line)
    text = "\n".join(out) + f'\n\n[network]\ndesign = "{design}"\n'
    text = re.sub(r"(?m)^duration = .*$", f"duration = {duration:g}", text)
    if repeat is not None:
        text = re.sub(r"(?m)^repeat = .*$", f"repeat = {'true' if repeat else 'false'}", text)
    return text


def _cases(folder: Path):
    """(name, gains-file text, duration [s], repeat) of each path."""
    yield "panda pick-and-place", (ROOT / "examples" / "panda_cartesian.toml").read_text(), 10.0, False
    yield "ur5", (ROOT / "examples" / "ur5.toml").read_text(), ONE_PERIOD, None
    for robot in ("kinova", "z1", "xarm7"):
        f = folder / f"init_{robot}.toml"
        subprocess.run(["armbound", "init", robot, "-o", str(f)], check=True, capture_output=True)
        yield robot, f.read_text(), ONE_PERIOD, None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    ap.add_argument("--designs", nargs="+", default=list(DESIGNS), choices=DESIGNS)
    args = ap.parse_args(argv)
    results: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name, text, duration, repeat in _cases(folder):
            row = {}
            for design in args.designs:
                f = folder / f"{name.split()[0]}_{design}.toml"
                f.write_text(_file(text, design, duration, repeat))
                out = folder / f"run_{name.split()[0]}_{design}"
                cmd = ["armbound", "run", str(f), "-o", str(out), "--no-motion", "--no-figures", "--no-progress"]
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode != 0:
                    row[design] = {"error": proc.stderr.strip().splitlines()[-1:]}
                    continue
                ts = np.load(out / "timeseries.npz")
                late = ts["t"] >= 1.0
                per_joint = np.abs(ts["z1"][late]).max(axis=0)
                metrics = json.loads((out / "metrics.json").read_text())
                ee = metrics.get("ee_position_error")
                row[design] = {
                    "max_abs_z1_after_1s": float(per_joint.max()),
                    "per_joint": [float(x) for x in per_joint],
                    "ee_max_m": None if ee is None else float(ee["max"]),
                    "ee_rms_m": None if ee is None else float(ee["rms"]),
                }
            hg, tr = row.get("high_gain", {}), row.get("tracking", {})
            if "max_abs_z1_after_1s" in hg and "max_abs_z1_after_1s" in tr:
                row["tracking_over_high_gain"] = tr["max_abs_z1_after_1s"] / hg["max_abs_z1_after_1s"]
            results[name] = row
            print(
                f"{name} ({duration:g} s): "
                + ", ".join(
                    f"{d} {row[d]['max_abs_z1_after_1s']:.3g} rad"
                    + (f" (ee max {1e3 * row[d]['ee_max_m']:.3g} mm)" if row[d].get("ee_max_m") is not None else "")
                    if "max_abs_z1_after_1s" in row[d]
                    else f"{d} failed: {row[d]['error']}"
                    for d in args.designs
                )
                + (
                    f"; tracking / high_gain {row['tracking_over_high_gain']:.2f}"
                    if "tracking_over_high_gain" in row
                    else ""
                ),
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
