"""The uncertain robot: each arm with a realistic plant mismatch, the learning controller against
the baselines a user would run instead, all with the nominal (URDF) model.

For each arm the gains file is the one ``armbound init ROBOT`` writes (state feedback, the
default network design (``tracking``; ``learning`` before it was the default), K and K1 by the
gain rule, a sinusoid about the least-loaded pose), with
the ``[plant]`` mismatch:

* a payload of 25 % of the arm's rated payload, a point mass at the flange frame;
* every link's mass (and inertia) times a factor drawn uniformly in [0.9, 1.1] (seed 0, per link);
* viscous friction b_i = 1 % of effort_i per rad/s and Coulomb friction c_i = 2 % of effort_i
  (smoothed over 0.05 rad/s);
* armature (rotor inertia) of 10 % of the joint's mean M_ii along the reference.

Variants (the same K, K1 and budgets): ``nn`` (120 s of learning), ``frozen`` (the NN's final
weights with gamma = 0, continued for 20 s; RMS over that continuation), ``model_based`` (eq.
23), ``computed_torque``, ``pd_gravity`` (armbound.control.baselines, clamped into the same
bounds), all with the nominal model. RMS z1 is the geometric mean over the joints of each
joint's RMS over [100, 120] s. ``--mode sampled`` runs the same at 1 kHz with zero-order hold.

    python benchmarks/mismatch.py [--mode continuous|sampled] [--duration 120] [--arms ur5,panda]
        [--out benchmarks/results_mismatch.jsonl]

Each finished (arm, mode, variant) is appended to the output file as one JSON line; a rerun
skips what is there. ``--table`` prints the Markdown table from the file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import tomllib

ROOT = Path(__file__).resolve().parents[1]
#: arm -> (rated payload [kg] from the maker's data sheet, flange frame)
ARMS = {
    "ur5": (5.0, "tool0"),
    "panda": (3.0, "panda_link8"),
    "z1": (2.0, None),
    "ur10": (10.0, "tool0"),
    "kinova": (4.0, None),
}
VARIANTS = ("nn", "frozen", "model_based", "computed_torque", "pd_gravity")
SPAN = 20.0  # [s] the window and the frozen continuation


def mismatch(setup, rated: float, frame: str | None, seed: int = 0) -> dict:
    """The [plant] table of the module docstring for the nominal ``setup``."""
    from armbound.sim.mismatch import _link_names
    from armbound.sim.rates import along_reference

    plant = setup.plant
    rng = np.random.default_rng(seed)
    links = _link_names(plant)
    effort = np.asarray(plant.effort_limit, dtype=float)
    a = along_reference(plant, setup.controller.reference, setup.simulation.duration)
    payload: dict = {"mass": 0.25 * rated}
    if frame is not None:
        payload["frame"] = frame
    return {
        "payload": payload,
        "mass_scale": {ln: float(rng.uniform(0.9, 1.1)) for ln in links},
        "friction": {"viscous": (0.01 * effort).tolist(), "coulomb": (0.02 * effort).tolist(), "smoothing": 0.05},
        "armature": (0.1 * 0.5 * (a.m_min + a.m_max)).tolist(),
    }


def _raw(arm: str, mode: str, duration: float) -> tuple[dict, Path]:
    from armbound.io.starter import gains_file

    where = Path("/tmp") / f"mismatch_{arm}.toml"
    raw = tomllib.loads(gains_file(arm, "state_feedback", where))
    raw["simulation"]["duration"] = duration
    if mode == "sampled":
        raw["simulation"].update(mode="sampled", control_rate=1000.0)
    return raw, where


def _rms(metrics: dict) -> float | None:
    vals = [j["rms_z1"] for j in metrics["joints"]]
    if any(v is None for v in vals):
        return None
    return float(np.exp(np.mean(np.log(vals))))


def run_arm(arm: str, mode: str, duration: float, done: set, out: Path) -> None:
    from armbound.io.build import build
    from armbound.io.config import validate_scenario
    from armbound.io.results import compute_metrics
    from armbound.sim.simulation import simulate
    from armbound.studies import compare

    rated, frame = ARMS[arm]
    raw, where = _raw(arm, mode, duration)
    nominal = build(validate_scenario(raw, where), where, meshes_required=False)
    raw["plant"] = mismatch(nominal, rated, frame)
    setup = build(validate_scenario(raw, where), where, meshes_required=False)
    window = (duration - SPAN, duration)
    nn_state = None
    for v in VARIANTS:
        if (arm, mode, v) in done and v != "nn":
            continue
        if v == "frozen":
            if nn_state is None:
                continue
            s = compare.variant(setup, "frozen", duration, nn_state, duration)
            run_for, win = SPAN, (0.0, SPAN)
        elif v == "nn":
            if (arm, mode, "nn") in done and (arm, mode, "frozen") in done:
                continue
            s, run_for, win = setup, duration, window
        else:
            s, run_for, win = compare.variant(setup, v, duration), duration, window
        assert s is not None
        start = time.perf_counter()
        r = simulate(s, duration=run_for)
        wall = time.perf_counter() - start
        m = compute_metrics(s, r, window=win)
        if v == "nn":
            nn_state = r.final_state if r.complete else None
            if (arm, mode, "nn") in done:
                continue
        row = {
            "arm": arm,
            "mode": mode,
            "variant": v,
            "joints": len(m["joints"]),
            "complete": r.complete,
            "message": r.message,
            "rms_z1": _rms(m) if r.complete else None,
            "rms_z1_per_joint": [j["rms_z1"] for j in m["joints"]],
            "max_abs_z1": max((j["max_abs_z1"] or 0.0) for j in m["joints"]),
            "within_bounds": m["within_bounds"],
            "wall_s": wall,
            "rhs_calls": m["solver"]["rhs_calls"],
            "window_s": list(win),
            "plant": m["plant"] if v == "nn" else None,
        }
        with out.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"{arm} {mode} {v}: rms {row['rms_z1']} wall {wall:.1f} s {r.message}", flush=True)


def table(path: Path) -> str:
    rows = [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]
    by = {(r["arm"], r["mode"], r["variant"]): r for r in rows}
    lines = [
        "| arm (joints) | mode | nn | frozen | model_based | computed_torque | pd_gravity | computed_torque / nn |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for mode in ("continuous", "sampled"):
        for arm in ARMS:
            if (arm, mode, "nn") not in by:
                continue
            cells = []
            for v in VARIANTS:
                r = by.get((arm, mode, v))
                cells.append(
                    "-" if r is None else (f"{r['rms_z1']:.2e}" if r["rms_z1"] else "stopped: " + r["message"])
                )
            ct, nn = by.get((arm, mode, "computed_torque")), by[(arm, mode, "nn")]
            ratio = (
                f"**{ct['rms_z1'] / nn['rms_z1']:.1f}**"
                if ct and ct["rms_z1"] and nn["rms_z1"] and math.isfinite(ct["rms_z1"])
                else "-"
            )
            lines.append(f"| {arm} ({nn['joints']}) | {mode} | " + " | ".join(cells) + f" | {ratio} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=["continuous", "sampled"], default="continuous")
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--arms", default=",".join(ARMS))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_mismatch.jsonl")
    ap.add_argument("--table", action="store_true")
    a = ap.parse_args(argv)
    if a.table:
        print(table(a.out))
        return 0
    done = set()
    if a.out.exists():
        done = {(r["arm"], r["mode"], r["variant"]) for r in map(json.loads, a.out.read_text().splitlines()) if r}
    for arm in a.arms.split(","):
        try:
            run_arm(arm, a.mode, a.duration, done, a.out)
        except Exception as exc:  # noqa: BLE001 - one arm's failure is reported, the others run
            print(f"{arm}: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
