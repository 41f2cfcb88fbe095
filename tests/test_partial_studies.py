"""Studies that stop part way keep what they computed: a comparison's table with a variant that
stopped early, a sweep case that says which of its runs stopped, an interrupted sweep that
writes its finished cases and resumes, and a sweep or comparison whose table cannot be written
saved in a fallback folder."""

from __future__ import annotations

import json
from pathlib import Path

from conftest import PAPER, falling_slider

from armbound.cli import main


def test_compare_table_reports_a_variant_that_stopped_early():
    """A variant that stopped before its window (no samples there: every value None) is printed
    as stopped early, with the other variants' numbers, instead of crashing the table."""
    from armbound.studies import compare

    def variant(values, complete=True, message=""):
        joints = [
            {"name": "joint_1", "rms_z1": values, "max_abs_z1": values, "torque_min": values, "torque_max": values}
        ]
        return {"window_s": [10.0, 20.0], "joints": joints, "complete": complete, "message": message}

    summary = {
        "variants": {"nn": variant(1e-3), "off": variant(None, False, "left the envelope at t = 0.5 s")},
        "learning_gain": None,
        "frozen_gain": None,
        "twin_gain": None,
        "model_gap": None,
        "approximation": {"joints": [{"name": "joint_1", "error": None, "saturated": False}]},
    }
    text = compare.table(summary)
    assert "off          STOPPED EARLY: left the envelope at t = 0.5 s" in text
    assert "1.000e-03" in text and "learned term" in text


def test_a_sweep_case_says_which_of_its_runs_stopped_early(tmp_path, monkeypatch):
    """learning_gain = true: when the learning-off run leaves its envelope, the case is
    incomplete, its error says it was that run and why, and both runs' outcomes are recorded."""
    from armbound.io.build import load
    from armbound.studies import compare
    from armbound.studies.sweep import run_case

    falls = falling_slider(tmp_path, duration=3.0)
    monkeypatch.setattr(compare, "variant", lambda setup, name, *a, **k: load(falls))
    row = run_case(str(PAPER["B"]), {}, duration=0.2, window=(0.1, 0.2), learning_gain=True)
    assert row["runs"]["nn"]["complete"] and not row["runs"]["off"]["complete"]
    assert row["status"] == "incomplete"
    assert row["error"].startswith("the learning-off run: left the envelope")


def _small_sweep(tmp_path: Path) -> Path:
    s = tmp_path / "s.toml"
    s.write_text(
        f'base = "{PAPER["B"]}"\nname = "small"\nduration = 0.05\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0, 7.0]\n'
    )
    return s


def _run_small_sweep(tmp_path: Path, out: Path) -> int:
    """``armbound sweep`` of :func:`_small_sweep` on one worker, without figures: its status."""
    return main(
        ["sweep", str(_small_sweep(tmp_path)), "--no-progress", "--no-figures", "--workers", "1", "-o", str(out)]
    )


def test_an_interrupted_sweep_writes_its_finished_cases(tmp_path, capsys, monkeypatch):
    """Ctrl-C, SIGTERM or SIGHUP during a sweep (here raised after the first finished case): the
    table holds the finished cases, the message says how to resume, the status is the signal's."""
    from armbound.studies import sweep as sweep_mod

    real = sweep_mod.run_sweep

    def interrupted_after_one(*a, **k):
        def on_row(row):
            raise KeyboardInterrupt

        return real(*a, **{**k, "on_row": on_row})

    monkeypatch.setattr(sweep_mod, "run_sweep", interrupted_after_one)
    out = tmp_path / "o"
    assert _run_small_sweep(tmp_path, out) == 130
    err = capsys.readouterr().err
    assert "interrupted; 1 of 3 cases finished" in err and "resumes" in err and "Traceback" not in err
    lines = (out / "sweep.csv").read_text().splitlines()
    assert len(lines) == 2 and ",ok," in lines[1]
    monkeypatch.setattr(sweep_mod, "run_sweep", real)
    assert _run_small_sweep(tmp_path, out) == 0
    assert "1 already done, 2 to run" in capsys.readouterr().out
    assert len((out / "sweep.csv").read_text().splitlines()) == 4


def test_a_sweep_table_that_cannot_be_written_goes_to_a_fallback(tmp_path, capsys, monkeypatch):
    from armbound.studies import sweep as sweep_mod

    real = sweep_mod.write_table
    calls = []

    def flaky(s, rows, folder, figures=True, **kw):
        calls.append(folder)
        if len(calls) == 1:
            raise OSError(28, "No space left on device")
        return real(s, rows, folder, figures, **kw)

    monkeypatch.setattr(sweep_mod, "write_table", flaky)
    out = tmp_path / "o"
    assert _run_small_sweep(tmp_path, out) == 0
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "cannot write the sweep" in x)
    spare = Path(line.rsplit("cases in ", 1)[1])
    assert "No space left on device" in line and "saved its 3 finished cases" in line
    assert len((spare / "sweep.csv").read_text().splitlines()) == 4
    assert len((spare / "cases.jsonl").read_text().splitlines()) == 3


def test_a_compare_that_cannot_write_its_table_goes_to_a_fallback(tmp_path, capsys, monkeypatch):
    from armbound.io import results

    real = results._atomic_write

    def flaky(path, data):
        if Path(path).name == "compare.json" and Path(path).parent == tmp_path / "c":
            raise OSError(28, "No space left on device")
        return real(path, data)

    monkeypatch.setattr(results, "_atomic_write", flaky)
    assert (
        main(
            [
                "compare",
                str(PAPER["B"]),
                "--duration",
                "0.2",
                "--window",
                "0.1",
                "0.2",
                "--no-figures",
                "-o",
                str(tmp_path / "c"),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "cannot write the comparison" in x)
    spare = Path(line.rsplit("saved it in ", 1)[1])
    assert set(json.loads((spare / "compare.json").read_text())["variants"]) >= {"nn", "off"}
