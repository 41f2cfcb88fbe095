"""Speed and accuracy of armbound's engine against the naive baseline, in one process.

    python benchmarks/bench_engine.py [--duration S] [--scenarios A B C] [--json FILE]

For each paper scenario (IV-A, IV-B, IV-C; 20 s) and the 6-joint UR5 scenario
(examples/ur5.toml: 600 centres along the reference, 20 s) it runs the naive reference of
``benchmarks/naive.py`` (solve_ivp RK45, rtol 1e-6, atol 1e-8, NumPy right-hand side calling
Pinocchio's ABA, the network evaluated directly) and armbound's simulator on the same scenario,
both sampled on the same 0.01 s output grid, and prints wall time, the speed-up ratio, right-hand-side calls and steps, peak memory and the
largest |q| differences: between the two, and of each against a tight-tolerance solution
(armbound's engine at rtol 1e-10, atol 1e-12). It also times one sampled-data controller step
(state and time in, torque out, internal state advanced) for the paper's network
(n = 3, l = 4096), the call a 1 kHz real-time loop would make.

The numba kernels are compiled (or loaded from their cache) by a short warm-up run before any
timing; armbound's wall time is the median of three runs, the naive one a single run (it takes
half a minute). A benchmark, not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from naive import run_naive  # noqa: E402

from armbound.build import load  # noqa: E402
from armbound.realtime import SampledController  # noqa: E402
from armbound.simulation import simulate  # noqa: E402

SCENARIOS = {
    "A": ROOT / "examples" / "paper_model_based.toml",
    "B": ROOT / "examples" / "paper_state_feedback.toml",
    "C": ROOT / "examples" / "paper_output_feedback.toml",
    "UR5": ROOT / "examples" / "ur5.toml",
}
COMPARE_DT = 0.01  # [s] grid on which trajectories are compared (and the naive one is stored)
REPEATS = 3  # armbound runs per scenario; the median wall time is reported (the naive: one run)


def _with(setup, **update):
    setup.simulation = setup.simulation.model_copy(update=update)
    return setup


def _on_grid(setup):
    """Both solutions give their samples on the same grid (the naive one through t_eval)."""
    return _with(setup, output_dt=COMPARE_DT)


def _grid(result, dt=COMPARE_DT):
    t = result.trajectory.t
    every = int(round(dt / (t[1] - t[0])))
    return result.trajectory.q[::every]


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_scenario(key: str, duration: float) -> dict:
    path = SCENARIOS[key]
    simulate(load(path), duration=0.01)  # compile / load the kernels
    gc.collect()
    runs = [simulate(_on_grid(load(path)), duration=duration) for _ in range(REPEATS)]
    walls = sorted(r.wall_time for r in runs)
    res = runs[0]
    tracemalloc.start()
    simulate(_on_grid(load(path)), duration=duration / 10)
    peak_short = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.reset_peak()
    simulate(_on_grid(load(path)), duration=duration)
    peak_full = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    tight_tol = dict(rtol=1e-10, atol=1e-12) if key != "A" else dict(rtol=1e-9, atol=1e-11)
    tight = simulate(_with(load(path), output_dt=COMPARE_DT, **tight_tol), duration=duration)
    q_fast, q_tight = _grid(res), _grid(tight)

    setup = load(path)
    t_eval = np.arange(0.0, duration + 1e-9, COMPARE_DT)
    gc.collect()
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    q_naive, nfev_naive, status = run_naive(setup, duration, t_eval)
    wall_naive = time.perf_counter() - t0
    rss_naive = _rss_mb() - rss0

    q3 = q_tight[:, 2]
    away = np.abs(q3) >= 0.2 if key in ("A", "B", "C") else np.ones(len(q3), bool)
    out = {
        "scenario": key,
        "duration_s": duration,
        "naive_wall_s": wall_naive,
        "naive_rhs_calls": int(nfev_naive),
        "naive_status": int(status),
        "naive_peak_rss_growth_mb": rss_naive,
        "armbound_wall_s": walls[len(walls) // 2],
        "armbound_wall_all_s": walls,
        "armbound_rhs_calls": res.stats.nfev,
        "armbound_steps": res.stats.steps,
        "armbound_peak_mb": peak_full,
        "armbound_peak_mb_tenth_duration": peak_short,
        "speedup": wall_naive / walls[len(walls) // 2],
        "max_dq_armbound_vs_naive": float(np.abs(q_fast - q_naive).max()),
        "max_dq_armbound_vs_tight": float(np.abs(q_fast - q_tight).max()),
        "max_dq_naive_vs_tight": float(np.abs(q_naive - q_tight).max()),
        "max_dq_armbound_vs_tight_away_from_q3_0": float(np.abs(q_fast - q_tight)[away].max()),
        "max_dq_naive_vs_tight_away_from_q3_0": float(np.abs(q_naive - q_tight)[away].max()),
        "tight_tolerances": tight_tol,
    }
    return out


def bench_controller_step(n_calls: int = 20000) -> dict:
    out = {}
    for key in ("B", "C"):
        setup = load(SCENARIOS[key])
        c = setup.controller
        rt = SampledController(c, 1e-3)
        rng = np.random.default_rng(0)
        q = setup.q0 + rng.normal(scale=0.01, size=(n_calls, c.n))
        dq = rng.normal(scale=0.1, size=(n_calls, c.n))
        rt.step(0.0, q[0], dq[0] if c.uses_velocity else None)  # compile
        times = np.empty(n_calls)
        for k in range(n_calls):
            a = time.perf_counter_ns()
            rt.step(k * 1e-3, q[k], dq[k] if c.uses_velocity else None)
            times[k] = time.perf_counter_ns() - a
        out[key] = {"median_us": float(np.median(times) / 1e3), "p99_us": float(np.percentile(times, 99) / 1e3),
                    "n_nodes": c.network.n_nodes, "joints": c.n}
    return out


def _label(key: str) -> str:
    return key if key == "UR5" else f"IV-{key}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated time per scenario [s]")
    ap.add_argument("--scenarios", nargs="+", default=["A", "B", "C", "UR5"], choices=sorted(SCENARIOS))
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    args = ap.parse_args(argv)

    rows = [bench_scenario(k, args.duration) for k in args.scenarios]
    step = bench_controller_step()
    print(f"\n{'':<4}{'naive [s]':>10}{'armbound [s]':>13}{'ratio':>7}{'RHS naive':>11}{'RHS armb.':>11}"
          f"{'steps':>7}{'|dq| a-n':>10}{'|dq| a-t':>10}{'|dq| n-t':>10}{'a-t away':>10}{'mem a [MB]':>11}")
    for r in rows:
        print(f"{_label(r['scenario']):<5}{r['naive_wall_s']:>10.2f}{r['armbound_wall_s']:>13.2f}{r['speedup']:>7.1f}"
              f"{r['naive_rhs_calls']:>11d}{r['armbound_rhs_calls']:>11d}{r['armbound_steps']:>7d}"
              f"{r['max_dq_armbound_vs_naive']:>10.1e}{r['max_dq_armbound_vs_tight']:>10.1e}"
              f"{r['max_dq_naive_vs_tight']:>10.1e}{r['max_dq_armbound_vs_tight_away_from_q3_0']:>10.1e}"
              f"{r['armbound_peak_mb']:>11.1f}")
    print("(|dq|: largest |q| difference over the run on a 0.01 s grid; a = armbound, n = naive, "
          "t = tight tolerances; 'away': samples with |q3| >= 0.2 m)")
    for r in rows:
        print(f"{_label(r['scenario'])} memory: armbound peak {r['armbound_peak_mb_tenth_duration']:.1f} MB for "
              f"{args.duration / 10:g} s, {r['armbound_peak_mb']:.1f} MB for {args.duration:g} s (traced); "
              f"naive grew the process by {r['naive_peak_rss_growth_mb']:.0f} MB")
    for key, s in step.items():
        print(f"controller step IV-{key} (n = {s['joints']}, l = {s['n_nodes']}): median {s['median_us']:.1f} us, "
              f"p99 {s['p99_us']:.1f} us")
    if args.json:
        args.json.write_text(json.dumps({"scenarios": rows, "controller_step": step}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
