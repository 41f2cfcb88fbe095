"""The run folder's figures: drawn here one at a time (the baseline) against drawn by forked
processes side by side (what ``armbound run`` does where it may fork), in the same process,
interleaved, median of ``--repeats``.

    python benchmarks/figures.py                       # init's Z1 file and examples/panda_cartesian.toml
    python benchmarks/figures.py --repeats 7 --files examples/ur5.toml

Each file is simulated once (``--duration`` s); then both ways draw and encode the same figures
(PNG), and their bytes are checked equal. Prints one line per file and writes
benchmarks/results_figures.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _timed(makers, workers: int) -> tuple[float, dict[str, bytes]]:
    from armbound.viz import plots

    t = time.perf_counter()
    out = dict(plots.encoded_figures(makers, "png", workers=workers))
    return time.perf_counter() - t, out


def measure(path: Path, duration: float, repeats: int) -> dict:
    from armbound.io.build import load
    from armbound.sim.simulation import simulate
    from armbound.viz import plots

    setup = load(path)
    result = simulate(setup, duration=duration)
    workers = plots._fork_workers(len(plots.figure_makers(setup, result)), None)
    serial, forked = [], []
    first: dict[str, bytes] | None = None
    for _ in range(repeats):
        for w, times in ((1, serial), (workers, forked)):
            dt, out = _timed(plots.figure_makers(setup, result), w)
            times.append(dt)
            if first is None:
                first = out
            elif out != first:
                raise SystemExit(f"{path}: the figures' bytes differ between the two ways")
    assert first is not None
    row = {
        "file": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else path.name,
        "duration_s": duration,
        "figures": list(first),
        "workers": workers,
        "serial_median_s": statistics.median(serial),
        "forked_median_s": statistics.median(forked),
        "repeats": repeats,
    }
    row["speedup"] = row["serial_median_s"] / row["forked_median_s"]
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--files", nargs="*", type=Path, help="gains files (default: init's Z1 file, panda_cartesian)")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", type=Path, default=HERE / "results_figures.json")
    a = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        files = a.files
        if not files:
            from armbound.io.starter import gains_file

            z1 = Path(tmp) / "z1.toml"
            z1.write_text(gains_file("z1", out=z1))
            files = [z1, ROOT / "examples" / "panda_cartesian.toml"]
        for f in files:
            row = measure(f.resolve(), a.duration, a.repeats)
            rows.append(row)
            print(
                f"{row['file']}: {len(row['figures'])} figures, one at a time {row['serial_median_s']:.2f} s, "
                f"{row['workers']} processes {row['forked_median_s']:.2f} s: {row['speedup']:.2f}x"
            )
            sys.stdout.flush()
    a.out.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
