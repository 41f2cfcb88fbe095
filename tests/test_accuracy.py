"""simulation.accuracy [rad]: the schema key, its map to the engines' tolerances, its interplay
with rtol and atol, and what it promises: a run at accuracy a stays within a of a tight
solution, and a smaller accuracy gives a smaller error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tomllib
from conftest import EXAMPLES, PAPER, URDF, bad_input_lines

from armbound.io import config
from armbound.io.build import load
from armbound.io.config import load_scenario, tolerances
from armbound.sim.simulation import simulate

BASE = PAPER["B"].read_text()
TIGHT = {"engine": "implicit", "rtol": 1e-10, "atol": 1e-12}


def _file(tmp_path: Path, simulation: str, name: str = "acc.toml") -> Path:
    """IV-B with its [simulation] section replaced by ``simulation`` (lines), next to the URDF."""
    urdf = (URDF / "rrp.urdf").as_posix()
    head = BASE.split("[simulation]")[0].replace('urdf = "../urdf/rrp.urdf"', f'urdf = "{urdf}"')
    p = tmp_path / name
    p.write_text(head + "[simulation]\nduration = 1.0\n" + simulation + "\n")
    return p


# --- the schema ------------------------------------------------------------------------------


def test_default_is_the_accuracy_1e_5(tmp_path):
    """A file with neither accuracy nor rtol and atol runs at the map of 1e-5 rad."""
    s, _ = load_scenario(_file(tmp_path, ""))
    assert s.simulation.accuracy == config.DEFAULT_ACCURACY
    assert (s.simulation.rtol, s.simulation.atol) == pytest.approx(tolerances(1e-5, "implicit"), rel=1e-15)


@pytest.mark.parametrize("engine", ["implicit", "fast", "scipy"])
def test_accuracy_sets_the_tolerances_by_the_rule(tmp_path, engine):
    s, _ = load_scenario(_file(tmp_path, f'accuracy = 2e-4\nengine = "{engine}"'))
    rtol, atol = tolerances(2e-4, engine)
    assert s.simulation.accuracy == 2e-4
    assert s.simulation.rtol == pytest.approx(rtol, rel=1e-15)
    assert s.simulation.atol == pytest.approx(atol, rel=1e-15)
    # the rule: proportional, atol a fixed fraction of rtol
    assert rtol == pytest.approx(2e-4 * config.RTOL_PER_ACCURACY[engine], rel=1e-15)
    assert atol == pytest.approx(rtol * config.ATOL_PER_RTOL, rel=1e-15)


def test_sampled_runs_use_the_explicit_rule(tmp_path):
    """A sampled run integrates its plant with Dormand-Prince, whatever engine says."""
    s, _ = load_scenario(_file(tmp_path, 'accuracy = 1e-4\nmode = "sampled"'))
    assert s.simulation.rtol == pytest.approx(tolerances(1e-4, "fast")[0], rel=1e-15)


def test_rtol_and_atol_are_kept_as_given(tmp_path):
    s, _ = load_scenario(_file(tmp_path, "rtol = 3e-7\natol = 4e-9"))
    assert (s.simulation.rtol, s.simulation.atol, s.simulation.accuracy) == (3e-7, 4e-9, None)


@pytest.mark.parametrize(
    "lines,fragments",
    [
        ("accuracy = 1e-5\nrtol = 1e-6", ["simulation.accuracy = 1e-05", "not both", "simulation.rtol = 1e-06"]),
        ("accuracy = 1e-5\natol = 1e-8", ["simulation.accuracy = 1e-05", "not both", "simulation.atol"]),
        ("accuracy = 1e-5\nrtol = 1e-6\natol = 1e-8", ["simulation.accuracy = 1e-05", "not both"]),
        ("rtol = 1e-6", ["simulation.rtol = 1e-06", "needs simulation.atol"]),
        ("atol = 1e-8", ["simulation.atol = 1e-08", "needs simulation.rtol"]),
        ("accuracy = 0.0", ["simulation.accuracy = 0.0", "greater than 0"]),
        ("accuracy = -1e-5", ["simulation.accuracy = -1e-05", "greater than 0"]),
        ("accuracy = 0.5", ["simulation.accuracy = 0.5", "less than or equal to 0.001"]),
        ("accuracy = 'fine'", ["simulation.accuracy = 'fine'", "number"]),
        ("accuracy = nan", ["simulation.accuracy", "finite"]),
        ("accuracy = 1e-16", ["simulation.accuracy = 1e-16", "below what double precision resolves"]),
    ],
)
def test_bad_accuracy_is_one_line_naming_file_key_value(tmp_path, capsys, lines, fragments):
    p = _file(tmp_path, lines)
    out = bad_input_lines(["run", str(p), "--no-progress", "--no-figures", "-o", str(tmp_path / "o")], capsys, str(p))
    assert len(out) == 1, out
    for f in fragments:
        assert f in out[0], (f, out[0])


def test_shipped_files_state_an_accuracy():
    """Every shipped gains file gives simulation.accuracy, none the engine's rtol or atol."""
    files = sorted(EXAMPLES.glob("*.toml"))
    assert len(files) >= 10
    for f in files:
        sim = tomllib.loads(f.read_text())["simulation"]
        assert "accuracy" in sim and "rtol" not in sim and "atol" not in sim, f.name


def test_init_writes_the_accuracy(tmp_path):
    from armbound.io.starter import gains_file

    text = gains_file("double_pendulum", out=tmp_path / "dp.toml")
    sim = tomllib.loads(text)["simulation"]
    assert sim["accuracy"] == config.DEFAULT_ACCURACY and "rtol" not in sim


# --- what it promises ------------------------------------------------------------------------


def _tight(setup, duration):
    setup.simulation = setup.simulation.model_copy(update=TIGHT)
    return simulate(setup, duration=duration)


def _at(path: Path, accuracy: float, duration: float, engine: str | None = None):
    s = load(path)
    rtol, atol = tolerances(accuracy, engine or s.simulation.engine)
    upd: dict[str, object] = {"rtol": rtol, "atol": atol, "output_dt": 0.01}
    if engine is not None:
        upd["engine"] = engine
    s.simulation = s.simulation.model_copy(update=upd)
    return simulate(s, duration=duration)


CASES = [
    # (file, engine, duration [s]): IV-B's l = 4096 network, the UR5's learning network
    (PAPER["B"], "implicit", 4.0),
    (PAPER["B"], "fast", 4.0),
    (EXAMPLES / "ur5.toml", "implicit", 4.0),
    (EXAMPLES / "ur5.toml", "fast", 4.0),
]


@pytest.mark.parametrize("path,engine,duration", CASES, ids=[f"{p.stem}-{e}" for p, e, _ in CASES])
def test_a_run_stays_within_its_accuracy_and_converges(path, engine, duration):
    """At accuracies 1e-3, 1e-4 and 1e-5 rad the run stays within each of q_tight (the implicit
    engine at rtol 1e-10) on the 0.01 s grid, and each tenfold smaller accuracy gives a smaller
    error; halving 1e-4 shrinks it too."""
    s = load(path)
    s.simulation = s.simulation.model_copy(update={"output_dt": 0.01})
    q_tight = _tight(s, duration).trajectory.q
    errors = {}
    for a in (1e-3, 1e-4, 5e-5, 1e-5):
        r = _at(path, a, duration, engine)
        assert r.complete, r.message
        errors[a] = float(np.abs(r.trajectory.q - q_tight).max())
        assert errors[a] <= a, (a, errors)
    assert errors[1e-5] < errors[1e-4] < errors[1e-3], errors
    assert errors[5e-5] < errors[1e-4], errors
