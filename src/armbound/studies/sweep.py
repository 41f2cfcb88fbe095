"""Sweeps and Monte Carlo studies: one gains file run many times with parameters varied.

A sweep file (TOML) names a base gains file and the parameters to vary::

    base = "../examples/ur5.toml"      # relative to the sweep file
    duration = 10.0                    # [s], optional: overrides simulation.duration
    learning_gain = true               # optional: also run each case with adaptation off

    [grid]                             # every combination (the cartesian product)
    "controller.K1[0:3]" = [20.0, 40.0, 60.0] # entries 0 to 2; a bare key gives every joint
    "plant.payload.mass" = [0.0, 1.0, 2.0]    # [kg] at the end effector

    [zip]                              # lists of one length, varied together
    "reference.omega" = [[1.0, 1.0, 1.0, 1.0, 1.0, 1.0], [2.0, 2.0, 2.0, 2.0, 2.0, 2.0]]

    [random]                           # Monte Carlo: samples drawn with a seed
    samples = 16
    seed = 0
    "plant.mass_scale" = { uniform = [0.8, 1.2] }

The cases are the product of the three parts (a missing part counts once). Any key of a gains
file can vary, the ``[plant]`` keys that the controller does not see among them
(``plant.payload.mass`` [kg], ``plant.mass_scale``, ``plant.friction.viscous``, ...; see
docs/gains.md). Measurement noise is the gains file's ``simulation.noise_q`` (sampled mode).

Cases run as Dask tasks, on a local cluster of one process per core by default or on an
existing Dask scheduler: the same code path. Each finished case is appended to ``cases.jsonl``
as it completes, so a rerun of the same sweep runs only what is missing. A case that fails or
diverges is recorded with its error.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, ConfigErrors, InputError, SweepInterrupted
from ..io.config import read_toml, read_toml_bytes, validate_scenario

_TOP = {"base", "name", "duration", "window", "learning_gain", "tolerance", "grid", "zip", "random"}
_DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice")
_INDEXED = re.compile(r"(\w+)\[(\d+)(:)?(\d+)?\]")


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass
class Case:
    """One run of a sweep: its parameters (dotted keys) and a stable id from them."""

    params: dict[str, Any]
    id: str = ""

    def __post_init__(self) -> None:
        if not self.id:
            text = json.dumps(self.params, sort_keys=True)
            self.id = hashlib.sha1(text.encode()).hexdigest()[:12]


@dataclass
class Sweep:
    """A validated sweep file."""

    path: Path
    base: Path
    name: str
    duration: float | None
    window: tuple[float, float] | None
    learning_gain: bool
    cases: list[Case] = field(default_factory=list)
    swept: list[str] = field(default_factory=list)
    base_raw: dict = field(default_factory=dict)
    """the base gains file's table, as read once (every case is built from it)."""
    base_bytes: bytes = b""
    """the base gains file as read."""
    tolerance: float = 2e-2
    """[rad] or [m]: robustness.json's tracking tolerance on max |z1|."""

    def inputs(self) -> list[dict]:
        """Every file the sweep's runs read (the base gains file, its URDF and meshes, a
        trajectory or network file), each with its SHA-256, from a build of the first case."""
        from ..io.inputs import record

        found = [record("gains", self.base, self.base_bytes).as_dict()]
        try:
            setup = build_case(self.base, self.cases[0].params if self.cases else {}, self.duration, self.base_raw)
        except Exception:  # noqa: BLE001 - a case that cannot be built is recorded as it runs
            return found
        return found + [r.as_dict() for r in setup.inputs]

    def fingerprint(self, inputs: list[dict] | None = None) -> str:
        """What makes two sweeps the same: the base file's path, the hash of every input
        (``inputs``, default :meth:`inputs`: editing the base's URDF makes another sweep), the
        settings and the cases."""
        hashes = [(r["role"], r["path"], r["sha256"]) for r in (self.inputs() if inputs is None else inputs)]
        text = json.dumps(
            [str(self.base), hashes, self.duration, self.window, self.learning_gain, [c.id for c in self.cases]]
        )
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file; every case is validated against the gains-file schema
    before anything runs. Errors name the sweep file, the key and the value."""
    path = Path(path)
    raw = read_toml(path, "a TOML sweep file")
    if not isinstance(raw.get("grid", {}), dict) or not isinstance(raw.get("zip", {}), dict):
        key = "grid" if not isinstance(raw.get("grid", {}), dict) else "zip"
        raise ConfigError(path, key, "must be a table of dotted keys", raw[key])
    for key in raw:
        if key not in _TOP:
            raise ConfigError(path, key, f"unknown key; known: {', '.join(sorted(_TOP))}", raw[key])
    if "base" not in raw:
        raise ConfigError(path, "base", "is required: the gains file to vary, relative to this file")
    if not isinstance(raw["base"], str):
        raise ConfigError(path, "base", "must be a path (a string), relative to this file", raw["base"])
    base = (path.parent / raw["base"]).resolve()
    base_raw, base_bytes = read_toml_bytes(base, "a TOML gains file")
    duration = raw.get("duration")
    if duration is not None and not (_num(duration) and 0 < duration <= 1e5):
        raise ConfigError(path, "duration", "must be in (0, 1e5] s", duration)
    window = raw.get("window")
    if window is not None:
        if not (
            isinstance(window, list)
            and len(window) == 2
            and all(_num(w) for w in window)
            and 0 <= window[0] < window[1]
        ):
            raise ConfigError(path, "window", "must be [T0, T1] with 0 <= T0 < T1 [s]", window)
        window = (float(window[0]), float(window[1]))
    lg = raw.get("learning_gain", False)
    if not isinstance(lg, bool):
        raise ConfigError(path, "learning_gain", "must be true or false", lg)
    _check_count(path, raw)
    parts = [_grid(path, raw.get("grid", {})), _zip(path, raw.get("zip", {})), _random(path, raw.get("random"))]
    cases, swept = [], []
    for part in parts:
        for k in part[0].keys() if part else []:
            if k not in swept:
                swept.append(k)
    for combo in itertools.product(*parts):
        params: dict[str, Any] = {}
        for p in combo:
            params.update(p)
        cases.append(Case(params))
    name = raw.get("name", path.stem)
    from ..io.outdir import check_name

    why = check_name(name)
    if why is not None:
        raise ConfigError(path, "name", why, name)
    if duration is not None and "simulation.duration" in swept:
        raise ConfigError(
            path,
            "duration",
            "is set, and the cases vary simulation.duration: every case would run for this duration; give one of them",
            duration,
        )
    tol = raw.get("tolerance", 2e-2)
    if not (_num(tol) and tol > 0):
        raise ConfigError(path, "tolerance", "must be a number > 0 [rad] or [m]", tol)
    sweep = Sweep(path, base, name, duration, window, lg, cases, swept, tolerance=float(tol))
    sweep.base_raw, sweep.base_bytes = base_raw, base_bytes
    for case in cases:
        _validate_case(sweep, base_raw, case)
        if window is not None:
            raw_case = _apply(base_raw, case.params)
            sim = raw_case.get("simulation", {})
            length = duration if duration is not None else (sim.get("duration") if isinstance(sim, dict) else None)
            if length is not None and _num(length) and window[1] > length:
                raise ConfigError(
                    path,
                    "window",
                    f"ends after the run: T1 = {window[1]:g} s > duration = {length:g} s"
                    + (f" (in the case {case.params})" if case.params else ""),
                    list(window),
                )
    if len({c.id for c in cases}) != len(cases):
        raise ConfigError(path, None, "two cases have the same parameters")
    return sweep


#: The most cases a sweep may have (counted before any is made).
MAX_CASES = 100_000


def _check_count(path: Path, raw: dict) -> None:
    """The number of cases, from the lengths of the lists alone, within :data:`MAX_CASES`."""
    count, parts = 1, []
    grid = raw.get("grid", {})
    if isinstance(grid, dict):
        for k, v in grid.items():
            if isinstance(v, list) and v:
                count *= len(v)
                parts.append(f"grid.{k}: {len(v)}")
    zipped = raw.get("zip", {})
    if isinstance(zipped, dict) and zipped:
        lengths = [len(v) for v in zipped.values() if isinstance(v, list) and v]
        if lengths:
            count *= max(lengths)
            parts.append(f"zip: {max(lengths)}")
    rnd = raw.get("random")
    if isinstance(rnd, dict) and isinstance(rnd.get("samples"), int) and rnd["samples"] > 0:
        count *= rnd["samples"]
        parts.append(f"random.samples: {rnd['samples']}")
    if count > MAX_CASES:
        raise ConfigError(
            path,
            "grid" if grid else ("zip" if zipped else "random.samples"),
            f"makes {count:.4g} cases ({' x '.join(parts)}); a sweep runs at most {MAX_CASES}",
        )


def _section(path: Path, name: str, table) -> dict:
    if not isinstance(table, dict):
        raise ConfigError(path, name, "must be a table of dotted keys", table)
    return table


def _grid(path: Path, table) -> list[dict]:
    table = _section(path, "grid", table)
    for k, v in table.items():
        if not isinstance(v, list) or not v:
            raise ConfigError(path, f"grid.{k}", "must be a non-empty list of values", v)
    keys = list(table)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(table[k] for k in keys))] if keys else [{}]


def _zip(path: Path, table) -> list[dict]:
    table = _section(path, "zip", table)
    lengths = {k: len(v) if isinstance(v, list) else -1 for k, v in table.items()}
    for k, v in table.items():
        if not isinstance(v, list) or not v:
            raise ConfigError(path, f"zip.{k}", "must be a non-empty list of values", v)
    if len(set(lengths.values())) > 1:
        raise ConfigError(path, "zip", f"lists must have one length, got {lengths}")
    keys = list(table)
    return [dict(zip(keys, combo)) for combo in zip(*(table[k] for k in keys))] if keys else [{}]


def _random(path: Path, table) -> list[dict]:
    if table is None:
        return [{}]
    table = dict(_section(path, "random", table))
    samples, seed = table.pop("samples", None), table.pop("seed", 0)
    if not (isinstance(samples, int) and not isinstance(samples, bool) and 0 < samples <= 100000):
        raise ConfigError(path, "random.samples", "is required: a whole number in 1 .. 100000", samples)
    if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
        raise ConfigError(path, "random.seed", "must be a whole number >= 0", seed)
    rng = np.random.default_rng(seed)
    draws = {}
    for k, spec in table.items():
        if not (isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in _DISTRIBUTIONS):
            raise ConfigError(
                path, f"random.{k}", f"must be one of {{ {' | '.join(d + ' = [...]' for d in _DISTRIBUTIONS)} }}", spec
            )
        kind, args = next(iter(spec.items()))
        if kind == "choice":
            if not isinstance(args, list) or not args:
                raise ConfigError(path, f"random.{k}.choice", "must be a non-empty list", args)
            draws[k] = [args[i] for i in rng.integers(0, len(args), samples)]
            continue
        if not (isinstance(args, list) and len(args) == 2 and all(_num(a) for a in args)):
            raise ConfigError(path, f"random.{k}.{kind}", "must be [a, b] (two numbers)", args)
        a, b = float(args[0]), float(args[1])
        if kind == "uniform" and a < b:
            draws[k] = rng.uniform(a, b, samples).tolist()
        elif kind == "loguniform" and 0 < a < b:
            draws[k] = np.exp(rng.uniform(math.log(a), math.log(b), samples)).tolist()
        elif kind == "normal" and b >= 0:
            draws[k] = rng.normal(a, b, samples).tolist()
        else:
            raise ConfigError(
                path,
                f"random.{k}.{kind}",
                {"uniform": "needs a < b", "loguniform": "needs 0 < a < b", "normal": "needs [mean, sd] with sd >= 0"}[
                    kind
                ],
                args,
            )
    keys = list(draws)
    return [{k: draws[k][i] for k in keys} for i in range(samples)] if keys else [{}]


def _apply(base_raw: dict, params: dict) -> dict:
    """The gains-file table with the case's keys set."""
    raw = copy.deepcopy(base_raw)
    for key, value in params.items():
        *sections, leaf = key.split(".")
        node = raw
        for s in sections:
            node = node.setdefault(s, {})
            if not isinstance(node, dict):
                raise KeyError(key)
        m = _INDEXED.fullmatch(leaf)
        if m:  # "K1[2]" or "K1[0:3]": those entries of a per-joint vector
            leaf, lo, colon, hi = m.group(1), int(m.group(2)), m.group(3), m.group(4)
            old = node.get(leaf)
            if not isinstance(old, list):
                raise KeyError(key)
            idx = range(lo, int(hi) if hi else len(old)) if colon else range(lo, lo + 1)
            if not idx or idx[-1] >= len(old):
                raise KeyError(key)
            new = list(old)
            for i in idx:
                new[i] = value
            node[leaf] = new
            continue
        old = node.get(leaf)
        # a scalar for a per-joint vector goes to every joint
        node[leaf] = [value] * len(old) if isinstance(old, list) and _num(value) else value
    return raw


