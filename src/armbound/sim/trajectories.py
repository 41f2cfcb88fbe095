"""References from a gains file's ``[reference]``: waypoints, trajectory files and Cartesian
paths, turned into :class:`armbound.control.reference.Piecewise` (C2 quintic or cubic segments), and the
check of any reference against the robot's limits before a run.

* ``waypoints``: joint-space points with their times. ``interpolation = "quintic"`` joins them by
  rest-to-rest quintics (q' = q'' = 0 at each point, optional dwell); ``"spline"`` by a C2 cubic
  spline, clamped (q' = 0) at both ends, or periodic with ``repeat``.
* ``file``: a CSV (header ``t`` and the joint names, optional ``<joint>.dq`` and ``<joint>.ddq``
  columns) or an NPZ (``t``, ``q``, optional ``dq``, ``ddq``, ``joint_names``); a C2 cubic spline
  through the positions, or the quintic Hermite through positions, velocities and accelerations
  where the file has them.
* ``cartesian``: poses of a frame, interpolated with rest at each waypoint (positions on
  straight lines, orientations on the shortest rotation), turned into joints by inverse kinematics
  (:mod:`armbound.sim.ik`) every :data:`IK_STEP` seconds and joined by a C2 spline. The joints
  the poses leave free are pulled towards ``posture`` (default: the IK's seed, ``initial.q`` or
  the middle of the limits), so that a closed path ends in the configuration it starts from.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..control.reference import Piecewise, sample
from ..errors import Collector, ConfigError

#: [s] between the inverse-kinematics samples of a Cartesian path.
IK_STEP = 0.02
#: Tolerances of the pre-run limit check: position [rad] or [m], velocity (relative).
LIMIT_TOL, VELOCITY_RTOL = 1e-6, 1e-6


#: The shortest segment or dwell of a reference [s], the longest span of its times [s] (100
#: times the longest run), and the most inverse-kinematics samples of a Cartesian path.
MIN_SEGMENT, MAX_SPAN, MAX_IK_SAMPLES = 1e-6, 1e7, 200_000


def check_timing(r, path: Path, ik_step: float | None = None) -> None:
    """The segments and dwells of a waypoint or Cartesian reference, checked before anything is
    built from them: each segment and each non-zero dwell at least :data:`MIN_SEGMENT`, the whole
    span within :data:`MAX_SPAN`, and (``ik_step`` [s]) at most :data:`MAX_IK_SAMPLES` samples."""
    t = _times(r)
    h = np.diff(t)
    seg_key = (lambda j: f"reference.durations[{j}]") if r.times is None else (lambda j: f"reference.times[{j + 1}]")
    seg_val = (lambda j: r.durations[j]) if r.times is None else (lambda j: r.times[j + 1])
    found = Collector()
    short = np.flatnonzero(~(h >= MIN_SEGMENT))
    if short.size:
        j = int(short[0])
        found.add(
            ConfigError(
                path,
                seg_key(j),
                f"makes segment {j} last {h[j]:.3g} s; the shortest armbound takes is {MIN_SEGMENT:g} s",
                seg_val(j),
            )
        )
    dwell = _dwell(r, len(t))
    bad = np.flatnonzero((dwell > 0) & ~(dwell >= MIN_SEGMENT))
    if bad.size:
        j = int(bad[0])
        key = f"reference.dwell[{j}]" if isinstance(r.dwell, list) else "reference.dwell"
        found.add(ConfigError(path, key, f"must be 0 or at least {MIN_SEGMENT:g} s", float(dwell[j])))
    span = float(abs(t[0]) + (t[-1] - t[0]) + dwell.sum())
    if not span <= MAX_SPAN:
        if not dwell.sum() <= MAX_SPAN / 2:
            key, value = "reference.dwell", r.dwell
        else:
            key, value = ("reference.durations", r.durations) if r.times is None else ("reference.times", r.times)
        found.add(
            ConfigError(
                path, key, f"makes the reference span {span:.3g} s; armbound takes at most {MAX_SPAN:g} s", value
            )
        )
    elif ik_step is not None and not short.size:
        samples = int(np.sum(np.ceil(h / ik_step)) + np.sum(np.ceil(dwell / ik_step)) + 1)
        if samples > MAX_IK_SAMPLES:
            key, value = ("reference.durations", r.durations) if r.times is None else ("reference.times", r.times)
            found.add(
                ConfigError(
                    path,
                    key,
                    f"makes the Cartesian path {span:.3g} s long, {samples} inverse-kinematics samples "
                    f"(one every {ik_step:g} s); armbound solves at most {MAX_IK_SAMPLES}",
                    value,
                )
            )
    found.raise_any()


def _times(r) -> np.ndarray:
    if r.times is not None:
        return np.asarray(r.times, dtype=float)
    return np.concatenate(([0.0], np.cumsum(r.durations)))


def _dwell(r, k: int) -> np.ndarray:
    if r.dwell is None:
        return np.zeros(k)
    return np.broadcast_to(np.asarray(r.dwell, dtype=float), (k,)).copy()


def quintic_through(times: np.ndarray, points: np.ndarray, dwell: np.ndarray, repeat: bool) -> Piecewise:
    """Rest-to-rest quintic segments through ``points`` ``(k, n)`` at ``times`` [s], resting
    ``dwell[j]`` [s] at point j (the later times shift by it): the quintic Hermite with
    q' = q'' = 0 at every point, where a dwell is a point repeated."""
    knot_list, row_list = [times[0]], [points[0]]
    for j in range(len(points)):
        if dwell[j] > 0 and (j < len(points) - 1 or repeat):
            knot_list.append(knot_list[-1] + dwell[j])
            row_list.append(points[j])
        if j < len(points) - 1:
            knot_list.append(knot_list[-1] + times[j + 1] - times[j])
            row_list.append(points[j + 1])
    knots, rows = np.asarray(knot_list), np.asarray(row_list)
    zero = np.zeros_like(rows)
    return Piecewise.hermite(knots, rows, zero, zero, float(knots[-1] - knots[0]) if repeat else None)


