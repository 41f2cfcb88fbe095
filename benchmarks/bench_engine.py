"""Speed and accuracy of armbound's engines against the naive baseline, in one process.

    python benchmarks/bench_engine.py [--duration S] [--scenarios A B C UR5 Panda xArm7] [--json FILE]

Scenarios (20 s each, whatever the file's duration): the paper's IV-A (model-based), IV-B (state
feedback, l = 4096) and IV-C (output feedback); the shipped UR5 and Panda files (the learning
network); and the xArm7 (not shipped: light wrist links against K1 = 30 % of each effort and
K = 10, the gains of a file copied from another arm; the default network; each joint its own
frequency), built as in benchmarks/arms_rates.py.

For each it runs, on the same 0.01 s output grid:

* naive: ``benchmarks/naive.py`` (solve_ivp RK45 at the file's rtol 1e-6, atol 1e-8, NumPy
  right-hand side calling Pinocchio's ABA, the network evaluated directly); one run;
* rk45: armbound's compiled Dormand-Prince (engine = "fast"), at the file's tolerances;
* implicit: armbound's RODAS4 (engine = "implicit"), at the file's tolerances, and at rtol 1e-4
  (atol 1e-6), the loosest tolerance docs/results.md quotes;
* shipped: the file exactly as it ships (its engine, its ``simulation.accuracy`` and the
  tolerances it maps to, its output_dt; the xArm7 at the default accuracy), compared on the
  0.01 s grid (every k-th sample where output_dt = 0.01 / k);

and reports wall time (armbound: the median of three runs, after a warm-up that compiles or
loads the kernels; the rows of a scenario interleaved run by run, so that a change of the
machine's load falls on all of them), right-hand-side and Jacobian evaluations, steps and
rejected steps, and
max |q - q_tight| where q_tight is the implicit engine's solution at rtol 1e-10, atol 1e-12 (the
tests check it against the compiled RK45's at the same tolerances). IV-C is compared where
|q3| >= 0.2 m: near q3 = 0 its loop chatters (docs/method.md, "Deviations from the paper"). The speed-up of a row
is the naive wall time over its own. It also records the implicit engine's traced peak memory
and times one sampled-data controller step (state and time in, torque out, internal state
advanced) for the paper's network (n = 3, l = 4096), the call a 1 kHz real-time loop would make.

A benchmark, not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from naive import run_naive  # noqa: E402

from armbound.io.build import build, load  # noqa: E402
from armbound.io.config import validate_scenario  # noqa: E402
from armbound.sim.realtime import SampledController  # noqa: E402
from armbound.sim.simulation import simulate  # noqa: E402

FILES = {
    "A": ROOT / "examples" / "paper_model_based.toml",
    "B": ROOT / "examples" / "paper_state_feedback.toml",
    "C": ROOT / "examples" / "paper_output_feedback.toml",
    "UR5": ROOT / "examples" / "ur5.toml",
    "Panda": ROOT / "examples" / "panda.toml",
}
SCENARIOS = (*FILES, "xArm7")
COMPARE_DT = 0.01  # [s] grid on which trajectories are compared
REPEATS = 3
FILE_TOL = (1e-6, 1e-8)
LOOSE_TOL = (1e-4, 1e-6)
TIGHT_TOL = (1e-10, 1e-12)
#: Where the rk45 row is left out: RK45's steps sit at its stability limit (the Panda file's
#: tracking feedback: 363,136 steps for 20 s at rtol 1e-3, benchmarks/accuracy_map.py; the xArm7:
#: 262,442), and the naive row, scipy's RK45, shows the same.
RK45_SKIP = ("Panda", "xArm7")


#: The xArm7's URDF efforts [N m]; its K1 is 30 % of them and K = 10, what a file copied from
#: another arm gives (the gain rule's K1 would make its light wrist far less stiff).
XARM7_EFFORT = (50.0, 50.0, 30.0, 30.0, 30.0, 20.0, 20.0)


def _xarm7_raw() -> dict:
    import arms_rates

    arms_rates.MODES["sf"] = {"kind": "state_feedback"}
    raw = arms_rates._raw("xarm7", "sf")
    raw["controller"].update(K=[10.0] * 7, K1=[0.3 * e for e in XARM7_EFFORT])
    return raw


def setup_of(key: str, engine: str | None, tol: tuple[float, float] | None):
    """A fresh setup of scenario ``key`` with the engine and tolerances, on the compare grid;
    ``engine = None``: the file as it ships (engine, accuracy, output_dt)."""
    if key in FILES:
        s = load(FILES[key])
    else:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "xarm7.toml"
            s = build(validate_scenario(_xarm7_raw(), path), path)
    return s if engine is None or tol is None else on_grid(s, engine, tol)


def on_grid(s, engine: str, tol: tuple[float, float]):
    """``s`` with ``engine``, tolerances ``tol = (rtol, atol)`` and output on the compare grid."""
    s.simulation = s.simulation.model_copy(
        update={"engine": engine, "rtol": tol[0], "atol": tol[1], "output_dt": COMPARE_DT}
    )
    return s


def _timed_interleaved(key, cases, duration, repeats=REPEATS):
    """Each case (engine, tol) run ``repeats`` times, the cases taking turns run by run: the
    first run of each, the median wall time and every wall time."""
    for engine, tol in cases:
        simulate(setup_of(key, engine, tol), duration=0.05)  # compile or load the kernels
    runs: list[list] = [[] for _ in cases]
    for _ in range(repeats):
        for i, (engine, tol) in enumerate(cases):
            runs[i].append(simulate(setup_of(key, engine, tol), duration=duration))
    out = []
    for rs in runs:
        walls = sorted(r.wall_time for r in rs)
        out.append((rs[0], walls[len(walls) // 2], walls))
    return out


def bench_scenario(key: str, duration: float) -> dict:
    tight = simulate(setup_of(key, "implicit", TIGHT_TOL), duration=duration)
    q_tight = tight.trajectory.q
    away = np.abs(q_tight[:, 2]) >= 0.2 if key == "C" else np.ones(len(q_tight), bool)

    def err(q):
        return float(np.abs(q - q_tight)[away].max()) if q.shape == q_tight.shape else float("nan")

    def err_shipped(res):
        tr = res.trajectory
        k = round(COMPARE_DT / (tr.t[1] - tr.t[0]))
        on_grid = np.allclose(tr.t[::k][: len(q_tight)], np.arange(len(q_tight)) * COMPARE_DT)
        return err(tr.q[::k]) if on_grid else err(tr.q)

    rows = {}
    names: tuple[str, ...] = ("rk45", "implicit", "implicit_loose", "shipped")
    cases = [("fast", FILE_TOL), ("implicit", FILE_TOL), ("implicit", LOOSE_TOL), (None, None)]
    if key in RK45_SKIP:
        names, cases = names[1:], cases[1:]
    for name, (res, wall, walls) in zip(names, _timed_interleaved(key, cases, duration)):
        st = res.stats
        rows[name] = {
            "engine": res.stats.engine,
            "rtol": st.rtol,
            "atol": st.atol,
            "output_dt": float(res.trajectory.t[1] - res.trajectory.t[0]),
            "wall_s": wall,
            "wall_all_s": walls,
            "complete": res.complete,
            "rhs_calls": st.nfev,
            "jacobian_calls": st.njev,
            "steps": st.steps,
            "rejected": st.rejected,
            "max_dq_vs_tight": err_shipped(res) if name == "shipped" else err(res.trajectory.q),
        }
    shipped = setup_of(key, None, None).simulation
    rows["shipped"]["accuracy"] = shipped.accuracy
    tracemalloc.start()
    simulate(setup_of(key, "implicit", FILE_TOL), duration=duration)
    rows["implicit"]["peak_traced_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()

    setup = setup_of(key, "fast", FILE_TOL)
    t_eval = np.arange(len(q_tight)) * COMPARE_DT
    t0 = time.perf_counter()
    q_naive, nfev_naive, status = run_naive(setup, duration, t_eval, *FILE_TOL)
    wall_naive = time.perf_counter() - t0
    rows["naive"] = {
        "engine": "solve_ivp RK45",
        "rtol": FILE_TOL[0],
        "atol": FILE_TOL[1],
        "wall_s": wall_naive,
        "complete": status == 0,
        "rhs_calls": int(nfev_naive),
        "jacobian_calls": 0,
        "steps": None,
        "rejected": None,
        "max_dq_vs_tight": err(q_naive),
    }
    for r in rows.values():
        r["speedup_over_naive"] = wall_naive / r["wall_s"]
    return {
        "scenario": key,
        "duration_s": duration,
        "tight": {
            "engine": "implicit",
            "rtol": TIGHT_TOL[0],
            "atol": TIGHT_TOL[1],
            "steps": tight.stats.steps,
            "complete": tight.complete,
        },
        "compared": "|q3| >= 0.2 m" if key == "C" else "all samples",
        "runs": rows,
    }


def bench_controller_step(n_calls: int = 20000) -> dict:
    out = {}
    for key in ("B", "C"):
        setup = load(FILES[key])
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
        out[key] = {
            "median_us": float(np.median(times) / 1e3),
            "p99_us": float(np.percentile(times, 99) / 1e3),
            "n_nodes": c.network.n_nodes,
            "joints": c.n,
        }
    return out


def _label(key: str) -> str:
    return f"IV-{key}" if key in ("A", "B", "C") else key


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated time per scenario [s]")
    ap.add_argument(
        "--duration-of",
        nargs="+",
        default=[],
        metavar="KEY=S",
        help="another simulated time for a scenario [s] (the naive code's RK45 sits at its stability limit on "
        "the UR5 and Panda files: about 15 s of naive run per simulated second)",
    )
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    args = ap.parse_args(argv)

    results = []
    print(
        f"{'scenario':<9}{'run':<16}{'rtol':>7}{'wall [s]':>10}{'x naive':>9}{'RHS':>9}{'Jac':>7}{'steps':>8}"
        f"{'rej':>7}{'|q-q_tight|':>13}",
        flush=True,
    )
    durations = {k: float(v) for k, v in (item.split("=") for item in args.duration_of)}
    for key in args.scenarios:
        r = bench_scenario(key, durations.get(key, args.duration))
        results.append(r)
        if args.json:  # after each scenario, so that a stopped run keeps what it measured
            args.json.write_text(json.dumps({"scenarios": results}, indent=2) + "\n")
        for name in ("naive", "rk45", "implicit", "implicit_loose", "shipped"):
            if name not in r["runs"]:
                continue
            x = r["runs"][name]
            steps = "" if x["steps"] is None else str(x["steps"])
            rej = "" if x["rejected"] is None else str(x["rejected"])
            print(
                f"{_label(key):<9}{name:<16}{x['rtol']:>7.0e}{x['wall_s']:>10.3f}{x['speedup_over_naive']:>9.1f}"
                f"{x['rhs_calls']:>9d}{x['jacobian_calls']:>7d}{steps:>8}{rej:>7}{x['max_dq_vs_tight']:>13.1e}",
                flush=True,
            )
    print(
        "(|q - q_tight|: largest |q| difference on the 0.01 s grid against the implicit engine at rtol 1e-10; "
        "IV-C where |q3| >= 0.2 m)"
    )
    for r in results:
        print(
            f"{_label(r['scenario'])}: implicit engine traced peak {r['runs']['implicit']['peak_traced_mb']:.1f} MB "
            f"for {r['duration_s']:g} s"
        )
    step = bench_controller_step()
    for key, s in step.items():
        print(
            f"controller step IV-{key} (n = {s['joints']}, l = {s['n_nodes']}): median {s['median_us']:.1f} us, "
            f"p99 {s['p99_us']:.1f} us"
        )
    if args.json:
        args.json.write_text(json.dumps({"scenarios": results, "controller_step": step}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
