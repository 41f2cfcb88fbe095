"""Gains files drawn across the schema's accepted ranges and just outside them, each run for a few
milliseconds: whatever the values, armbound exits 0, 1 or 2, a status-2 failure is one line on
stderr per error found (a file's errors come all at once), and nothing prints a traceback."""

from __future__ import annotations

import json
import os

import pytest
from conftest import EXAMPLES, ROOT, examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armbound.cli import main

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
    code = main(["run", str(path), "--no-progress", "--no-figures", "--no-motion", "-o", str(d / "out")])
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