def spline_through(times: np.ndarray, points: np.ndarray, repeat: bool) -> Piecewise:
    """The C2 cubic spline through ``points`` at ``times``: clamped (q' = 0) at both ends, or
    periodic with ``repeat``."""
    from scipy.interpolate import CubicSpline

    cs = CubicSpline(times, points, bc_type="periodic" if repeat else "clamped", axis=0)
    return Piecewise.from_ppoly(cs.x, cs.c, float(times[-1] - times[0]) if repeat else None)


def waypoints(r, n: int, path: Path) -> Piecewise:
    """The ``waypoints`` reference of the section ``r`` for ``n`` joints (``path``: the gains file, named in errors)."""
    points = np.asarray(r.points, dtype=float)
    if points.shape[1] != n:
        raise ConfigError(
            path, "reference.points[0]", f"has {points.shape[1]} entries, the robot has {n} joints", r.points[0]
        )
    check_timing(r, path)
    t = _times(r)
    if r.interpolation == "spline":
        return spline_through(t, points, r.repeat)
    return quintic_through(t, points, _dwell(r, len(points)), r.repeat)


@dataclass(frozen=True)
class Table:
    """A trajectory file's contents: ``t`` (K,) [s], ``q`` (K, n), optional ``dq`` and ``ddq``."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray | None
    ddq: np.ndarray | None


#: The most rows a trajectory file may have (a day at 1 kHz).
MAX_ROWS = 100_000_000


def _npz_table(raw: bytes, where: Path, joint_names: list[str], path: Path, key: str, shown: str) -> Table:
    """The trajectory of an NPZ file's bytes ``raw`` (:func:`read_trajectory`, which checks the
    rows' times after)."""
    from ..control.netfile import read_npz

    n = len(joint_names)

    class _Bad(Exception):
        pass

    try:
        data = read_npz(raw, {"t": "fiu", "q": "fiu", "dq": "fiu", "ddq": "fiu", "joint_names": "U"}, error=_Bad)
    except _Bad as exc:
        raise ConfigError(path, key, f"{where}: not a readable NPZ: {exc}", shown) from None
    for need in ("t", "q"):
        if need not in data:
            raise ConfigError(path, key, f"{where}: has no array {need!r} (it has {', '.join(data) or 'none'})", shown)
    if "joint_names" in data and [str(x) for x in data["joint_names"]] != joint_names:
        raise ConfigError(
            path,
            key,
            f"{where}: its joint_names {[str(x) for x in data['joint_names']]} are not the robot's {joint_names}",
            shown,
        )
    if "joint_names" in data and data["joint_names"].ndim != 1:
        raise ConfigError(path, key, f"{where}: joint_names must be one name per joint", shown)
    if data["t"].ndim != 1:
        raise ConfigError(path, key, f"{where}: t has shape {data['t'].shape}, expected one time per row", shown)
    t = data["t"].astype(float).reshape(-1)
    cols = {}
    for name in ("q", "dq", "ddq"):
        if name in data:
            a = np.atleast_2d(data[name].astype(float))
            if a.shape != (len(t), n):
                raise ConfigError(
                    path,
                    key,
                    f"{where}: {name} has shape {a.shape}, expected "
                    f"({len(t)}, {n}) (t has {len(t)} rows, the robot {n} joints)",
                    shown,
                )
            cols[name] = a
    return Table(t, cols["q"], cols.get("dq"), cols.get("ddq"))