def _validate_case(sweep: Sweep, base_raw: dict, case: Case) -> None:
    try:
        raw = _apply(base_raw, case.params)
    except KeyError as exc:
        raise ConfigError(
            sweep.path, str(exc.args[0]), "is not a key of the base gains file, or its index is out of range"
        ) from None
    if sweep.duration is not None:
        raw.setdefault("simulation", {})["duration"] = sweep.duration
    try:
        validate_scenario(raw, sweep.base)
    except (ConfigError, ConfigErrors) as exc:
        # each error names the sweep file and the swept key it comes from (once per key)
        found: dict[str | None, ConfigError] = {}
        for e in exc.errors if isinstance(exc, ConfigErrors) else [exc]:
            swept = next((k for k in case.params if e.key and (e.key == k or e.key.startswith(k + "["))), None)
            err_key = swept or e.key
            value = case.params[swept] if swept else e.value
            args = (sweep.path, err_key, f"{e.reason} (in the case {case.params})")
            found.setdefault(
                err_key, ConfigError(*args, value) if value is not ConfigError._MISSING else ConfigError(*args)
            )
        errors = list(found.values())
        raise (errors[0] if len(errors) == 1 else ConfigErrors(errors)) from None


def build_case(base: str | Path, params: dict, duration: float | None = None, base_raw: dict | None = None):
    """The :class:`~armbound.io.build.Setup` of one case: the base gains file with the case's keys
    (the ``plant.*`` keys change the simulated robot behind the controllers' back). ``base_raw``:
    the base file's table as the sweep read it (else the file is read now)."""
    from ..io.build import build

    base = Path(base)
    raw = _apply(read_toml(base) if base_raw is None else base_raw, params)
    if duration is not None:
        raw.setdefault("simulation", {})["duration"] = duration
    return build(validate_scenario(raw, base), base, meshes_required=False)  # a sweep draws no robot


