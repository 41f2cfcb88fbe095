"""`armbound sweep`: cases on a local Dask cluster, resumption after a kill, failures recorded,
and the plant perturbations the controller does not see."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import EXAMPLES

from armbound.cli import main
from armbound.io.build import load
from armbound.studies.sweep import Case, load_sweep, read_log, run_case, run_sweep

PENDULUM = EXAMPLES / "double_pendulum.toml"


def _sweep_file(tmp_path: Path, body: str, duration: float = 0.4) -> Path:
    p = tmp_path / "study.toml"
    p.write_text(f'base = "{PENDULUM}"\nduration = {duration}\n{body}')
    return p


def test_sweep_on_a_dask_cluster_matches_the_cases_run_one_by_one(tmp_path):
    """Four cases on a local cluster of two worker processes over loopback give the same
    metrics, to the last bit, as run_case called in this process."""
    path = _sweep_file(tmp_path, '[grid]\n"controller.K1[0]" = [5.0, 15.0]\n"plant.payload.mass" = [0.0, 0.5]\n')
    sweep = load_sweep(path)
    assert len(sweep.cases) == 4 and sweep.swept == ["controller.K1[0]", "plant.payload.mass"]
    rows = run_sweep(sweep, tmp_path / "out", workers=2, progress=False, figures=True)
    assert [r["status"] for r in rows] == ["ok"] * 4
    for case, row in zip(sweep.cases, rows):
        alone = run_case(str(sweep.base), case.params, sweep.duration)
        assert row["id"] == alone["id"] == case.id
        assert [j["rms_z1"] for j in row["joints"]] == [j["rms_z1"] for j in alone["joints"]]
        assert [j["peak_abs_torque"] for j in row["joints"]] == [j["peak_abs_torque"] for j in alone["joints"]]
    table = (tmp_path / "out" / "sweep.csv").read_text().splitlines()
    assert table[0].startswith("id,controller.K1[0],plant.payload.mass,status,error,wall_s,worst_rms_z1")
    assert len(table) == 5
    assert (tmp_path / "out" / "sweep.png").is_file() and (tmp_path / "out" / "sweep_heatmap.png").is_file()
    pq = pytest.importorskip("pyarrow.parquet")
    frame = pq.read_table(tmp_path / "out" / "sweep.parquet").to_pydict()
    assert frame["id"] == [c.id for c in sweep.cases] and frame["status"] == ["ok"] * 4


def test_sweep_on_an_existing_scheduler(tmp_path):
    """--scheduler ADDRESS: the same tasks on a Dask cluster that was already running."""
    import logging

    from dask.distributed import LocalCluster

    path = _sweep_file(tmp_path, '[zip]\n"plant.friction.viscous" = [0.0, 0.5]\n')
    sweep = load_sweep(path)
    with LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        silence_logs=logging.ERROR,
    ) as cluster:
        rows = run_sweep(sweep, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False, figures=False)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    rough, smooth = rows[1]["joints"][0]["rms_z1"], rows[0]["joints"][0]["rms_z1"]
    assert rough != smooth  # the friction reached the plant


def test_a_killed_sweep_resumes_and_runs_each_case_once(tmp_path):
    path = _sweep_file(tmp_path, '[grid]\n"controller.K1[0]" = [4.0, 6.0, 8.0, 10.0, 12.0, 14.0]\n', duration=6.0)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-c",
        "import sys; from armbound.cli import main; sys.exit(main())",
        "sweep",
        str(path),
        "-o",
        str(out),
        "--workers",
        "1",
        "--no-progress",
        "--no-figures",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(read_log(out)) < 2:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its Dask workers, without warning
    proc.wait()
    before = read_log(out)
    assert 2 <= len(before) < 6, "the kill must come halfway"
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert f"6 cases, {len(before)} already done, {6 - len(before)} to run" in proc.stdout
    ids = [json.loads(line)["id"] for line in (out / "cases.jsonl").read_text().splitlines() if line.strip()]
    assert sorted(ids) == sorted(c.id for c in load_sweep(path).cases)  # every case, each once
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert "6 cases, 6 already done, 0 to run" in proc.stdout


def test_a_failing_case_is_recorded_and_the_rest_complete(tmp_path, capsys):
    """K1 = 40 leaves no budget inside the pendulum's 30 N m (an error at build time); a 20-times
    heavier plant swings faster than a 0.5 rad/s envelope allows (stopped early); the other case
    completes."""
    path = _sweep_file(
        tmp_path,
        '[zip]\n"controller.K1[0]" = [10.0, 40.0, 10.0]\n"plant.mass_scale" = [1.0, 1.0, 20.0]\n'
        '"simulation.velocity_cap" = [100.0, 100.0, 0.5]\n',
        duration=3.0,
    )
    assert main(["sweep", str(path), "-o", str(tmp_path / "out"), "--no-progress", "--no-figures"]) == 1
    printed = capsys.readouterr().out
    assert "3 cases: 1 completed, 1 stopped early, 1 failed" in printed
    rows = {tuple(r["params"].values())[:2]: r for r in read_log(tmp_path / "out").values()}
    assert rows[(10.0, 1.0)]["status"] == "ok"
    assert rows[(40.0, 1.0)]["status"] == "error" and "leaves no budget" in rows[(40.0, 1.0)]["error"]
    assert rows[(10.0, 20.0)]["status"] == "incomplete" and "left the envelope" in rows[(10.0, 20.0)]["error"]
    assert 0.0 < rows[(10.0, 20.0)]["simulated_until_s"] < 3.0


def test_perturbations_the_controller_does_not_see():
    """mass_scale scales M and G; the payload adds J^T m J at the last frame; friction adds
    -b q'; the controller keeps the nominal model."""
    setup = load(EXAMPLES / "paper_model_based.toml")
    plant = setup.plant
    q, dq, tau = np.array([0.3, 0.7, 0.4]), np.array([0.2, -0.5, 0.1]), np.array([1.0, -2.0, 3.0])
    heavy = plant.perturbed(mass_scale=2.0)
    np.testing.assert_allclose(heavy.mass_matrix(q), 2.0 * plant.mass_matrix(q), rtol=1e-12)
    np.testing.assert_allclose(heavy.gravity(q), 2.0 * plant.gravity(q), rtol=1e-12, atol=1e-12)
    loaded = plant.perturbed(payload=1.5)
    tip = plant.model.nframes - 1
    pin.computeJointJacobians(plant.model, plant.data, q)
    pin.framesForwardKinematics(plant.model, plant.data, q)
    jac = pin.getFrameJacobian(plant.model, plant.data, tip, pin.LOCAL_WORLD_ALIGNED)[:3]
    np.testing.assert_allclose(loaded.mass_matrix(q) - plant.mass_matrix(q), 1.5 * jac.T @ jac, atol=1e-12)
    rough = plant.perturbed(friction=[0.5, 0.0, 2.0])
    np.testing.assert_allclose(
        rough.forward_dynamics(q, dq, tau),
        plant.forward_dynamics(q, dq, tau - np.array([0.5, 0.0, 2.0]) * dq),
        rtol=1e-12,
    )
    from armbound.studies.sweep import build_case

    case = build_case(EXAMPLES / "paper_model_based.toml", {"plant.mass_scale": 2.0}, duration=0.1)
    assert case.controller.model is not case.plant
    np.testing.assert_allclose(case.controller.model.mass_matrix(q), plant.mass_matrix(q), rtol=1e-12)