def _csv_table(raw: bytes, where: Path, joint_names: list[str], path: Path, key: str, shown: str) -> Table:
    """The trajectory of a CSV file's bytes ``raw`` (:func:`read_trajectory`, which checks the
    rows' times after)."""
    try:  # a byte order mark (as spreadsheets write) is skipped
        text = raw.decode("utf-8-sig")
        rows = [row for row in csv.reader(io.StringIO(text, newline="")) if row and not row[0].lstrip().startswith("#")]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(path, key, f"{where}: cannot read ({exc.__class__.__name__})", shown) from None
    if len(rows) > MAX_ROWS:
        raise ConfigError(path, key, f"{where}: {len(rows)} rows, above the {MAX_ROWS} armbound reads", shown)
    if not rows:
        raise ConfigError(path, key, f"{where}: is empty", shown)
    header = [h.strip() for h in rows[0]]
    known = {"t"} | set(joint_names) | {f"{j}.{d}" for j in joint_names for d in ("dq", "ddq")}
    unknown = [h for h in header if h not in known]
    if unknown:
        raise ConfigError(
            path,
            key,
            f"{where}: unknown column {unknown[0]!r} (the columns are t, the "
            f"joint names {joint_names}, and <joint>.dq, <joint>.ddq)",
            shown,
        )
    missing = [h for h in ["t", *joint_names] if h not in header]
    if missing:
        raise ConfigError(
            path,
            key,
            f"{where}: no column {missing[0]!r} (the header needs t and every joint: {', '.join(joint_names)})",
            shown,
        )
    if len(set(header)) != len(header):
        raise ConfigError(path, key, f"{where}: a column appears twice in the header", shown)
    values = np.empty((len(rows) - 1, len(header)))
    for i, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise ConfigError(path, key, f"{where}: row {i + 2} has {len(row)} fields, the header {len(header)}", shown)
        for j, cell in enumerate(row):
            try:
                values[i, j] = float(cell)
            except ValueError:
                raise ConfigError(
                    path,
                    key,
                    f"{where}: row {i + 2}, column {header[j]!r}: {cell.strip()!r} is not a number",
                    shown,
                ) from None
    col = {h: values[:, j] for j, h in enumerate(header)}

    def block(suffix):
        names = [f"{j}.{suffix}" for j in joint_names]
        have = [h in col for h in names]
        if not any(have):
            return None
        if not all(have):
            raise ConfigError(
                path,
                key,
                f"{where}: has {suffix} columns for some joints only (missing {names[have.index(False)]!r})",
                shown,
            )
        return np.stack([col[h] for h in names], axis=1)

    return Table(col["t"], np.stack([col[j] for j in joint_names], axis=1), block("dq"), block("ddq"))


