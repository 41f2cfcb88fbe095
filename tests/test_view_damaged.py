"""`armbound view` of a damaged run folder (metrics.json that is not JSON or not a run's, a
truncated or incomplete timeseries.npz) or with a host that is not here: one line on stderr,
status 2, no traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import one_error_line

from armbound.cli import main


def _damaged(run_folder: Path, tmp_path: Path, how: str) -> Path:
    import shutil

    import numpy as np

    d = tmp_path / how
    shutil.copytree(run_folder, d)
    if how == "metrics_garbage":
        (d / "metrics.json").write_bytes(b"\x00\xff{not json")
    elif how == "metrics_list":
        (d / "metrics.json").write_text("[1, 2]")
    elif how == "npz_truncated":
        data = (d / "timeseries.npz").read_bytes()
        (d / "timeseries.npz").write_bytes(data[: len(data) // 3])
    elif how == "npz_missing_q":
        with np.load(d / "timeseries.npz") as z:
            arrays = {k: z[k] for k in z.files if k != "q"}
        np.savez(d / "timeseries.npz", **arrays)
    elif how == "npz_wrong_shape":
        with np.load(d / "timeseries.npz") as z:
            arrays = {k: z[k] for k in z.files}
        arrays["q"] = arrays["q"][:, :2]
        np.savez(d / "timeseries.npz", **arrays)
    elif how == "robot_not_a_dict":
        m = json.loads((d / "metrics.json").read_text())
        m["robot_model"] = 7
        (d / "metrics.json").write_text(json.dumps(m))
    return d


@pytest.mark.parametrize(
    "how", ["metrics_garbage", "metrics_list", "npz_truncated", "npz_missing_q", "npz_wrong_shape", "robot_not_a_dict"]
)
def test_view_of_a_damaged_folder_is_one_line(run_folder, tmp_path, capsys, how):
    d = _damaged(run_folder, tmp_path, how)
    assert main(["view", str(d)]) == 2
    line = one_error_line(capsys)
    assert str(d) in line


def test_view_with_a_host_that_is_not_here_is_one_line(run_folder, capsys):
    assert main(["view", str(run_folder), "--host", "no-such-host.invalid"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--host no-such-host.invalid" in err[0], err