def run_case(
    base: str,
    params: dict,
    duration: float | None = None,
    window=None,
    learning_gain: bool = False,
    base_raw: dict | None = None,
) -> dict:
    """Run one case and return its row: parameters, status, error and metrics. Never raises for
    a failing case: the error is in the row (a Dask task that returns). ``base_raw``: the base
    file's table as the sweep read it."""
    from ..io.results import compute_metrics
    from ..sim.simulation import simulate
    from .compare import learning_gain as gain
    from .compare import variant

    start = time.perf_counter()
    row: dict[str, Any] = {"id": Case(params).id, "params": params}
    try:
        setup = build_case(base, params, duration, base_raw)
        result = simulate(setup)
        metrics = compute_metrics(setup, result, window=window)
        row["status"] = "ok" if result.complete else "incomplete"
        row["error"] = result.message
        row["joints"] = [
            {
                k: j[k]
                for k in (
                    "name",
                    "rms_z1",
                    "max_abs_z1",
                    "peak_abs_torque",
                    "bound_lower",
                    "bound_upper",
                    "effort_limit",
                )
            }
            for j in metrics["joints"]
        ]
        row["simulated_until_s"] = metrics["simulated_until_s"]
        row["within_bounds"] = metrics["within_bounds"]
        row["runs"] = {"nn": {"complete": result.complete, "message": result.message}}
        if learning_gain:
            off = variant(setup, "off")
            assert off is not None  # the "off" variant applies to every setup
            off_result = simulate(off)
            off_metrics = compute_metrics(off, off_result, window=window)
            row["runs"]["off"] = {"complete": off_result.complete, "message": off_result.message}
            row["learning_gain"] = gain(
                [j["rms_z1"] for j in off_metrics["joints"]], [j["rms_z1"] for j in metrics["joints"]]
            )
            if not off_result.complete and row["status"] == "ok":
                # the learning gain needs both runs: say which one stopped, and why
                row["status"] = "incomplete"
                row["error"] = f"the learning-off run: {off_result.message}"
    except Exception as exc:  # noqa: BLE001 - a failing case is recorded, not raised
        row["status"] = "error"
        row["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
    row["wall_s"] = time.perf_counter() - start
    return row


# -- the study ----------------------------------------------------------------------------------


#: The largest cases.jsonl armbound reads [bytes].
MAX_LOG_BYTES = 1 << 30


def read_log(folder: Path) -> dict[str, dict]:
    """The rows recorded in ``folder/cases.jsonl`` by id. A line that is not a case's row (cut
    short by a kill, or damaged) is skipped: that case runs again."""
    from ..io.inputs import read_input, why

    rows: dict[str, dict] = {}
    log = folder / "cases.jsonl"
    if not log.exists():
        return rows
    try:
        data = read_input(log, "log", MAX_LOG_BYTES)
    except OSError as exc:
        raise InputError(f"{log}: {why(exc)}; give another folder, or --overwrite to start afresh") from None
    for line in data.decode("utf-8", errors="replace").splitlines():
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            continue  # a line cut short by a kill
        if (
            isinstance(row, dict)
            and isinstance(row.get("id"), str)
            and isinstance(row.get("params"), dict)
            and row.get("status") in ("ok", "incomplete", "error")
            and (row.get("joints") is None or _joints_ok(row["joints"]))
        ):
            rows[row["id"]] = row
    return rows


def _joints_ok(joints) -> bool:
    keys = ("rms_z1", "max_abs_z1", "peak_abs_torque", "bound_lower", "bound_upper", "effort_limit")
    return isinstance(joints, list) and all(
        isinstance(j, dict)
        and isinstance(j.get("name"), str)
        and all(j.get(k) is None or _num(j.get(k)) for k in keys)
        and all(_num(j.get(k)) for k in ("peak_abs_torque", "bound_lower", "bound_upper", "effort_limit"))
        for j in joints
    )


def repair_log(folder: Path) -> None:
    """Cut a torn last line of ``folder/cases.jsonl`` (a kill in the middle of an append), so
    that the next append starts a line of its own instead of being glued to it."""
    log = folder / "cases.jsonl"
    try:
        with open(log, "rb+") as f:
            size = f.seek(0, os.SEEK_END)
            if size == 0:
                return
            f.seek(size - 1)
            if f.read(1) == b"\n":
                return
            block = min(size, 1 << 20)
            f.seek(size - block)
            tail = f.read(block)
            cut = tail.rfind(b"\n")
            f.truncate(size - block + cut + 1 if cut >= 0 else (0 if block == size else size))
    except FileNotFoundError:
        return


def _append(folder: Path, row: dict) -> None:
    """Append one row to cases.jsonl in one write (O_APPEND: the line is whole or absent, and
    never interleaved with another) and push it to disk before going on."""
    line = (json.dumps(row, default=float) + "\n").encode()
    fd = os.open(folder / "cases.jsonl", os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        done = os.write(fd, line)
        while done < len(line):  # a short write (a full disk raises instead)
            done += os.write(fd, line[done:])
        os.fsync(fd)
    finally:
        os.close(fd)


#: Seconds to connect to a Dask scheduler and finish its handshake (``--scheduler-timeout``).
SCHEDULER_TIMEOUT = 30.0
_SCHEMES = ("tcp", "tls", "ws", "wss", "inproc")


def parse_scheduler(address: str) -> str:
    """``address`` if it reads as a Dask scheduler address (``tcp://HOST:PORT``; also tls, ws,
    wss), else :class:`InputError` naming it. Nothing is contacted."""
    from urllib.parse import urlsplit

    text = address.strip()
    try:
        u = urlsplit(text)
        port = u.port
    except ValueError:
        port, u = None, None
    if (
        u is None
        or u.scheme not in _SCHEMES
        or not u.hostname
        or port is None
        or not (0 < port < 65536)
        or u.path not in ("", "/")
        or u.query
        or u.fragment
    ):
        raise InputError(
            f"--scheduler {address!r}: not a scheduler address; give tcp://HOST:PORT (or tls://, ws://, wss://)"
        )
    return text


def _connect(scheduler: str, timeout: float):
    """A Client on ``scheduler``, connected and past its handshake within ``timeout`` seconds
    (the whole attempt is bounded: a listener that is not Dask cannot hold it longer)."""
    import threading

    from dask.distributed import Client

    box: dict = {}

    def attempt():
        try:
            box["client"] = Client(scheduler, timeout=f"{timeout}s")
        except BaseException as exc:  # noqa: BLE001 - reported as one line below
            box["error"] = exc

    th = threading.Thread(target=attempt, daemon=True)
    th.start()
    th.join(timeout + 5.0)
    if th.is_alive():
        raise InputError(
            f"--scheduler {scheduler}: no Dask scheduler answered within {timeout:g} s (--scheduler-timeout)"
        )
    if "error" in box:
        exc = box["error"]
        why = " ".join(str(exc).split()) or exc.__class__.__name__
        raise InputError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there: {why[:300]}")
    return box["client"]


def _client(scheduler: str | None, workers: int | None, timeout: float = SCHEDULER_TIMEOUT):
    """A Dask client: on ``scheduler`` (an address), else on a local cluster of ``workers``
    single-threaded processes (default: one per core) on 127.0.0.1."""
    import logging

    from dask.distributed import Client, LocalCluster

    if scheduler:
        return _connect(parse_scheduler(scheduler), timeout)
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        silence_logs=logging.ERROR,
    )
    return Client(cluster)


def run_sweep(
    sweep: Sweep,
    folder: Path,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    figures: str | bool = True,
    on_row: Callable[[dict], None] | None = None,
    scheduler_timeout: float = SCHEDULER_TIMEOUT,
) -> list[dict]:
    """Run the missing cases of ``sweep`` into ``folder`` and write the table (``figures``: False,
    or the summary figures' file format; True: png); returns the rows
    in the order of the cases."""
    from dask.distributed import as_completed
    from tqdm import tqdm

    tqdm.monitor_interval = 0  # no monitor thread: a run's figures may fork (viz/plots.py)

    from ..io import outdir
    from ..io.inputs import read_input, why

    folder.mkdir(parents=True, exist_ok=True)
    stamp = folder / "sweep.json"
    inputs = sweep.inputs()
    fp = sweep.fingerprint(inputs)
    if stamp.exists():
        try:
            old = json.loads(read_input(stamp, "metrics").decode("utf-8"))
        except OSError as exc:
            raise InputError(f"{stamp}: {why(exc)}; give another folder, or --overwrite to start afresh") from None
        except (UnicodeDecodeError, ValueError, RecursionError):
            old = None
        if not isinstance(old, dict) or not isinstance(old.get("fingerprint"), str):
            raise InputError(
                f"{stamp}: damaged (not a sweep's record); give another folder, or --overwrite to start afresh"
            )
        if old.get("fingerprint") != fp:
            raise InputError(
                f"-o {folder}: holds another sweep ({str(old.get('sweep_file'))[:200]}), or its base file, URDF "
                "or another input has changed since; give another folder, or --overwrite to start this one afresh"
            )
    else:
        _write(
            stamp,
            json.dumps(
                {
                    "sweep_file": str(sweep.path),
                    "base": str(sweep.base),
                    "fingerprint": fp,
                    "cases": len(sweep.cases),
                    "inputs": inputs,
                },
                indent=2,
            )
            + "\n",
        )
        outdir.own(folder, ["sweep.json"], "sweep")
    done = read_log(folder)
    repair_log(folder)
    outdir.own(folder, ["cases.jsonl"], "sweep")
    pending = [c for c in sweep.cases if c.id not in done]
    interrupted: BaseException | None = None
    unlogged: OSError | None = None
    print(
        f"{sweep.name}: {len(sweep.cases)} cases, {len(sweep.cases) - len(pending)} already done, "
        f"{len(pending)} to run",
        flush=True,
    )
    if pending:
        with _client(scheduler, workers, scheduler_timeout) as client:
            where = scheduler or f"a local Dask cluster of {len(client.scheduler_info()['workers'])} processes"
            print(f"running on {where}", flush=True)
            futures = {
                client.submit(
                    run_case,
                    str(sweep.base),
                    c.params,
                    sweep.duration,
                    sweep.window,
                    sweep.learning_gain,
                    sweep.base_raw or None,
                    key=f"armbound-case-{c.id}",
                    pure=False,
                ): c
                for c in pending
            }
            bar = tqdm(total=len(pending), unit="case", desc=sweep.name, disable=not progress)
            try:
                for fut in as_completed(futures):
                    case = futures[fut]
                    try:
                        row = fut.result()
                    except Exception as exc:  # noqa: BLE001 - a worker that died
                        row = {
                            "id": case.id,
                            "params": case.params,
                            "status": "error",
                            "error": f"{type(exc).__name__}: {exc}",
                            "wall_s": None,
                        }
                    try:
                        _append(folder, row)
                    except OSError as exc:  # the table below goes to a fallback folder
                        unlogged = unlogged or exc
                    done[row["id"]] = row
                    if on_row is not None:
                        on_row(row)
                    bar.update(1)
            except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM or SIGHUP: keep the finished cases
                interrupted = exc
            finally:
                bar.close()
    rows = [done[c.id] for c in sweep.cases if c.id in done]
    try:
        if unlogged is not None:
            raise unlogged
        write_table(sweep, rows, folder, bool(figures), figure_format=figures if isinstance(figures, str) else "png")
    except OSError as exc:
        from ..io import outdir

        spare = outdir.fallback_folder(f"{sweep.name}-sweep")
        for row in rows:
            _append(spare, row)
        write_table(sweep, rows, spare, bool(figures), figure_format=figures if isinstance(figures, str) else "png")
        print(
            f"armbound: {folder}: cannot write the sweep ({exc.strerror or exc.__class__.__name__}); "
            f"saved its {len(rows)} finished cases in {spare}",
            file=sys.stderr,
        )
        folder = spare
    if interrupted is not None:
        raise SweepInterrupted(folder, len(rows), len(sweep.cases)) from interrupted
    return rows


def _write(path: Path, text: str | bytes) -> None:
    from ..io.results import _atomic_write

    _atomic_write(path, text.encode() if isinstance(text, str) else text)


def _cell(v) -> Any:
    return json.dumps(v) if isinstance(v, (list, dict)) else v


def table_rows(sweep: Sweep, rows: list[dict]) -> tuple[list[str], list[list]]:
    """Header and rows of sweep.csv: the case, its parameters, its status, its metrics."""
    names = next((r["joints"] for r in rows if r.get("joints")), None)
    names = [j["name"] for j in names] if names else []
    header = ["id", *sweep.swept, "status", "error", "wall_s", "worst_rms_z1"]
    for nm in names:
        header += [f"rms_z1_{nm}", f"max_abs_z1_{nm}", f"peak_over_bound_{nm}", f"peak_over_effort_{nm}"]
    if sweep.learning_gain:
        header.append("learning_gain")
    out = []
    for r in rows:
        joints = r.get("joints") or []
        rms = [j["rms_z1"] for j in joints if j["rms_z1"] is not None]
        line = [
            r["id"],
            *[_cell(r["params"].get(k)) for k in sweep.swept],
            r["status"],
            r.get("error", ""),
            r.get("wall_s"),
            max(rms) if rms else None,
        ]
        for nm in names:
            j = next((x for x in joints if x["name"] == nm), None)
            if j is None:
                line += [None] * 4
                continue
            bound = max(abs(j["bound_lower"]), abs(j["bound_upper"]))
            line += [
                j["rms_z1"],
                j["max_abs_z1"],
                j["peak_abs_torque"] / bound if bound else None,
                j["peak_abs_torque"] / j["effort_limit"] if j["effort_limit"] else None,
            ]
        if sweep.learning_gain:
            line.append(r.get("learning_gain"))
        out.append(line)
    return header, out


def write_table(sweep: Sweep, rows: list[dict], folder: Path, figures: bool = True, figure_format: str = "png") -> None:
    """sweep.csv (and sweep.parquet when pyarrow is installed) and the summary figures,
    ``sweep.<figure_format>`` and ``sweep_heatmap.<figure_format>`` (png, svg or pdf)."""
    import csv
    import io

    from ..viz.plots import check_format

    check_format(figure_format)
    header, table = table_rows(sweep, rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows([["" if v is None else (f"{v:.10g}" if isinstance(v, float) else v) for v in line] for line in table])
    from ..io import outdir

    _write(folder / "sweep.csv", buf.getvalue())
    outdir.own(folder, ["sweep.csv"], "sweep")
    from .robustness import summary

    _write(folder / "robustness.json", json.dumps(summary(rows, sweep.tolerance), indent=2) + "\n")
    outdir.own(folder, ["robustness.json"], "sweep")
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        cols = {h: [line[i] for line in table] for i, h in enumerate(header)}
        sink = pa.BufferOutputStream()
        pq.write_table(pa.table(cols), sink)
        _write(folder / "sweep.parquet", sink.getvalue().to_pybytes())
        outdir.own(folder, ["sweep.parquet"], "sweep")
    if figures and rows:
        from ..viz.plots import close, encode, sweep_figures

        units = None  # the joints' units label the error and per-joint gains; a swept robot has none
        if not any(k.startswith("robot.") for k in sweep.swept):
            try:
                units = build_case(sweep.base, {}, sweep.duration, sweep.base_raw or None).plant.joint_units
            except Exception:  # noqa: BLE001 - the labels then say "rad or m"
                units = None
        figs = sweep_figures(sweep.swept, header, table, units)
        try:
            for stem, fig in figs.items():
                _write(folder / f"{stem}.{figure_format}", encode(fig, figure_format))
                outdir.own(folder, [f"{stem}.{figure_format}"], "sweep")
        finally:
            for fig in figs.values():
                close(fig)