def read_trajectory(where: Path, joint_names: list[str], path: Path, records: list | None = None) -> Table:
    """Read a CSV or NPZ trajectory; every problem is a :class:`ConfigError` on
    ``reference.path`` that names the file and what is wrong. ``records`` gets the file's
    :class:`armbound.io.inputs.InputRecord`."""
    from ..io.inputs import read_input, record, why

    key = "reference.path"
    shown = str(where)
    if not where.exists():
        raise ConfigError(path, key, f"{where}: no such file", shown)
    if where.suffix.lower() not in (".npz", ".csv"):
        raise ConfigError(path, key, f"{where}: must be a .csv or .npz file", shown)
    try:
        raw = read_input(where, "reference")
    except OSError as exc:
        raise ConfigError(path, key, f"{where}: {why(exc)}", shown) from None
    if records is not None:
        records.append(record("reference", where, raw))
    if where.suffix.lower() == ".npz":
        table = _npz_table(raw, where, joint_names, path, key, shown)
    elif where.suffix.lower() == ".csv":
        table = _csv_table(raw, where, joint_names, path, key, shown)
    else:
        raise ConfigError(path, key, f"{where}: must be a .csv or .npz file", shown)
    if len(table.t) < 2:
        raise ConfigError(path, key, f"{where}: needs at least two rows, got {len(table.t)}", shown)
    for name in ("t", "q", "dq", "ddq"):
        a = getattr(table, name)
        if a is not None and not np.all(np.isfinite(a)):
            bad = int(np.argwhere(~np.isfinite(a))[0][0])
            raise ConfigError(
                path,
                key,
                f"{where}: {name} is not finite at row {bad + 1} (t = {table.t[bad]:g} s)"
                if name != "t"
                else f"{where}: t is not finite at row {bad + 1}",
                shown,
            )
    d = np.diff(table.t)
    if np.any(d <= 0):
        bad = int(np.argmax(d <= 0)) + 1
        raise ConfigError(
            path,
            key,
            f"{where}: t must increase, but row {bad + 1} has t = {table.t[bad]:g} s after {table.t[bad - 1]:g} s",
            shown,
        )
    if table.t[0] < 0:
        raise ConfigError(path, key, f"{where}: t starts at {table.t[0]:g} s, below 0", shown)
    if d.min() < 1e-9:
        bad = int(np.argmin(d)) + 1
        raise ConfigError(
            path,
            key,
            f"{where}: rows {bad} and {bad + 1} are {d.min():.3g} s apart; the closest armbound takes is 1e-09 s",
            shown,
        )
    if table.t[-1] > MAX_SPAN:
        raise ConfigError(
            path, key, f"{where}: t reaches {table.t[-1]:.3g} s; armbound takes at most {MAX_SPAN:g} s", shown
        )
    if (table.dq is None) != (table.ddq is None):
        raise ConfigError(path, key, f"{where}: give both velocity and acceleration columns, or neither", shown)
    return table


def file_reference(r, joint_names: list[str], path: Path, records: list | None = None) -> Piecewise:
    """The ``file`` reference of the section ``r``: its trajectory file read (:func:`read_trajectory`),
    relative to the gains file ``path``; ``records`` collects the file's input record."""
    where = path.parent / r.path
    tb = read_trajectory(where, joint_names, path, records)
    if r.repeat and not np.allclose(tb.q[0], tb.q[-1], rtol=0.0, atol=1e-9):
        raise ConfigError(
            path, "reference.repeat", f"{where}: with repeat = true the last row must equal the first", True
        )
    cycle = float(tb.t[-1] - tb.t[0]) if r.repeat else None
    if tb.dq is not None:
        return Piecewise.hermite(tb.t, tb.q, tb.dq, tb.ddq, cycle)
    if len(tb.t) < 3 and not r.repeat:
        return quintic_through(tb.t, tb.q, np.zeros(len(tb.t)), False)
    return spline_through(tb.t, tb.q, r.repeat)


