"""A real robot's loop on every drivable example-robot-data arm, against what the rate rule predicted.

For each arm `armbound robots` lists as drivable, the gains file `armbound init ROBOT --mode sampled
--control-rate HZ --velocity V --delay D` writes runs 20 s in each of {1 kHz, 500 Hz} x
{difference (state feedback), observer (output feedback)} x {delay 0, 1 sample}, with encoder
noise (noise_q = 1e-4 rad) and quantisation (quantization_q = 4.79e-5 rad, a 2^17-count encoder).
Each run is classified:

* **fails**: it stops early, or a joint's high-frequency torque (the torque minus its 21 ms moving
  average, after 5 s, RMS) exceeds 5 % of its half-range (mu_c^+ - mu_c^-) / 2, or max |z1| over
  [10, 20] s exceeds 2e-2 rad;
* **warned**: the rate rule (`armbound.sim.rates.check_rates`) printed a line for it before the run;
* **refused**: init refused the rate (a joint too light for it, named with the lowest rate).

Target: no failure the rule did not warn about, and at most 10 % warnings on runs that then hold.

    python benchmarks/sampled_arms.py                    # every arm and setting (about 20 min on 2 cores)
    python benchmarks/sampled_arms.py --arms z1 so_arm101 --rates 1000 --workers 1

Writes benchmarks/results_sampled_arms.json (row by row; a rerun skips the runs already there) and
prints the summary.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DURATION, SETTLE, WINDOW = 20.0, 5.0, (10.0, 20.0)
HF_LIMIT, Z1_LIMIT = 0.05, 2e-2
NOISE_Q, QUANTUM = 1e-4, 4.79e-5
SETTINGS = [
    (rate, velocity, delay) for rate in (1000.0, 500.0) for velocity in ("difference", "observer") for delay in (0, 1)
]


def sampled_text(text: str, rate: float, velocity: str, delay: int, duration: float) -> str:
    """A continuous gains file made a sampled one (the edit a user makes): the measurements of the
    module docstring at ``rate`` [Hz], every sample recorded."""
    sim = (
        f'output_dt = {1.0 / rate:.6g}\nmode = "sampled"\ncontrol_rate = {rate:g}\nvelocity = "{velocity}"\n'
        f"noise_q = {NOISE_Q:g}\nquantization_q = {QUANTUM:g}\ndelay_samples = {delay}\n"
    )
    out = []
    for line in text.splitlines():
        if line.startswith("output_dt"):
            out.append(sim)
        elif line.startswith("duration"):
            out.append(f"duration = {duration:g}")
        else:
            out.append(line)
    return "\n".join(out) + "\n"


def run_one(
    arm: str, rate: float, velocity: str, delay: int, duration: float = DURATION, gains: str = "sampled"
) -> dict:
    import contextlib
    import io

    from armbound import load, simulate
    from armbound.io.starter import StarterError, gains_file
    from armbound.sim.rates import along_reference, check_rates, sampled_sags

    row = {"arm": arm, "rate": rate, "velocity": velocity, "delay": delay, "gains": gains}
    controller = "output_feedback" if velocity == "observer" else "state_feedback"
    try:
        if gains == "sampled":
            text = gains_file(
                arm, controller, mode="sampled", control_rate=rate, velocity=velocity, delay=delay, duration=duration
            )
        else:
            text = sampled_text(gains_file(arm, controller), rate, velocity, delay, duration)
    except StarterError as exc:
        row.update(refused=True, error=str(exc).splitlines()[0])
        return row
    row["refused"] = False
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{arm}.toml"
        path.write_text(text)
        setup = load(path)
        row["warnings"] = [v.message for v in check_rates(setup)]
        c = setup.controller
        along = along_reference(getattr(setup, "nominal", setup.plant), c.reference, duration)
        row["sag"] = [float(e) for e in sampled_sags(setup, along)]  # the rule's, per joint [rad] / [m]
        t0 = time.perf_counter()
        with contextlib.redirect_stderr(io.StringIO()):
            res = simulate(setup, duration=duration)
        row["wall_s"] = time.perf_counter() - t0
    tr = res.trajectory
    t, mu, z1 = tr.t, tr.mu, tr.z1
    from armbound.io.results import high_frequency_fraction

    hf = high_frequency_fraction(t, mu, res.torque_lower, res.torque_upper, SETTLE)
    win = (t >= WINDOW[0]) & (t <= WINDOW[1])
    maxz = float(np.max(np.abs(z1[win]))) if np.any(win) else float("nan")
    row.update(
        complete=bool(res.complete),
        stopped=res.message,
        hf_worst=float(np.nanmax(hf)) if hf.size else float("nan"),
        max_z1=maxz,
    )
    fails = (not res.complete) or not (row["hf_worst"] <= HF_LIMIT) or not (maxz <= Z1_LIMIT)
    row["fails"] = bool(fails)
    return row


def _safe(args) -> dict:
    try:
        return run_one(*args)
    except Exception as exc:  # a crash is a result too
        return {"arm": args[0], "rate": args[1], "velocity": args[2], "delay": args[3], "crash": repr(exc)[:300]}


def arms() -> list[str]:
    from armbound.sim.robots import describe, known_robots

    return [name for name in known_robots() if describe(name).problem is None]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arms", nargs="*", help="robot names (default: every drivable one)")
    p.add_argument("--rates", nargs="*", type=float, default=[1000.0, 500.0])
    p.add_argument("--velocity", nargs="*", default=["difference", "observer"])
    p.add_argument("--delays", nargs="*", type=int, default=[0, 1])
    p.add_argument("--duration", type=float, default=DURATION)
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument(
        "--gains",
        choices=["sampled", "continuous"],
        default="sampled",
        help="sampled: init --mode sampled's gains (the targets); continuous: init's default file made "
        "sampled by hand, as a user edits it (the rule's predictions)",
    )
    p.add_argument("--out", type=Path, default=HERE / "results_sampled_arms.json")
    a = p.parse_args()
    names = a.arms or arms()
    rows = json.loads(a.out.read_text()) if a.out.exists() else []  # a rerun skips what is there
    have = {(r["arm"], r["rate"], r["velocity"], r["delay"]) for r in rows}
    jobs = [
        (n, r, v, d, a.duration, a.gains)
        for n in names
        for r in a.rates
        for v in a.velocity
        for d in a.delays
        if (n, r, v, d) not in have
    ]
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        for row in pool.map(_safe, jobs):
            rows.append(row)
            a.out.write_text(json.dumps(rows, indent=1) + "\n")  # each row as it comes
            _print(row)
            sys.stdout.flush()
    summarise(rows)


def _print(r: dict) -> None:
    head = f"{r['arm']:24s} {r['rate']:6.0f} Hz {r['velocity']:10s} d{r['delay']} {r.get('gains', ''):10s}"
    if "crash" in r:
        print(f"{head}  CRASH {r['crash']}")
    elif r["refused"]:
        print(f"{head}  refused: {r['error'][:120]}")
    else:
        w = len(r["warnings"])
        print(
            f"{head}  {'FAILS' if r['fails'] else 'holds'}  hf {r['hf_worst']:.3f}  max|z1| {r['max_z1']:.3g}  "
            f"warned {w}  {'' if r['complete'] else r['stopped'][:60]}"
        )


def summarise(rows: list[dict]) -> dict:
    ran = [r for r in rows if "crash" not in r and not r["refused"]]
    missed = [r for r in ran if r["fails"] and not r["warnings"]]
    false = [r for r in ran if not r["fails"] and r["warnings"]]
    held = [r for r in ran if not r["fails"]]
    out = {
        "runs": len(rows),
        "refused": sum(1 for r in rows if r.get("refused")),
        "crashed": sum(1 for r in rows if "crash" in r),
        "ran": len(ran),
        "failed": sum(1 for r in ran if r["fails"]),
        "failed_unwarned": len(missed),
        "held": len(held),
        "held_warned": len(false),
    }
    print(json.dumps(out))
    for r in missed:
        print("missed:", r["arm"], r["rate"], r["velocity"], r["delay"], r.get("hf_worst"), r.get("max_z1"))
    return out


if __name__ == "__main__":
    main()
