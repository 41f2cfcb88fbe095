"""Gains files drawn across the schema's accepted ranges and just outside them, each run for a few
milliseconds: whatever the values, armbound exits 0, 1 or 2, a status-2 failure is one line on
stderr per error found (a file's errors come all at once), and nothing prints a traceback."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from conftest import EXAMPLES, ROOT, examples, run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

#: key -> (values the schema accepts, its edges included; values just beyond them)
RANGES = {
    "name": (["fuzz", "fuzz run"], ["../up", "a/b", ""]),
    "q0": ([0.0, 0.05], [3.0, 1e6]),
    "amplitude": ([1e-300, 1e-3, 0.5, 1.0], [-1.0, 1e6]),
    "omega": ([1e-12, 1e-3, 1.0, 10.0], [0.0, -1.0]),
    "phase": ([0.0, 1.0, 1e9], [float("nan")]),
    "K": ([1e-9, 1e-3, 1.0, 100.0, 1e6], [0.0, -1.0]),
    "K1": ([1e-9, 1e-3, 1.0, 10.0, 1e3], [0.0, -1.0, 1e300]),
    "mu": ([0.5, 2.0, 1e3], [0.0, -1.0]),
    "duration": ([0.002, 0.005], [0.0, -1.0, 2e5]),
    "rtol": ([2.3e-15, 1e-10, 1e-6, 0.5], [1e-17, 1.0]),
    "atol": ([1e-300, 1e-8, 0.5], [0.0, 1.0]),
    "output_dt": ([1e-4, 1e-3, 0.002], [1e-9, 0.0, 1.0]),
    "max_step": ([1e-6, 1e-3, 10.0], [1e-13, 0.0]),
    "nodes": ([1, 50, 200], [0, (1 << 16) + 1]),
    "width": ([1e-3, 4.0, 100.0], [1e-200, 1e200, 0.0]),
    "learning_rate": ([1e-6, 1.25, 1e6], [0.0, -1.0]),
    "varsigma": ([0.0, 1e-4, 1e6], [-1.0]),
    "lambda1": ([1e-6, 1.0, 1e6], [0.0]),
    "rho": ([1e-5, 1e-3, 1e-2], [1e-9, 0.0]),
}
CONTROLLERS = ["state_feedback", "output_feedback", "model_based"]
#: Examples under HYPOTHESIS_PROFILE=ci (each runs armbound); the "dev" profile runs at most its own
#: count (conftest.examples).
MAX_EXAMPLES = int(os.environ.get("ARMBOUND_FUZZ_EXAMPLES", "40"))


def _vec(x):
    return [x, x, x]


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, float) and v != v:
        return "nan"
    return repr(float(v)) if isinstance(v, float) else str(v)


def _toml(raw: dict) -> str:
    lines = [f"{k} = {_value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for section, table in raw.items():
        if isinstance(table, dict):
            lines.append(f"[{section}]")
            lines += [f"{k} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


@st.composite
def gains_files(draw) -> dict:
    """A gains file with every value in range, or with one key (``broken``) just beyond it."""
    broken = draw(st.sampled_from([None] * len(RANGES) + list(RANGES)))

    def v(key):
        valid, beyond = RANGES[key]
        return draw(st.sampled_from(beyond if key == broken else valid))

    kind = draw(st.sampled_from(CONTROLLERS))
    raw = {
        "name": v("name"),
        "robot": {"urdf": str(ROOT / "urdf" / "rrp.urdf")},
        "initial": {"q": _vec(v("q0"))},
        "reference": {
            "kind": "sinusoid",
            "amplitude": _vec(v("amplitude")),
            "omega": _vec(v("omega")),
            "phase": _vec(v("phase")),
        },
        "controller": {"kind": kind, "K": _vec(v("K")), "K1": _vec(v("K1"))},
        "simulation": {
            "duration": v("duration"),
            "engine": draw(st.sampled_from(["implicit", "fast"])),
            "rtol": v("rtol"),
            "atol": v("atol"),
            "output_dt": v("output_dt"),
            "max_step": v("max_step"),
        },
    }
    if draw(st.booleans()) or broken == "mu":
        mu = v("mu")
        raw["controller"]["mu_plus"] = _vec(mu)
        raw["controller"]["mu_minus"] = _vec(-mu)
    if kind != "model_based":
        net = {}
        if draw(st.booleans()) or broken in ("nodes", "width"):
            net.update(layout="halton", nodes=v("nodes"), width=v("width"))
        if draw(st.booleans()) or broken == "learning_rate":
            net["learning_rate"] = v("learning_rate")
        if draw(st.booleans()) or broken == "varsigma":
            net["varsigma"] = v("varsigma")
        raw["network"] = net
    if kind == "output_feedback":
        raw["observer"] = {"lambda1": v("lambda1"), "rho": v("rho")}
    return raw


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@settings(
    max_examples=examples(MAX_EXAMPLES),
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(raw=gains_files())
def test_any_gains_file_runs_or_fails_in_one_line(raw, tmp_path_factory, capsys):
    capsys.readouterr()  # the fixture is shared by the examples: start from nothing
    d = tmp_path_factory.mktemp("fuzz")
    path = d / "g.toml"
    path.write_text(_toml(raw))
    code = run_cli(path, out=d / "out")
    err = capsys.readouterr().err
    from hypothesis import event

    event(f"status {code}")
    assert code in (0, 1, 2), (code, err)
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if line.startswith("armbound: error:")]
    if code == 2:
        # one line per error: a file's errors come all at once (a budget on several joints)
        assert errors, err
        assert all(line.startswith(("armbound: error:", "armbound: warning:")) for line in err.splitlines()), err
    else:
        assert not errors, err
        assert (d / "out" / "metrics.json").is_file()
    assert not (EXAMPLES.parent / "up").exists() and not (d.parent / "up").exists()


# ---- references, networks, sweep files and run folders -------------------------------------------

PENDULUM_URDF = ROOT / "urdf" / "double_pendulum.urdf"
_PENDULUM = (
    f'[robot]\nurdf = "{PENDULUM_URDF}"\n[controller]\nkind = "model_based"\nK = [10.0, 10.0]\nK1 = [5.0, 5.0]\n'
    "[simulation]\nduration = 0.002\n"
)
#: Times, durations and dwells: in range, at the edges and far beyond them.
_TIMES = [0.0, 1e-300, 1e-9, 1e-6, 0.01, 1.0, 1e3, 1e7, 1e300, -1.0, float("nan"), float("inf")]
_POINTS = [0.0, 0.1, -0.3, 1.0, 3.0, 1e6, 1e300, float("nan")]


def _check_status(code: int, err: str, out: Path) -> None:
    from hypothesis import event

    event(f"status {code}")
    assert code in (0, 1, 2), (code, err)
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if line.startswith("armbound: error:")]
    if code == 2:
        assert errors and all(line.startswith(("armbound: error:", "armbound: warning:")) for line in err.splitlines())
    else:
        assert not errors and (out / "metrics.json").is_file(), err


@st.composite
def references(draw) -> str:
    """A [reference] of the waypoint, Cartesian or file kind with drawn points and timing."""
    kind = draw(st.sampled_from(["waypoints", "cartesian", "file"]))
    k = draw(st.integers(1, 4))
    t = st.sampled_from(_TIMES)
    timing = (
        f"times = {_value(sorted(draw(st.lists(t, min_size=k, max_size=k))))}\n"
        if draw(st.booleans())
        else f"durations = {_value(draw(st.lists(t, min_size=k - 1, max_size=k - 1)))}\n"
    )
    if draw(st.booleans()):
        timing += f"dwell = {_value(draw(t))}\n"
    if kind == "waypoints":
        pts = [[draw(st.sampled_from(_POINTS)) for _ in range(2)] for _ in range(k)]
        interp = draw(st.sampled_from(["quintic", "spline"]))
        return f'[reference]\nkind = "waypoints"\ninterpolation = "{interp}"\npoints = {_value(pts)}\n{timing}'
    if kind == "cartesian":
        pts = [[draw(st.sampled_from(_POINTS)), 0.0, -draw(st.sampled_from([0.5, 1.0, 1.9, 5.0]))] for _ in range(k)]
        return f'[reference]\nkind = "cartesian"\nframe = "link_2"\npositions = {_value(pts)}\n{timing}'
    return '[reference]\nkind = "file"\npath = "ref.{ext}"\n'


@st.composite
def trajectory_files(draw) -> tuple[str, bytes]:
    """A trajectory file (CSV or NPZ), well formed or damaged in one way."""
    import io

    import numpy as np

    rows = draw(st.integers(0, 5))
    t = np.cumsum([draw(st.sampled_from(_TIMES[1:9])) for _ in range(rows)]) if rows else np.zeros(0)
    q = np.array([[draw(st.sampled_from(_POINTS)) for _ in range(2)] for _ in range(rows)]).reshape(rows, 2)
    if draw(st.booleans()):
        header = draw(st.sampled_from(["t,joint_1,joint_2", "\ufefft,joint_1,joint_2", "t,joint_1", "t,joint_1,x"]))
        body = "\n".join(",".join(repr(float(x)) for x in (ti, *qi)) for ti, qi in zip(t, q))
        if draw(st.booleans()):
            body += draw(st.sampled_from(["\n1,a,b", "\n1,2", "\n\x00", ""]))
        return "csv", (header + "\n" + body + "\n").encode()
    arrays: dict = {"t": t, "q": q}
    damage = draw(st.sampled_from([None, "text_t", "struct_t", "object_q", "2d_t", "names", "extra", "not_zip"]))
    if damage == "text_t":
        arrays["t"] = t.astype(str)
    elif damage == "struct_t":
        arrays["t"] = np.zeros(rows, dtype=[("a", float), ("b", int)])
    elif damage == "object_q":
        arrays["q"] = np.array([None] * rows, dtype=object)
    elif damage == "2d_t":
        arrays["t"] = t[:, None]
    elif damage == "names":
        arrays["joint_names"] = np.array([["joint_1"], ["joint_2"]])
    elif damage == "extra":
        arrays["unused"] = np.zeros(1000)
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=True, **arrays) if damage == "object_q" else np.savez(buf, **arrays)
    return "npz", (b"garbage" if damage == "not_zip" else buf.getvalue())


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@settings(
    max_examples=examples(MAX_EXAMPLES),
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(ref=references(), traj=trajectory_files())
def test_any_reference_runs_or_fails_in_one_line(ref, traj, tmp_path_factory, capsys):
    capsys.readouterr()
    d = tmp_path_factory.mktemp("ref")
    ext, data = traj
    (d / f"ref.{ext}").write_bytes(data)
    path = d / "g.toml"
    path.write_text(_PENDULUM + ref.replace("{ext}", ext))
    code = run_cli(path, out=d / "out")
    _check_status(code, capsys.readouterr().err, d / "out")


def _network_file() -> bytes:
    import numpy as np

    from armbound.control.netfile import network_bytes
    from armbound.control.rbf import RBFNetwork

    net = RBFNetwork(np.zeros((3, 12)), np.ones(3), np.ones(2), 0.0, z_dim=12)
    return network_bytes(net, np.zeros((2, 3)), "double_pendulum", ["joint_1", "joint_2"])


@st.composite
def networks(draw) -> bytes:
    """A network.npz as armbound writes it, with one array replaced by a drawn one."""
    import io

    import numpy as np

    with np.load(io.BytesIO(_network_file())) as z:
        arrays = {k: z[k] for k in z.files}
    key = draw(st.sampled_from([None, *sorted(arrays), "unused"]))
    if key is not None:
        arrays[key] = draw(
            st.sampled_from(
                [
                    np.array("False"),
                    np.array(1.5),
                    np.array([0.5, 1.5, 2.7]),
                    np.array([np.nan]),
                    np.zeros((3, 12)) + np.nan,
                    np.zeros((70000, 1)),
                    np.zeros(0),
                    np.array(["a", "b"]),
                    np.array(-1),
                    np.array(10**6),
                    np.zeros((2, 2, 2)),
                ]
            )
        )
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@settings(
    max_examples=examples(MAX_EXAMPLES),
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=networks(), max_nodes=st.sampled_from([None, 1, 3, 65536]))
def test_any_network_file_loads_or_fails_in_one_line(data, max_nodes, tmp_path_factory, capsys):
    capsys.readouterr()
    d = tmp_path_factory.mktemp("net")
    (d / "net.npz").write_bytes(data)
    extra = "" if max_nodes is None else f"max_nodes = {max_nodes}\n"
    text = _PENDULUM.replace('kind = "model_based"', 'kind = "state_feedback"')
    text += '[reference]\nkind = "sinusoid"\namplitude = [0.1, 0.1]\nomega = [1.0, 1.0]\n'
    text += f'[network]\nload = "net.npz"\n{extra}'
    path = d / "g.toml"
    path.write_text(text)
    code = run_cli(path, out=d / "out")
    _check_status(code, capsys.readouterr().err, d / "out")


_SWEEP_VALUES = [1.0, -1.0, 0.0, 1e300, "x", True, [1.0], [], {"a": 1}, float("nan")]


@st.composite
def sweep_files(draw) -> str:
    """A sweep file with drawn keys, parts and values (some legal, some not)."""
    keys = ["controller.K1[0]", "controller.K1", "plant.payload", "plant.mass_scale", "simulation.duration", "x.y"]
    lines = []
    if draw(st.booleans()):
        lines.append(f"duration = {_value(draw(st.sampled_from([0.002, -1.0, 1e9])))}")
    if draw(st.booleans()):
        lines.append(f"window = {_value(draw(st.sampled_from([[0.0, 0.001], [0.0, 10.0], [1.0, 0.5]])))}")
    if draw(st.booleans()):
        lines.append("[grid]")
        for k in draw(st.lists(st.sampled_from(keys), max_size=3, unique=True)):
            values = draw(st.lists(st.sampled_from(_SWEEP_VALUES), max_size=3))
            lines.append(f'"{k}" = [{", ".join(_sweep_value(v) for v in values)}]')
    if draw(st.booleans()):
        lines.append("[random]")
        lines.append(f"samples = {draw(st.sampled_from([0, 2, 100000, 10**9]))}")
        k = draw(st.sampled_from(keys))
        lines.append(f'"{k}" = {{ {draw(st.sampled_from(["uniform", "normal", "choice", "poisson"]))} = [0.5, 1.5] }}')
    return "\n".join(lines) + "\n"


def _sweep_value(v) -> str:
    if isinstance(v, dict):
        return "{ a = 1 }"
    return _value(v)


@settings(
    max_examples=examples(MAX_EXAMPLES),
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(body=sweep_files())
def test_any_sweep_file_loads_or_fails_in_one_line(body, tmp_path_factory):
    """Every case of a sweep file is checked before any runs: a bad one is an InputError whose
    message is one line per error and names the sweep file (loading starts no cluster)."""
    from armbound.errors import InputError
    from armbound.studies.sweep import MAX_CASES, load_sweep

    d = tmp_path_factory.mktemp("sweep")
    path = d / "s.toml"
    path.write_text(f'base = "{EXAMPLES / "double_pendulum.toml"}"\n' + body)
    try:
        sweep = load_sweep(path)
    except InputError as exc:
        assert all(line.startswith(str(path)) for line in str(exc).splitlines()), str(exc)
        return
    assert 1 <= len(sweep.cases) <= MAX_CASES


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("view")
    out = d / "run"
    g = d / "g.toml"
    g.write_text(
        _PENDULUM.replace("duration = 0.002", "duration = 0.05")
        + '[reference]\nkind = "sinusoid"\namplitude = [0.1, 0.1]\nomega = [1.0, 1.0]\n'
    )
    assert run_cli(g, out=out) == 0
    return out


_JSON_VALUES = [None, 1, -1, 1e308, "x", "/", "/etc/passwd", [], ["/"], {}, {"urdf": 3}, True, "\n"]


@st.composite
def run_folder_damage(draw):
    """One key of metrics.json, or one array of timeseries.npz, replaced by a drawn value."""
    import numpy as np

    if draw(st.booleans()):
        key = draw(
            st.sampled_from(
                [
                    "robot_model",
                    "robot_model.urdf",
                    "robot_model.package_dirs",
                    "robot_model.locked_joints",
                    "scenario",
                    "inputs",
                ]
            )
        )
        return "json", key, draw(st.sampled_from(_JSON_VALUES))
    key = draw(st.sampled_from(["t", "q", "q_d", "mu", "torque_lower", "torque_upper"]))
    value = draw(
        st.sampled_from(
            [
                np.zeros(0),
                np.array("x"),
                np.array([np.nan]),
                np.zeros((2, 2, 2)),
                np.array([1e300, 0.0]),
                np.zeros((3, 2)),
                np.array(["a", "b"]),
            ]
        )
    )
    return "npz", key, value


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@settings(
    max_examples=examples(MAX_EXAMPLES),
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(damage=run_folder_damage())
def test_any_run_folder_given_to_view_is_shown_or_fails_in_one_line(damage, pendulum_run, tmp_path_factory):
    """What view reads from a folder (metrics.json, the time series) is checked as a gains
    file is: the scene is built, or a ViewerError of one line says why; nothing else."""
    import shutil

    import numpy as np

    from armbound.errors import InputError
    from armbound.viz import viewer

    d = tmp_path_factory.mktemp("damaged") / "run"
    shutil.copytree(pendulum_run, d)
    where, key, value = damage
    if where == "json":
        m = json.loads((d / "metrics.json").read_text())
        if key.startswith("robot_model."):
            if isinstance(m.get("robot_model"), dict):
                m["robot_model"][key.split(".", 1)[1]] = value
        else:
            m[key] = value
        (d / "metrics.json").write_text(json.dumps(m))
    else:
        with np.load(d / "timeseries.npz") as z:
            arrays = {k: z[k] for k in z.files}
        arrays[key] = value
        np.savez(d / "timeseries.npz", **arrays)
    try:
        motion = viewer.Motion.from_folder(d)
        commands = viewer.scene_commands(motion)
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc), str(exc)
        return
    assert commands
