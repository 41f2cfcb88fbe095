"""Output feedback and sampled-data control on arms with light wrists: the table in docs/results.md
("Rates and observers on six arms").

Each arm runs 20 s with the gains the rule chooses (the gains files leave K, K1 and rho out),
the default network, and a reference with its own frequency and phase per joint, starting 0.05 rad
off it. Per arm and mode, the learning controller runs with its network learning (nn) and with
the network off (off, gamma = 0); the model-based controller runs once per sampled rate.

Modes: ``of`` (output feedback, continuous time); ``sf_1k_diff`` (state feedback sampled at 1 kHz,
noise_q = 1e-4 rad, velocity by filtered differences); ``of_1k`` (output feedback sampled at
1 kHz, noise_q = 1e-4, the observer's velocity); ``mb_1k`` (model-based at 1 kHz, noise, filtered
differences); the same three at 500 Hz (``sf_500_diff``, ``of_500``, ``mb_500``).

Reported per run: complete, the worst max |z1| over the last 10 s ([10, 20] s) [rad], the
fraction of samples after 5 s with a torque above 0.9 of its bound (worst joint), and the
learning gain per joint (RMS z1 off / RMS z1 nn over the same window).

    python benchmarks/arms_rates.py                  # every arm and mode (about 10 min on 2 cores)
    python benchmarks/arms_rates.py --arms ur3 --modes of sf_1k_diff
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

ROOT = Path(__file__).resolve().parent.parent

#: Held-out arms (not shipped): reference centres inside their limits, each joint its own
#: frequency [rad/s] and phase [rad]. ``urdf`` (example-robot-data's file) where loading by name
#: is not right (example-robot-data 5.0 loads the UR5 for "ur3").
ARMS = {
    "ur5": {"base": "examples/ur5.toml"},
    "panda": {"base": "examples/panda.toml"},
    "z1": {"robot": {"name": "z1", "locked_joints": ["jointGripper"]}, "offset": [0.0, 1.2, -1.2, 0.0, 0.0, 0.0]},
    "ur10": {"robot": {"name": "ur10"}, "offset": [0.0, -1.5, 1.5, -1.5, -1.5, 0.0]},
    "ur3": {"robot": {"urdf": "ur_description/urdf/ur3_robot.urdf"}, "offset": [0.0, -1.5, 1.5, -1.5, -1.5, 0.0]},
    "xarm7": {"robot": {"name": "xarm7"}, "offset": [0.0, 0.0, 0.0, 1.5, 0.0, 1.2, 0.0]},
}
MODES = {
    "of": {"kind": "output_feedback"},
    "sf_1k_diff": {"kind": "state_feedback", "rate": 1000.0, "velocity": "difference"},
    "of_1k": {"kind": "output_feedback", "rate": 1000.0},
    "mb_1k": {"kind": "model_based", "rate": 1000.0, "velocity": "difference"},
    "sf_500_diff": {"kind": "state_feedback", "rate": 500.0, "velocity": "difference"},
    "of_500": {"kind": "output_feedback", "rate": 500.0},
    "mb_500": {"kind": "model_based", "rate": 500.0, "velocity": "difference"},
}
DURATION, WINDOW, SETTLE, NEAR = 20.0, (10.0, 20.0), 5.0, 0.9


def _raw(arm: str, mode: str) -> dict:
    """The gains file of one arm and mode, as a dict (K, K1 and rho left out)."""
    import tomllib
    from example_robot_data import getModelPath

    spec, m = ARMS[arm], MODES[mode]
    if "base" in spec:
        raw = tomllib.loads((ROOT / spec["base"]).read_text())
        raw["controller"] = {"kind": m["kind"]}
    else:
        off = spec["offset"]
        n = len(off)
        omega = [0.6 + 0.2 * i for i in range(n)]
        phase = [0.5 * i for i in range(n)]
        robot = dict(spec["robot"])
        if "urdf" in robot:
            sub = robot["urdf"]
            robot["urdf"] = str(Path(getModelPath(sub)) / sub)
        raw = {
            "robot": robot,
            "reference": {"kind": "sinusoid", "amplitude": [0.3] * n, "omega": omega, "phase": phase, "offset": off},
            "controller": {"kind": m["kind"]},
            "network": {},
        }
        raw["initial"] = {"q": [o + 0.3 * np.sin(p) + 0.05 for o, p in zip(off, phase)]}
    raw["name"] = f"{arm}_{mode}"
    if m["kind"] == "model_based":
        raw.pop("network", None)
    if m["kind"] == "output_feedback":
        raw["observer"] = {"lambda1": 1.0}
    sim = {"duration": DURATION}
    if "rate" in m:
        sim.update(mode="sampled", control_rate=m["rate"], noise_q=1e-4, seed=0)
        if "velocity" in m:
            sim["velocity"] = m["velocity"]
    raw["simulation"] = sim
    return raw


def _near_fraction(tr, lower, upper) -> np.ndarray:
    """Per joint, the fraction of samples after SETTLE [s] with a torque beyond 0.9 of its bound."""
    after = tr.t >= SETTLE
    mu = tr.mu[after]
    near = (mu > NEAR * upper) | (mu < NEAR * lower)
    return near.mean(axis=0) if len(mu) else np.full(len(upper), np.nan)


def _set(raw: dict, assignment: str) -> None:
    """Apply ``KEY=VALUE`` (``VALUE`` in TOML, ``KEY`` dotted) to ``raw``."""
    import tomllib

    key, value = assignment.split("=", 1)
    *sections, leaf = key.strip().split(".")
    node = raw
    for s in sections:
        node = node.setdefault(s, {})
    node[leaf] = tomllib.loads(f"v = {value}")["v"]


def run_case(arm: str, mode: str, sets: tuple[str, ...] = (), duration: float = DURATION) -> dict:
    from armbound.io.build import build
    from armbound.io.config import validate_scenario
    from armbound.io.results import compute_metrics
    from armbound.sim.rates import check_rates
    from armbound.sim.simulation import simulate
    from armbound.studies import compare

    raw = _raw(arm, mode)
    raw["simulation"]["duration"] = duration
    window = (duration - (WINDOW[1] - WINDOW[0]), duration)
    for a in sets:
        if a.startswith("rates."):  # a constant of the gain rule, for trying the rule's choices
            import armbound.sim.rates as rates

            k, v = a[6:].split("=")
            setattr(rates, k, float(v))
        elif not (a.startswith("network.") and "network" not in raw):
            _set(raw, a)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"{raw['name']}.toml"
        setup = build(validate_scenario(raw, path), path)
    c = setup.controller
    obs = getattr(c, "observer", None)
    out = {
        "arm": arm,
        "mode": mode,
        "set": list(sets),
        "duration_s": duration,
        "window_s": list(window),
        "joints": list(setup.plant.joint_names),
        "K": c.gains.K.round(4).tolist(),
        "K1": c.gains.K1.round(4).tolist(),
        "rho": None if obs is None else obs.rho_per_joint(c.n).round(6).tolist(),
        "rule_warnings": [v.message for v in check_rates(setup)],
    }
    variants = ["nn", "off"] if MODES[mode]["kind"] != "model_based" else ["model_based"]
    rms = {}
    for v in variants:
        s = compare.variant(setup, v, duration) if v != "model_based" else setup
        t0 = time.perf_counter()
        r = simulate(s, duration)
        met = compute_metrics(s, r, window)
        rms[v] = [j["rms_z1"] for j in met["joints"]]
        out[v] = {
            "complete": r.complete,
            "message": r.message,
            "wall_s": round(time.perf_counter() - t0, 1),
            "max_abs_z1": max((j["max_abs_z1"] for j in met["joints"] if j["max_abs_z1"] is not None), default=None),
            "max_abs_z1_joints": [
                None if j["max_abs_z1"] is None else float(f"{j['max_abs_z1']:.3g}") for j in met["joints"]
            ],
            "near_bound": float(np.nanmax(_near_fraction(r.trajectory, r.torque_lower, r.torque_upper))),
            "within_bounds": met["within_bounds"],
        }
    if "nn" in rms and None not in rms["nn"] and None not in rms["off"]:
        out["learning_gain"] = [float(f"{a / b:.3g}") for a, b in zip(rms["off"], rms["nn"])]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    ap.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="change a gains-file key (TOML value), e.g. network.learning_rate=5",
    )
    ap.add_argument(
        "--duration",
        type=float,
        default=DURATION,
        help="[s] each run's length; the window is its last 10 s (default 20 s: [10, 20] s)",
    )
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_arms_rates.jsonl"))
    a = ap.parse_args(argv)
    cases = [(arm, mode) for arm in a.arms for mode in a.modes]
    with ProcessPoolExecutor(a.jobs) as pool, open(a.out, "a") as f:
        for res in pool.map(run_case, *zip(*cases), [tuple(a.set)] * len(cases), [a.duration] * len(cases)):
            f.write(json.dumps(res) + "\n")
            f.flush()
            nn = res.get("nn") or res.get("model_based")
            gain = res.get("learning_gain")
            print(
                f"{res['arm']:6s} {res['mode']:12s} complete={nn['complete']} max|z1|={nn['max_abs_z1']} "
                f"near={nn['near_bound']:.3g} min gain={None if gain is None else min(gain)} "
                f"wall={nn['wall_s']} s {nn['message']}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