class CartesianPath(Piecewise):
    """A joint reference from a Cartesian path. Beside the joint trajectory it keeps the frame's
    reference path: ``frame`` (its name) and :meth:`ee_position`."""

    frame: str
    _pose_knots: np.ndarray
    _pose_positions: np.ndarray

    def ee_position(self, t) -> np.ndarray:
        """The frame's reference position [m] at times ``t`` [s], ``(len(t), 3)``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k, p = self._pose_knots, self._pose_positions
        tt = t.copy()
        if self.cycle is not None:
            tt = k[0] + np.mod(tt - k[0], self.cycle)
        return np.stack([np.interp(tt, k, p[:, j]) for j in range(3)], axis=1)


def _smooth(u):
    """The rest-to-rest quintic time scaling on [0, 1]."""
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def cartesian_reference(r, plant, q_seed: np.ndarray, path: Path) -> CartesianPath:
    """The ``cartesian`` reference of the section ``r``: its path solved by the IK on ``plant`` from
    ``q_seed`` [rad] (``path``: the gains file, named in errors)."""
    from . import ik

    check_timing(r, path, IK_STEP)
    frame_id = ik.frame_id(plant, r.frame, path)
    pos = np.asarray(r.positions, dtype=float)
    rots = None
    if r.orientations is not None:
        rots = [ik.rpy_matrix(o) for o in r.orientations]
    t_pts = _times(r)
    dwell = _dwell(r, len(pos))
    posture = np.asarray(q_seed if getattr(r, "posture", None) is None else r.posture, dtype=float)
    # sample times along the path, resting at each waypoint (and dwelling there)
    samples_t, samples_p, samples_r, samples_w = [], [], [], []  # w: the waypoint a sample heads for
    t = t_pts[0]
    for j in range(len(pos)):
        if dwell[j] > 0 and (j < len(pos) - 1 or r.repeat):
            for u in np.linspace(0.0, 1.0, max(2, int(np.ceil(dwell[j] / IK_STEP)) + 1))[:-1]:
                samples_t.append(t + u * dwell[j])
                samples_w.append(j)
                samples_p.append(pos[j])
                samples_r.append(None if rots is None else rots[j])
            t += dwell[j]
        if j == len(pos) - 1:
            samples_t.append(t)
            samples_w.append(j)
            samples_p.append(pos[j])
            samples_r.append(None if rots is None else rots[j])
            break
        h = t_pts[j + 1] - t_pts[j]
        for u in np.linspace(0.0, 1.0, max(2, int(np.ceil(h / IK_STEP)) + 1))[:-1]:
            s = _smooth(u)
            samples_t.append(t + u * h)
            samples_w.append(j if u == 0.0 else j + 1)
            samples_p.append((1 - s) * pos[j] + s * pos[j + 1])
            samples_r.append(None if rots is None else ik.slerp(rots[j], rots[j + 1], s))
        t += h
    q = np.asarray(q_seed, dtype=float)
    q_list = []
    for k, (p, rot) in enumerate(zip(samples_p, samples_r)):
        q_prev = q
        q, err = ik.solve(plant, frame_id, p, rot, q_prev, posture)
        if k == 0 and err > ik.TOLERANCE:  # the first pose: try other starting guesses
            rng = np.random.default_rng(0)
            lo = np.where(np.isfinite(plant.lower), plant.lower, -np.pi)
            hi = np.where(np.isfinite(plant.upper), plant.upper, np.pi)
            for _ in range(16):
                q, err = ik.solve(plant, frame_id, p, rot, rng.uniform(lo, hi), posture)
                if err <= ik.TOLERANCE:
                    break
        if err > ik.TOLERANCE:
            wp = samples_w[k]
            raise ConfigError(
                path,
                f"reference.positions[{wp}]",
                f"cannot be reached by frame {r.frame!r} within the joint limits: the nearest "
                f"pose found is {err:.3g} m (or rad) away on the way there",
                [float(x) for x in pos[wp]],
            )
        q_list.append(q.copy())
    st = np.asarray(samples_t)
    qs = np.asarray(q_list)
    if r.repeat:
        gap = float(np.abs(qs[-1] - qs[0]).max())
        if gap > 1e-3:
            raise ConfigError(
                path,
                "reference.repeat",
                f"the inverse kinematics ends the cycle {gap:.3g} rad away "
                "from where it starts (another arm configuration for the same pose, or a "
                "joint limit on the way); give reference.posture (or initial.q) near the path, "
                "or repeat = false",
                True,
            )
        qs[-1] = qs[0]
    from scipy.interpolate import CubicSpline

    cs = CubicSpline(st, qs, bc_type="periodic" if r.repeat else "clamped", axis=0)
    cycle = float(st[-1] - st[0]) if r.repeat else None
    base = Piecewise.from_ppoly(cs.x, cs.c, cycle)
    out = CartesianPath(base.knots, base.coeffs, cycle)
    object.__setattr__(out, "frame", r.frame)
    object.__setattr__(out, "_pose_knots", st)
    object.__setattr__(out, "_pose_positions", np.asarray(samples_p))
    return out


def check_limits(plant, reference, duration: float, path: Path) -> dict:
    """Check the reference over ``[0, duration]`` [s] against each joint's URDF position limits
    (tolerance :data:`LIMIT_TOL`) and velocity limits where the URDF gives them (relative
    :data:`VELOCITY_RTOL`). Returns the peaks per joint (``peak_velocity``, ``peak_acceleration``);
    raises :class:`ConfigError` on ``reference`` naming the joint, the time and the value."""
    t = np.linspace(0.0, duration, max(2001, int(np.ceil(duration / 5e-3)) + 1))
    if isinstance(reference, Piecewise):
        t = np.union1d(t, reference.knots[(reference.knots >= 0.0) & (reference.knots <= duration)])
    q, dq, ddq = sample(reference, t)
    names = plant.joint_names
    found = Collector()
    for i, name in enumerate(names):
        lo, hi = plant.lower[i], plant.upper[i]
        k_hi, k_lo = int(np.argmax(q[:, i])), int(np.argmin(q[:, i]))
        unit = "m" if plant.joint_units[i] == "m" else "rad"
        if np.isfinite(hi) and q[k_hi, i] > hi + LIMIT_TOL:
            found.add(
                ConfigError(
                    path,
                    "reference",
                    f"q_d of joint {name!r} reaches {q[k_hi, i]:.6g} {unit} at "
                    f"t = {t[k_hi]:.4g} s, above its upper limit {hi:.6g} {unit}",
                )
            )
        if np.isfinite(lo) and q[k_lo, i] < lo - LIMIT_TOL:
            found.add(
                ConfigError(
                    path,
                    "reference",
                    f"q_d of joint {name!r} reaches {q[k_lo, i]:.6g} {unit} at "
                    f"t = {t[k_lo]:.4g} s, below its lower limit {lo:.6g} {unit}",
                )
            )
        vmax = plant.velocity_limit[i]
        k_v = int(np.argmax(np.abs(dq[:, i])))
        if np.isfinite(vmax) and vmax > 0 and abs(dq[k_v, i]) > vmax * (1 + VELOCITY_RTOL):
            found.add(
                ConfigError(
                    path,
                    "reference",
                    f"q_d' of joint {name!r} reaches {dq[k_v, i]:.6g} {unit}/s at "
                    f"t = {t[k_v]:.4g} s, beyond its velocity limit {vmax:.6g} {unit}/s",
                )
            )
    with np.errstate(invalid="ignore", over="ignore"):
        for i, name in enumerate(names):
            unit = "m" if plant.joint_units[i] == "m" else "rad"
            for label, per, a, cap in (
                ("q_d'", "/s", dq[:, i], MAX_REF_VELOCITY),
                ("q_d''", "/s^2", ddq[:, i], MAX_REF_ACCELERATION),
            ):
                bad = np.flatnonzero(~(np.abs(a) <= cap))
                if bad.size:
                    k = int(bad[0])
                    found.add(
                        ConfigError(
                            path,
                            "reference",
                            f"{label} of joint {name!r} reaches {a[k]:.3g} {unit}{per} "
                            f"at t = {t[k]:.4g} s; armbound takes a reference of at most {cap:g} {unit}{per} "
                            "whatever the URDF's limits",
                        )
                    )
                    break
    found.raise_any()
    return {"peak_velocity": np.abs(dq).max(axis=0).tolist(), "peak_acceleration": np.abs(ddq).max(axis=0).tolist()}


#: The fastest reference armbound takes, whatever the URDF's limits: |q_d'| [rad/s] or [m/s]
#: and |q_d''| [rad/s^2] or [m/s^2].
MAX_REF_VELOCITY, MAX_REF_ACCELERATION = 1e6, 1e9
