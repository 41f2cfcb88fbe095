"""Bad input: one line on stderr naming the file, the key and the value; exit status 2; no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import EXAMPLES, PAPER, URDF, bad_input_lines, gains_file, run_argv, run_error

BASE = PAPER["B"].read_text()


def variant(tmp_path: Path, old: str, new: str, name: str = "bad.toml") -> Path:
    """The IV-B gains file as shipped (its URDF path relative) with ``old`` replaced by ``new``,
    in ``tmp_path/examples`` next to a copy of the URDF in ``tmp_path/urdf``."""
    (tmp_path / "urdf").mkdir(exist_ok=True)
    (tmp_path / "urdf" / "rrp.urdf").write_text((URDF / "rrp.urdf").read_text())
    return gains_file(tmp_path / "examples", BASE, (old, new), name=name)


CASES = [
    # (old, new, expected fragments: key and value, and armbound's reason where it gives one; a
    # range or type check's sentence is pydantic's and not pinned)
    ("K = [100.0, 100.0, 100.0]", "K = [100.0, 100.0]", ["controller.K", "[100.0, 100.0]", "3 joints"]),
    ("K = [100.0, 100.0, 100.0]", "K = [0.0, 100.0, 100.0]", ["controller.K[0]", "= 0.0"]),
    ("K = [100.0, 100.0, 100.0]", "K = [-5, 100.0, 100.0]", ["controller.K[0]", "= -5"]),
    ("K1 = [10.0, 10.0, 10.0]", "K1 = [10.0, 0.0, 10.0]", ["controller.K1[1]", "= 0.0"]),
    ("mu_plus = [1.0, 2.0, 2.0]", "mu_plus = [1.0, 2.0, 0.0]", ["controller.mu_plus[2]", "= 0.0"]),
    ("mu_minus = [-2.0, -1.0, -2.0]", "mu_minus = [-2.0, 0.5, -2.0]", ["controller.mu_minus[1]", "= 0.5"]),
    ("K = [100.0, 100.0, 100.0]", "K = [nan, 100.0, 100.0]", ["controller.K[0] = nan"]),
    ("K = [100.0, 100.0, 100.0]", 'K = "stiff"', ["controller.K = 'stiff'"]),
    ("K = [100.0, 100.0, 100.0]", "K = [100.0, 100.0, 100.0]\nKx = 3", ["controller.Kx", "= 3", "unknown key"]),
    ("[simulation]", "[simulaton]", ["simulaton", "unknown key"]),
    ("duration = 20.0", "duration = -1.0", ["simulation.duration", "= -1.0"]),
    ("q = [0.05, 0.56, -0.05]", "q = [0.05, 0.56]", ["initial.q", "[0.05, 0.56]"]),
    ("gamma = [100.0, 50.0, 100.0]", "gamma = [100.0, 50.0, -1.0]", ["network.gamma[2]", "= -1.0"]),
    ('kind = "state_feedback"', 'kind = "pid"', ["controller.kind", "'pid'"]),
    ('urdf = "../urdf/rrp.urdf"', 'urdf = "../urdf/nothere.urdf"', ["robot.urdf", "nothere.urdf", "no such file"]),
    ("q = [0.05, 0.56, -0.05]", "q = [0.05, 0.56, -5.0]", ["initial.q[2]", "-5.0", "limits"]),
]


@pytest.mark.parametrize("old,new,fragments", CASES, ids=[c[1][:30] for c in CASES])
def test_bad_gains_file(tmp_path, capsys, old, new, fragments):
    line = run_error(variant(tmp_path, old, new), capsys)
    for frag in fragments:
        assert frag in line, line


def test_toml_syntax_error(tmp_path, capsys):
    path = variant(tmp_path, "K = [100.0, 100.0, 100.0]", "K = [100.0, 100.0")
    assert f"{path}: TOML syntax error" in run_error(path, capsys)


def test_missing_file(tmp_path, capsys):
    line = run_error(tmp_path / "nope.toml", capsys)
    assert "no such file" in line


def test_directory_instead_of_file(tmp_path, capsys):
    d = tmp_path / "dir.toml"
    d.mkdir()
    assert "is a directory" in run_error(d, capsys)


def test_not_utf8(tmp_path, capsys):
    p = tmp_path / "binary.toml"
    p.write_bytes(b"\xff\xfe\x00garbage")
    assert "cannot read" in run_error(p, capsys)


def test_malformed_urdf(tmp_path, capsys):
    path = variant(tmp_path, "[network]", "[network]")  # as shipped
    (tmp_path / "urdf" / "rrp.urdf").write_text("<robot name='x'><link name='a'>")
    line = run_error(path, capsys)
    assert "robot.urdf" in line and "rrp.urdf" in line


def test_missing_section(tmp_path, capsys):
    network = BASE[BASE.index("[network]") : BASE.index("[simulation]")]
    path = gains_file(tmp_path, PAPER["B"], (network, ""), name="nonet.toml")
    line = run_error(path, capsys)
    assert "network" in line and "required" in line


def test_console_script_prints_no_traceback(tmp_path):
    """The installed entry point, in a subprocess: exit 2 and a single line."""
    path = variant(tmp_path, "K1 = [10.0, 10.0, 10.0]", "K1 = [10.0, 10.0, -10.0]")
    proc = subprocess.run([sys.executable, "-m", "armbound", "run", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "controller.K1[2] = -10.0" in proc.stderr


def test_config_error_survives_a_process_boundary():
    """Parallel runs and sweeps send errors back from worker processes: a pickled ConfigError
    keeps its file, key, value and message."""
    import pickle

    from armbound.errors import ConfigError

    for err in (
        ConfigError("a.toml", "network.gamma", "has 2 entries", [1.0, 2.0]),
        ConfigError("b.toml", None, "not a file"),
    ):
        back = pickle.loads(pickle.dumps(err))
        assert (back.path, back.key, back.reason, str(back)) == (err.path, err.key, err.reason, str(err))
        assert back.value == err.value or (back.value is ConfigError._MISSING and err.value is ConfigError._MISSING)


def test_every_error_of_a_gains_file_at_once(tmp_path, capsys):
    """One pass reports every error found without running, one line each: here the schema's
    (two values out of range and an unknown key), then, once those are fixed, the build's (a
    start outside the limits on two joints, a reference beyond both limits and the velocity limit
    of one joint, and a K1 that leaves no budget)."""
    p = gains_file(
        tmp_path,
        PAPER["A"],
        ("K = [", "K = [-1.0, "),
        ("[simulation]", "[simulation]\nspeed = 3"),
        ("accuracy = 1e-5", "accuracy = -1.0"),
        name="schema.toml",
    )
    err = bad_input_lines(
        run_argv(p, figures=True, motion=True),
        capsys,
        "simulation.speed = 3: unknown key",
        "simulation.accuracy",
        "controller.K",
    )
    assert len(err) >= 3 and all(line.startswith(f"armbound: error: {p}: ") for line in err), err
    assert err[0].startswith(f"armbound: error: {p}: simulation.speed"), err  # unknown keys first
    p = gains_file(
        tmp_path,
        EXAMPLES / "ur5.toml",
        ("q = [0.1, -1.4, 1.4, -1.5, -1.5, 0.1]", "q = [10.0, -10.0, 1.4, -1.5, -1.5, 0.1]"),
        ("amplitude = [0.4, 0.3, 0.3, 0.3, 0.3, 0.3]", "amplitude = [0.4, 0.3, 0.3, 0.3, 0.3, 7.0]"),
        ("K1 = [40.0, 40.0, 40.0, 10.0, 10.0, 10.0]", "K1 = [40.0, 40.0, 40.0, 30.0, 10.0, 10.0]"),
        name="build.toml",
    )
    errors = bad_input_lines(run_argv(p, figures=True, motion=True), capsys)
    joined = "\n".join(errors)
    assert len(errors) == 6, errors
    assert "controller.K1[3] = 30.0: leaves no budget" in joined
    assert "reference: q_d of joint 'wrist_3_joint' reaches 7 rad" in joined
    assert "reference: q_d of joint 'wrist_3_joint' reaches -7 rad" in joined
    assert "reference: q_d' of joint 'wrist_3_joint' reaches 7 rad/s" in joined
    assert "initial.q[0] = 10.0: outside joint 'shoulder_pan_joint' limits" in joined
    assert "initial.q[1] = -10.0: outside joint 'shoulder_lift_joint' limits" in joined