@pytest.mark.parametrize(
    "body, message",
    [
        ('[grid]\n"controller.Kx" = [1.0]\n', "controller.Kx"),
        ('[grid]\n"controller.K1" = [-1.0]\n', "controller.K1 = -1.0"),
        (
            '[grid]\n"plant.payload.mass" = [-2.0]\n',
            "plant.payload.mass = -2.0: Input should be greater than or equal to 0",
        ),
        ('[grid]\n"plant.gravity" = [1.0]\n', "plant.gravity = 1.0: unknown key"),
        ('[grid]\n"controller.K1[7]" = [1.0]\n', "controller.K1[7]: is not a key of the base gains file, or its index"),
        ('[zip]\n"controller.K1[0]" = [1.0, 2.0]\n"plant.payload.mass" = [1.0]\n', "zip: lists must have one length"),
        ("[random]\nsamples = 0\n", "random.samples = 0"),
        (
            '[random]\nsamples = 4\n"plant.payload.mass" = { uniform = [2.0, 1.0] }\n',
            "random.plant.payload.mass.uniform",
        ),
        ("speed = 3\n", "speed = 3: unknown key"),
        ("grid = 3\n", "grid = 3: must be a table of dotted keys"),
        (
            "[grid]\n"
            + "".join(f'"controller.K1[{i}]" = [{", ".join(["1.0"] * 1000)}]\n' for i in range(2))
            + f'"plant.payload" = [{", ".join(["0.0"] * 1000)}]\n',
            "grid: makes 1e+09 cases",
        ),
        (
            '[random]\nsamples = 100000\n"plant.payload" = { uniform = [0.0, 1.0] }\n'
            '[grid]\n"plant.friction" = [0.0, 1.0]\n',
            "makes 2e+05 cases",
        ),
        (
            '[grid]\n"simulation.duration" = [0.1, 0.2]\n',
            "duration = 0.4: is set, and the cases vary simulation.duration",
        ),
        ('window = [0.0, 5.0]\n[grid]\n"controller.K1[0]" = [5.0]\n', "window = [0.0, 5.0]: ends after the run"),
    ],
)
def test_bad_sweep_files(tmp_path, capsys, body, message):
    path = _sweep_file(tmp_path, body)
    assert main(["sweep", str(path), "-o", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(path) in err and message in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "text, message",
    [
        ("duration = 1.0\n", "base: is required"),
        ("base = 3\n", "base = 3: must be a path (a string)"),
        ('base = "nothere.toml"\n', "nothere.toml: no such file"),
    ],
)
def test_sweep_base(tmp_path, capsys, text, message):
    path = tmp_path / "study.toml"
    path.write_text(text)
    assert main(["sweep", str(path), "-o", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err


def test_random_samples_are_reproducible(tmp_path):
    body = (
        '[random]\nsamples = 5\nseed = 3\n"plant.mass_scale" = { uniform = [0.8, 1.2] }\n'
        '"controller.K1[1]" = { choice = [5.0, 10.0] }\n'
    )
    a, b = load_sweep(_sweep_file(tmp_path, body)), load_sweep(_sweep_file(tmp_path, body))
    assert [c.params for c in a.cases] == [c.params for c in b.cases] and len(a.cases) == 5
    assert all(0.8 <= c.params["plant.mass_scale"] <= 1.2 for c in a.cases)
    assert Case({"x": 1}).id == Case({"x": 1}).id != Case({"x": 2}).id


def test_sweep_without_dask_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    """Dask is the `sweep` extra: without it, `armbound sweep` is one line naming the extra."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a))
    path = _sweep_file(tmp_path, '[grid]\n"controller.K1[0]" = [5.0]\n')
    assert main(["sweep", str(path), "-o", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "armbound: error: armbound sweep runs on Dask, which is not installed: pip install 'armbound[sweep]'"
    ]
    assert not (tmp_path / "out").exists()


def test_a_torn_last_line_is_repaired_not_glued(tmp_path):
    """A kill in the middle of an append leaves a line without its end: the next run drops it
    (that case runs again) and appends whole lines after it."""
    path = _sweep_file(tmp_path, '[grid]\n"controller.K1[0]" = [5.0, 15.0, 25.0]\n', duration=0.05)
    sweep = load_sweep(path)
    out = tmp_path / "out"
    run_sweep(sweep, out, workers=1, progress=False, figures=False)
    log = out / "cases.jsonl"
    lines = log.read_bytes().splitlines(keepends=True)
    assert len(lines) == 3
    log.write_bytes(b"".join(lines[:2]) + lines[2][: len(lines[2]) // 2])  # the third cut in two
    rows = run_sweep(load_sweep(path), out, workers=1, progress=False, figures=False)
    assert [r["status"] for r in rows] == ["ok"] * 3
    again = log.read_text().splitlines()
    assert len(again) == 3 and all(json.loads(x)["id"] in {c.id for c in sweep.cases} for x in again)


@pytest.mark.parametrize("damage", [b"\x00\xff", b"[1, 2]", b'{"fingerprint": 3}'])
def test_a_damaged_sweep_json_is_one_line(tmp_path, capsys, damage):
    path = _sweep_file(tmp_path, '[grid]\n"controller.K1[0]" = [5.0]\n', duration=0.05)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "-o", str(out), "--no-progress", "--no-figures", "--workers", "1"]) == 0
    capsys.readouterr()
    (out / "sweep.json").write_bytes(damage)
    assert main(["sweep", str(path), "-o", str(out), "--no-progress", "--no-figures", "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "sweep.json: damaged" in err and "Traceback" not in err, err


def test_damaged_rows_of_cases_jsonl_are_run_again(tmp_path):
    path = _sweep_file(tmp_path, '[grid]\n"controller.K1[0]" = [5.0, 15.0]\n', duration=0.05)
    sweep = load_sweep(path)
    out = tmp_path / "out"
    out.mkdir()
    bad = [
        "[]",
        json.dumps({"id": sweep.cases[0].id}),
        json.dumps({"id": sweep.cases[1].id, "params": {}, "status": "ok", "joints": [{"name": 3}]}),
    ]
    (out / "cases.jsonl").write_text("\n".join(bad) + "\n")
    assert read_log(out) == {}


def test_editing_the_base_urdf_changes_the_fingerprint(tmp_path, capsys):
    import shutil

    from conftest import URDF

    shutil.copy(URDF / "double_pendulum.urdf", tmp_path / "dp.urdf")
    base = tmp_path / "dp.toml"
    base.write_text(PENDULUM.read_text().replace("../urdf/double_pendulum.urdf", "dp.urdf"))
    path = tmp_path / "study.toml"
    path.write_text(f'base = "{base}"\nduration = 0.05\n[grid]\n"controller.K1[0]" = [5.0]\n')
    before = load_sweep(path).fingerprint()
    assert load_sweep(path).fingerprint() == before
    urdf = tmp_path / "dp.urdf"
    urdf.write_text(urdf.read_text().replace("<robot", "<!-- edited -->\n<robot", 1))
    assert load_sweep(path).fingerprint() != before


def test_two_sweeps_into_one_folder_at_once_are_refused(tmp_path, capsys):
    from armbound.io import outdir

    path = _sweep_file(tmp_path, '[grid]\n"controller.K1[0]" = [5.0]\n', duration=0.05)
    out = tmp_path / "out"
    outdir.prepare(out, "sweep", False)
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        outdir.lock(out)  # as the first sweep holds it: a live process's id and start time
        (out / outdir.LOCK).write_text(f"{holder.pid} {outdir._start_time(holder.pid)}\n")
        for extra in ([], ["--overwrite"]):
            assert main(["sweep", str(path), "-o", str(out), "--no-progress", *extra]) == 2
            assert "in use by another armbound process" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()
