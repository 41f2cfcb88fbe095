"""The run folder: time series, metrics.json, figures (the metrics themselves are computed in
:mod:`armbound.studies.metrics`)."""

from __future__ import annotations

import csv
import io
import json
import os
import sys
import tempfile
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..control import has_network
from ..sim.simulation import SimulationResult

# The metrics live with the studies (armbound.studies.metrics); re-exported here for the code
# that imports them from the run folder's module.
from ..studies.metrics import (  # noqa: F401
    DEFAULT_WINDOW_S,
    HF_SETTLE_S,
    HF_WARN,
    HF_WINDOW_S,
    NEAR_BOUND,
    chosen_values,
    compute_metrics,
    default_window,
    high_frequency_fraction,
    run_window,
    window_mask,
)
from ..viz import check_format
from .build import Setup
from .timing import Phases

if TYPE_CHECKING:
    from ..viz import plots


def default_run_folder(name: str, root: Path = Path("runs")) -> Path:
    """``runs/<name>-<YYYYmmdd-HHMMSS>``, with a suffix if that exists already."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = root / f"{name}-{stamp}"
    folder, k = base, 1
    while folder.exists():
        folder = base.with_name(f"{base.name}-{k}")
        k += 1
    return folder


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Permissions of written files: what open() would give (mkstemp's are 0600).
_FILE_MODE = 0o666 & ~_umask()


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path`` and rename it: ``path`` is either the
    old file or the whole new one, never half of it."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _columns(setup: Setup, result: SimulationResult) -> tuple[list[str], np.ndarray]:
    tr = result.trajectory
    names = setup.plant.joint_names
    header, cols = ["t"], [tr.t[:, None]]
    for label, arr in (("q", tr.q), ("q_d", tr.q_d), ("mu", tr.mu)):
        header += [f"{label}_{nm}" for nm in names]
        cols.append(arr)
    return header, np.hstack(cols)


def final_weights(setup: Setup, result: SimulationResult) -> np.ndarray | None:
    """theta_hat ``(n, l)`` at the end of the run (``None`` without a network)."""
    c = setup.controller
    if not has_network(c):  # the controllers with a network
        return None
    return c.theta(result.final_state[2 * setup.plant.n :]).copy()


def write_run(
    folder: Path,
    setup: Setup,
    result: SimulationResult,
    metrics: dict[str, Any],
    figures: bool = True,
    motion: bool = True,
    figure_format: str = "png",
    written: list[Path] | None = None,
    style: plots.Style | None = None,
    phases: Phases | None = None,
    fps: float | None = None,
) -> list[Path]:
    """Write the run folder; returns the files written (also appended to ``written`` as they
    are). Each file is written atomically, and ``metrics.json`` last.

    ``figure_format``: the figures are ``STEM.<figure_format>``, one of :data:`plots.FORMATS`
    (png, svg, pdf; another is :class:`ValueError` before anything is written); ``style``: the
    joints drawn and the paper style (:class:`armbound.viz.plots.Style`).

    ``motion``: also write ``motion.html``, the offline meshcat replay (see :mod:`armbound.viz.viewer`);
    a robot that cannot be drawn gets a warning on stderr instead, and the rest is still written.

    ``fps``: the replay's frames per second of simulated time (default
    :data:`armbound.viz.viewer.FPS`). ``phases``: times the phases ``write``, ``figures`` and
    ``replay`` (:class:`armbound.io.timing.Phases`) and announces each as it starts."""
    check_format(figure_format)
    phases = Phases() if phases is None else phases
    folder.mkdir(parents=True, exist_ok=True)
    tr = result.trajectory
    written = [] if written is None else written  # the caller's list: it sees what an interrupt left

    with phases("write", "writing the time series (timeseries.npz, timeseries.csv)"):
        _write_series(folder, setup, result, written)

    if figures and len(tr.t) > 1:
        with phases("figures", f"drawing the figures ({figure_format})"):
            from ..viz import plots  # matplotlib: only a run that draws imports it

            makers = plots.figure_makers(setup, result, plots.DEFAULT_STYLE if style is None else style)
            for stem, data in plots.encoded_figures(makers, figure_format):
                path = folder / f"{stem}.{figure_format}"
                _atomic_write(path, data)
                written.append(path)

    if motion and len(tr.t) > 0:
        with phases("replay", "writing the replay (motion.html)"):
            _write_motion(folder, setup, result, metrics, written, fps)
    # last: a folder whose metrics.json says the run is saved holds every other file
    with phases("write"):
        metrics["timings_s"] = phases.as_dict()
        write_metrics(folder, metrics)
    written.append(folder / "metrics.json")
    return written


def _write_motion(
    folder: Path, setup: Setup, result: SimulationResult, metrics: dict[str, Any], written: list, fps: float | None
) -> None:
    """``motion.html``, or a warning on stderr saying why not."""
    tr = result.trajectory
    from ..viz import viewer

    try:
        m = (
            viewer.Motion(
                tr.t,
                tr.q,
                tr.q_d,
                tr.mu,
                result.torque_lower,
                result.torque_upper,
                metrics["robot_model"],
                setup.name,
            )
            if metrics.get("robot_model")
            else None
        )
        if m is None:
            print(
                f"warning: {folder / 'motion.html'}: not written, the robot was not loaded from a URDF",
                file=sys.stderr,
            )
        else:
            html = viewer.motion_page(m, viewer.FPS if fps is None else fps)
            _atomic_write(folder / "motion.html", html.encode())
            written.append(folder / "motion.html")
    except viewer.ViewerError as exc:
        print(f"warning: {folder / 'motion.html'}: not written: {exc}", file=sys.stderr)


def _write_series(folder: Path, setup: Setup, result: SimulationResult, written: list) -> None:
    """``timeseries.npz``, ``timeseries.csv``, ``network.npz`` (with a network) and ``gains.toml``."""
    tr = result.trajectory
    arrays = {k: getattr(tr, k) for k in ("t", "q", "dq", "q_d", "dq_d", "z1", "z2", "mu", "theta_norm")}
    if tr.dq_hat is not None:
        arrays["dq_hat"] = tr.dq_hat
    arrays["torque_lower"], arrays["torque_upper"] = result.torque_lower, result.torque_upper
    arrays["joint_names"] = np.array(setup.plant.joint_names)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    _atomic_write(folder / "timeseries.npz", buf.getvalue())
    written.append(folder / "timeseries.npz")

    header, table = _columns(setup, result)
    text = io.StringIO()
    w = csv.writer(text, lineterminator="\n")
    w.writerow(header)
    w.writerows([[f"{x:.10g}" for x in row] for row in table])
    _atomic_write(folder / "timeseries.csv", text.getvalue().encode())
    written.append(folder / "timeseries.csv")

    weights = final_weights(setup, result)
    if weights is not None:
        from ..control.netfile import network_bytes

        c = setup.controller
        assert has_network(c) and c.network is not None  # final_weights gave its weights
        _atomic_write(
            folder / "network.npz",
            network_bytes(c.network, weights, setup.plant.source, setup.plant.joint_names),
        )
        written.append(folder / "network.npz")

    if setup.source_bytes is not None:  # the gains file as it was read, whatever became of it since
        _atomic_write(folder / "gains.toml", setup.source_bytes)
        written.append(folder / "gains.toml")


def write_metrics(folder: Path, metrics: dict[str, Any]) -> Path:
    """Write ``metrics.json`` (atomically); returns its path."""
    _atomic_write(folder / "metrics.json", (json.dumps(metrics, indent=2, default=_plain) + "\n").encode())
    return folder / "metrics.json"


def _plain(value):
    """JSON for the NumPy scalars a metric may hold."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON")
