"""The whole command, as a user waits for it: `armbound --help`, then `armbound init ROBOT` and
`armbound run ROBOT.toml` as subprocesses, each in a fresh wrapper process whose
``getrusage(RUSAGE_CHILDREN)`` gives the command's peak memory. Reports the wall time of each
command, the phases the run's metrics.json records (``timings_s``), the size of motion.html
and the peak RSS, as the median over ``--repeat`` runs.

``--compare`` also times ``armbound compare ROBOT.toml --no-figures`` and records each
variant's simulation wall time from compare.json (``compare_wall_<variant>_s``).

``--baseline SRC`` runs the same commands with another source tree of armbound first on the
Python path (for example ``mkdir before && git archive main | tar -x -C before``), interleaved
with this one, so both are measured on the same machine at the same load.

    python benchmarks/command_time.py --robot z1 --repeat 3 --compare --baseline before/src \\
        --out benchmarks/results_command_time.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Runs ``argv`` and prints its wall time [s], its exit status and the peak RSS of the
#: process tree it waited for [kB], as JSON on the last line.
_WRAPPER = r"""
import json, resource, subprocess, sys, time
t = time.perf_counter()
p = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
wall = time.perf_counter() - t
rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({"wall_s": wall, "rc": p.returncode, "peak_rss_mb": rss / 1024.0,
                  "stderr": p.stderr.decode(errors="replace")[-2000:]}))
"""


def measure(argv: list[str], env: dict, cwd: Path) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _WRAPPER, *argv], env=env, cwd=cwd, capture_output=True, text=True, check=True
    )
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if res["rc"] != 0:
        raise SystemExit(f"{' '.join(argv)}: exit {res['rc']}: {res['stderr']}")
    return res


def one_round(name: str, src: str | None, robot: str, work: Path, extra: list[str], compare: bool = False) -> dict:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "armbound"]
    d = Path(tempfile.mkdtemp(prefix=f"{name}-", dir=work))
    row: dict = {}
    row["help_s"] = measure([*cmd, "--help"], env, d)["wall_s"]
    row["init_s"] = measure([*cmd, "init", robot, "-o", f"{robot}.toml"], env, d)["wall_s"]
    run = measure([*cmd, "run", f"{robot}.toml", "-o", "run", "--no-progress", *extra], env, d)
    row["run_s"], row["run_peak_rss_mb"] = run["wall_s"], run["peak_rss_mb"]
    metrics = json.loads((d / "run" / "metrics.json").read_text())
    row["simulation_wall_s"] = metrics["wall_time_s"]
    for k, v in (metrics.get("timings_s") or {}).items():
        row[f"phase_{k}_s"] = v
    motion = d / "run" / "motion.html"
    row["motion_html_mb"] = motion.stat().st_size / 1e6 if motion.exists() else None
    bare = measure(
        [*cmd, "run", f"{robot}.toml", "-o", "bare", "--no-progress", "--no-figures", "--no-motion", *extra], env, d
    )
    row["run_no_outputs_s"], row["run_no_outputs_peak_rss_mb"] = bare["wall_s"], bare["peak_rss_mb"]
    m2 = json.loads((d / "bare" / "metrics.json").read_text())
    row["run_no_outputs_fixed_s"] = bare["wall_s"] - m2["wall_time_s"]  # all but the integration
    if compare:
        cmp = measure([*cmd, "compare", f"{robot}.toml", "-o", "cmp", "--no-figures"], env, d)
        row["compare_s"], row["compare_peak_rss_mb"] = cmp["wall_s"], cmp["peak_rss_mb"]
        summary = json.loads((d / "cmp" / "compare.json").read_text())
        for v, info in summary["variants"].items():
            row[f"compare_wall_{v}_s"] = info["wall_time_s"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot", default="z1", help="an example-robot-data name for init (default z1)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline", metavar="SRC", help="another armbound source tree (its src folder)")
    ap.add_argument("--out", type=Path, help="write the medians as JSON here")
    ap.add_argument("--compare", action="store_true", help="also time armbound compare (no figures)")
    ap.add_argument("extra", nargs="*", help="further options of armbound run")
    args = ap.parse_args()
    baseline = None if args.baseline is None else str(Path(args.baseline).resolve())  # the commands run elsewhere
    variants = {"this": None} if baseline is None else {"baseline": baseline, "this": None}
    rows: dict[str, list[dict]] = {k: [] for k in variants}
    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="armbound-bench-") as tmp:
        for name, src in variants.items():  # warm: the compiled kernels' cache written, files read once
            env = dict(os.environ)
            if src is not None:
                env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
            d = Path(tempfile.mkdtemp(prefix=f"warm-{name}-", dir=tmp))
            cmd = [sys.executable, "-m", "armbound"]
            measure([*cmd, "init", args.robot, "-o", "w.toml"], env, d)
            measure([*cmd, "run", "w.toml", "-o", "w", "--no-progress", "--duration", "0.2", *args.extra], env, d)
        for r in range(args.repeat):
            for name, src in variants.items():  # interleaved: both see the same load
                rows[name].append(one_round(name, src, args.robot, Path(tmp), args.extra, args.compare))
                print(f"round {r + 1} {name}: {json.dumps(rows[name][-1])}", file=sys.stderr, flush=True)
    medians = {
        name: {k: statistics.median([x[k] for x in rs if x.get(k) is not None] or [float("nan")]) for k in rs[0]}
        for name, rs in rows.items()
    }
    ratios = {}
    if baseline is not None:  # this / baseline per round (both saw the same load), then the median
        for k in rows["this"][0]:
            per = [t[k] / b[k] for t, b in zip(rows["this"], rows["baseline"]) if t.get(k) and b.get(k) and b[k] > 0]
            if per:
                ratios[k] = statistics.median(per)
    report = {
        "robot": args.robot,
        "repeat": args.repeat,
        "extra": args.extra,
        "cores": os.cpu_count(),
        "load_average_start": load_start,  # the machine is shared: its load before and after
        "load_average": os.getloadavg(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "command": " ".join(["python", "benchmarks/command_time.py", *sys.argv[1:]]),
        "median": medians,
        "ratio_this_over_baseline": ratios,
        "rounds": rows,
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
