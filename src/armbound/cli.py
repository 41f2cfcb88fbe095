"""Command line: ``armbound run [FILE ...]``, ``compare FILE``, ``view FOLDER``, ``sweep FILE``,
``robots``, ``inspect ROBOT|URDF`` and ``init ROBOT|URDF``.

Errors the user can fix (a wrong gains file or URDF) print one line on stderr and exit with
status 2; an interrupted run saves what it computed and exits with 130; a run that stopped early
(diverged, integrator failure) saves what it computed and exits with 1.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from .errors import ArmboundError, InputError, RunError, Terminated

EXIT_OK, EXIT_INCOMPLETE, EXIT_USAGE, EXIT_INTERRUPT = 0, 1, 2, 130


def get_argument_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="armbound",
        description="Tracking control of robot manipulators under torque bounds known in advance.",
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser(
        "robots",
        help="list the example-robot-data robots armbound can drive",
        description="List the robots of example-robot-data: the joints armbound drives, the "
        "joints a gains file must lock (grippers, wheels, heads), and why the others cannot be driven.",
    )
    insp = sub.add_parser(
        "inspect",
        help="show a robot's joints, limits, masses and default bounds",
        description="Show each joint of a robot (an example-robot-data name or a URDF "
        "file): its type, position, velocity and effort limits, the mass of the link it "
        "moves, and the gains and torque bounds of the gains file `armbound init` writes.",
    )
    insp.add_argument("target", metavar="ROBOT|URDF", help="an example-robot-data name or a URDF file")
    insp.add_argument(
        "--frames",
        action="store_true",
        help="list every frame with its position [m] and roll-pitch-yaw [rad] at a pose, and the end effector",
    )
    insp.add_argument(
        "--q",
        type=float,
        nargs="+",
        metavar="Q",
        help="with --frames: the pose, one value per joint [rad] or [m] (default: the start of init's reference)",
    )
    init = sub.add_parser(
        "init",
        help="write a gains file that runs as is on a robot",
        description="Write a commented gains file for a robot (an example-robot-data name "
        "or a URDF file): grippers locked, a sinusoidal reference inside the joint limits "
        "about the pose gravity loads least, bounds from the URDF's efforts, K and K1 from "
        "the gain rule. It is checked as `armbound run` would check it before it is written.",
    )
    init.add_argument("target", metavar="ROBOT|URDF", help="an example-robot-data name or a URDF file")
    init.add_argument(
        "-o",
        "--out",
        type=Path,
        metavar="FILE",
        help="the gains file (default ./ROBOT.toml); an existing file is never replaced",
    )
    init.add_argument(
        "--controller",
        default="state_feedback",
        choices=["state_feedback", "output_feedback", "model_based", "computed_torque", "pd_gravity"],
        help="the controller (default state_feedback; output_feedback with --velocity observer); computed_torque "
        "and pd_gravity are the baselines with the nominal model, clamped into the same bounds",
    )
    init.add_argument(
        "--mode",
        default="continuous",
        choices=["continuous", "sampled"],
        help="sampled: a real loop at --control-rate, with encoder noise and quantisation written in, and gains "
        "that satisfy the rate rule (docs/method.md)",
    )
    init.add_argument("--control-rate", type=float, default=1000.0, metavar="HZ", help="sampled: the rate [Hz]")
    init.add_argument(
        "--velocity",
        choices=["difference", "observer"],
        help="sampled: the velocity from filtered differences (default) or the observer (output feedback)",
    )
    init.add_argument("--delay", type=int, default=0, metavar="N", help="sampled: measurement delay [samples]")
    init.add_argument(
        "--cartesian",
        action="store_true",
        help="a closed Cartesian path of the end effector (four straight sides, position only) instead of the sinusoid",
    )
    run = sub.add_parser(
        "run",
        help="simulate one or more gains files",
        description="Simulate gains files and write a run folder for each (time series, "
        "metrics.json, figures). Without FILE, runs the paper's Section IV-B "
        "(state-feedback adaptive NN control of the RRP arm). Several files run in parallel, "
        "one process each, on all cores.",
    )
    run.add_argument("files", nargs="*", metavar="FILE", help="gains files (TOML)")
    run.add_argument(
        "-o",
        "--out",
        type=Path,
        metavar="DIR",
        help="run folder (with several files: a parent folder, one sub-folder each); default runs/<name>-<date>-<time>",
    )
    run.add_argument("--duration", type=float, metavar="S", help="simulated time [s], overriding simulation.duration")
    run.add_argument(
        "--overwrite", action="store_true", help="empty and reuse a run folder armbound created (never a foreign one)"
    )
    run.add_argument("--no-figures", action="store_true", help="skip the figures")
    _format_option(run, style=True)
    _strict_option(run)
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--no-motion", action="store_true", help="skip motion.html, the offline 3-D replay of the run")
    run.add_argument(
        "--view",
        action="store_true",
        help="right after the run, replay it in the browser as `armbound view` does "
        "(the simulation is faster than real time, so the replay follows the finished run); "
        "one FILE only",
    )
    run.add_argument(
        "--live",
        action="store_true",
        help="watch the run in the browser while it integrates (meshcat): prints the URL to open; the run "
        "does not wait for a page, and after it the final pose stays served until Ctrl-C; one FILE only",
    )
    run.add_argument(
        "--live-speed",
        type=float,
        metavar="X",
        help="with --live: while a page is open, hold the run to X times real time (default 1: real time; "
        "inf: as fast as it goes); with no page open it always runs as fast as it goes",
    )
    _viewer_options(run)
    cmp = sub.add_parser(
        "compare",
        help="what the learning buys: NN, adaptation off, a no-capacity twin, frozen weights, model-based, "
        "computed torque, PD plus gravity",
        description="Run a gains file six ways, in parallel: the NN controller as configured "
        "(nn); the same with adaptation off (off: gamma = 0, theta = 0, the bounded PD-like part "
        "alone); the same with a one-node network, phi = 1, with the network's mean adaptation "
        "rate and leak (twin: pure feedback on z2, no capacity to learn); and the model-based "
        "controller (23) with the same K, K1 and budgets, computed torque and PD plus gravity "
        "compensation clamped into the same bounds (these three with the URDF's model, whatever "
        "[plant] makes the simulated robot). Then continue from the NN run's final "
        "state for as long as the window, with its final weights frozen (frozen) and with none "
        "(zero). Prints and writes compare.csv, compare.json, compare.png and learned.png: "
        "per-joint RMS and max |z1|, learning_gain = RMS(off) / RMS(nn), twin_gain = "
        "RMS(twin) / RMS(nn), frozen_gain = RMS(zero) / RMS(frozen) (geometric means over the "
        "joints), approximation_error per joint (the learned term against Pinocchio's "
        "f_d = M q_d'' + C q_d' + G along the reference) and the model gap "
        "RMS(nn) / RMS(model-based), and RMS(nn) over each baseline's.",
    )
    cmp.add_argument("file", type=Path, metavar="FILE", help="gains file (TOML)")
    cmp.add_argument(
        "-o",
        "--out",
        type=Path,
        metavar="DIR",
        help="folder (default runs/<name>-compare-<date>-<time>); one sub-folder per variant",
    )
    cmp.add_argument("--duration", type=float, metavar="S", help="simulated time [s]")
    cmp.add_argument(
        "--window",
        type=float,
        nargs=2,
        metavar=("T0", "T1"),
        help="evaluation window [s] of the run (default: its last 20 s, or its second "
        "half when shorter); the continuations last as long as the window",
    )
    cmp.add_argument(
        "--overwrite", action="store_true", help="empty and reuse a folder armbound created (never a foreign one)"
    )
    cmp.add_argument(
        "--no-figures",
        action="store_true",
        help="skip the figures and motion.html (written for the first variant only)",
    )
    _format_option(cmp, style=True)
    _strict_option(cmp)
    view = sub.add_parser(
        "view",
        help="replay a run folder in the browser (meshcat)",
        description="Serve a 3-D replay of a finished run with meshcat: the robot's visual meshes, "
        "a translucent ghost at the reference q_d, the end effector's reference path, and a marker "
        "per joint coloured by |torque| / bound (green to red). Play, pause and scrub with the "
        "Animations controls. Prints the URL to open and serves until Ctrl-C.",
    )
    view.add_argument("folder", type=Path, metavar="FOLDER", help="a run folder written by `armbound run`")
    _viewer_options(view)
    sw = sub.add_parser(
        "sweep",
        help="run a sweep or Monte Carlo study on all cores or a Dask cluster",
        description="Run every case of a sweep file (a base gains file and the parameters to vary: "
        "a grid, zipped lists or random samples; gains-file keys and plant perturbations) and write "
        "one table (sweep.csv, and sweep.parquet with pyarrow) with each case's parameters, status and "
        "metrics, plus summary figures. Each case is recorded as it finishes (cases.jsonl), so running "
        "the same sweep again runs only the missing cases. Runs on a local Dask cluster of one process "
        "per core, or on the Dask scheduler given by --scheduler or $ARMBOUND_SCHEDULER.",
    )
    sw.add_argument("file", type=Path, metavar="FILE", help="sweep file (TOML)")
    sw.add_argument("-o", "--out", type=Path, metavar="DIR", help="folder (default runs/<name>-sweep)")
    sw.add_argument(
        "--scheduler-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="seconds to connect to the scheduler and finish its handshake (default 30)",
    )
    sw.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="a Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: $ARMBOUND_SCHEDULER, else a local cluster)",
    )
    sw.add_argument("--workers", type=int, metavar="N", help="local cluster size (default: the number of cores)")
    sw.add_argument(
        "--overwrite",
        action="store_true",
        help="discard an earlier sweep in the folder and start afresh (never a foreign folder)",
    )
    sw.add_argument("--no-figures", action="store_true", help="skip the summary figures")
    _format_option(sw)
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


class _VersionAction(argparse.Action):
    """``--version``: print ``armbound VERSION`` and exit; the version is looked up only then
    (importlib.metadata costs every other command, ``--help`` included, tens of ms)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(
            option_strings, dest=dest, default=default, nargs=0, help=help or "show program's version number and exit"
        )

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"armbound {_version()}")  # on stdout, as argparse's own version action
        parser.exit()


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("armbound")
    except PackageNotFoundError:  # running from a source tree that is not installed
        from . import __version__

        return __version__


def _init(args) -> int:
    """`armbound init ROBOT|URDF`."""
    from .io.results import _atomic_write
    from .io.starter import starter_file
    from .sim.rates import check_budgets

    out = args.out if args.out is not None else Path(f"{Path(args.target).stem}.toml")
    if out.exists():
        raise InputError(f"-o {out}: already exists; init never replaces a file (give another name)")
    if not out.parent.is_dir():
        raise InputError(f"-o {out}: no such folder {out.parent}")
    text, setup = starter_file(
        args.target, args.controller, out, args.cartesian, args.mode, args.control_rate, args.velocity, args.delay
    )
    for v in check_budgets(setup):  # where even init's K1 leaves the network no room
        print(f"armbound: warning: {out}: {v.message}", file=sys.stderr)
    try:
        _atomic_write(out, text.encode())
    except OSError as exc:
        raise InputError(f"-o {out}: cannot write it ({exc.strerror or exc.__class__.__name__})") from None
    print(
        f"wrote {out}: {args.controller.replace('_', '-')} control of {args.target}; run it with `armbound run {out}`"
    )
    return EXIT_OK


def _format_option(p: argparse.ArgumentParser, style: bool = False) -> None:
    p.add_argument(
        "--format",
        choices=["png", "svg", "pdf"],
        help="file format of the figures (default png" + ("; pdf with --figure-style paper)" if style else ")"),
    )
    if style:
        p.add_argument(
            "--joints",
            nargs="+",
            metavar="JOINT",
            help="the joints the figures draw, by name or number (1 = the first), in that order (default: all)",
        )
        p.add_argument(
            "--figure-style",
            choices=["screen", "paper"],
            default="screen",
            help="paper: a column (3.5 in) wide, small fonts, no titles inside, PDF unless --format says "
            "otherwise (default screen)",
        )


def _figures(args) -> str | Literal[False]:
    """What the figures option says: ``False`` (none) or the file format."""
    return False if args.no_figures else (args.format or "png")


def _figure_spec(args, setup):
    """``False`` (no figures) or the :class:`armbound.viz.plots.Style` of ``--format``,
    ``--joints`` and ``--figure-style`` for ``setup``'s robot; an unknown joint is an InputError."""
    if args.no_figures:
        return False
    from .viz.plots import Style

    paper = args.figure_style == "paper"
    names = list(setup.plant.joint_names)
    joints = None
    if args.joints:
        joints = []
        for j in args.joints:
            if j in names:
                joints.append(names.index(j))
            elif j.isdigit() and 1 <= int(j) <= len(names):
                joints.append(int(j) - 1)
            else:
                raise InputError(
                    f"--joints: {j!r} is neither a joint of {setup.name} nor a number 1 .. {len(names)} "
                    f"(its joints: {', '.join(names)})"
                )
        joints = tuple(dict.fromkeys(joints))
    return Style(paper=paper, joints=joints, format=args.format or ("pdf" if paper else "png"))


def _strict_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse (exit 2) a gains file that breaks a rate rule: a z2 loop too fast for its "
        "control rate or observer (dt K1 / M_ii > 1, rho K1 / M_ii > lambda1 / 2), or a learning "
        "controller whose feedback cannot hold the arm against gravity (1 + K1 < max |G|), or "
        "whose f_d along the reference leaves the network's budget (mu^-, mu^+), which is otherwise a warning",
    )


def _viewer_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the viewer listens on (default 127.0.0.1: this machine only; "
        "0.0.0.0 serves every network the machine is on)",
    )
    p.add_argument("--port", type=int, metavar="N", help="web port (default: the first free one from 7000)")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="playback speed, 1 = real time (default)")
    p.add_argument("--no-ghost", action="store_true", help="draw no ghost robot at the reference")
    p.add_argument(
        "--fps",
        type=float,
        default=30.0,
        metavar="N",
        help="frames of the replay (and of the live view) per second of simulated time (default 30; fewer "
        "make a smaller motion.html)",
    )


def _fail(message: str) -> int:
    """One line per error (a gains file's errors found in one pass come several at once)."""
    for line in message.splitlines() or [message]:
        print(f"armbound: error: {line}", file=sys.stderr)
    return EXIT_USAGE


#: The signal that stopped this process's run (0: none, or Ctrl-C).
_STOPPED_BY = [0]


def _on_terminate(signum, frame) -> None:
    _STOPPED_BY[0] = signum
    raise Terminated(signum)


def _install_signal_handlers() -> None:
    """SIGTERM and SIGHUP raise :class:`Terminated` in the main thread (no-op elsewhere)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            signal.signal(sig, _on_terminate)


def _interrupt_status() -> int:
    return 128 + _STOPPED_BY[0] if _STOPPED_BY[0] else EXIT_INTERRUPT


#: In a worker process: the stop every worker sees (set by the parent), and whether a simulation
#: is running (a signal then stops it as Ctrl-C does; between runs it only stops the next one).
_WORKER_STOP: list = [None]
_IN_RUN = [False]


def _worker_init(stop) -> None:
    """Initializer of the run and compare workers: a signal interrupts a running simulation, which
    saves its partial run; a worker between tasks does not die of it (that would break the pool
    and lose the other workers' runs), it only skips the tasks still queued."""
    import signal

    _WORKER_STOP[0] = stop

    def on_signal(signum, frame):
        stop.set()
        if _IN_RUN[0]:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            _STOPPED_BY[0] = signum
            raise Terminated(signum)

    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), on_signal)


def _stop_workers(pool, futures, stop) -> None:
    """After Ctrl-C, SIGTERM or SIGHUP in the parent: no queued task starts, and the signal is
    passed on to the workers (Ctrl-C reaches them already: the terminal signals the whole group),
    whose running simulations save their partial runs and return them."""
    import os
    import signal

    stop.set()
    for f in futures:
        f.cancel()
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            os.kill(proc.pid, _STOPPED_BY[0] or signal.SIGINT)
        except (OSError, AttributeError):
            pass


def _pool(workers: int):
    """A process pool whose workers handle signals as :func:`_worker_init` says; returns
    ``(pool, stop)``."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context()
    stop = ctx.Event()
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(stop,)), stop


def main(argv: Sequence[str] | None = None) -> int:
    args = get_argument_parser().parse_args(argv)
    _STOPPED_BY[0] = 0
    _install_signal_handlers()
    try:
        if args.command == "run":
            return _run(args)
        if args.command == "compare":
            return _compare(args)
        if args.command == "view":
            _check_viewer_options(args)
            return _view(args.folder, args)
        if args.command == "sweep":
            return _sweep(args)
        if args.command == "robots":
            from .io.starter import robots_text

            print(robots_text())
            return EXIT_OK
        if args.command == "inspect":
            from .io.starter import frames_text, inspect_text

            if args.q is not None and not args.frames:
                raise InputError("--q: gives the pose of --frames; add --frames")
            print(frames_text(args.target, args.q) if args.frames else inspect_text(args.target))
            return EXIT_OK
        if args.command == "init":
            return _init(args)
    except RunError as exc:  # a run that cannot go on, outside a simulation (which keeps its own)
        print(f"armbound: stopped: {exc}", file=sys.stderr)
        return EXIT_INCOMPLETE
    except ArmboundError as exc:  # InputError and its kinds: bad input
        return _fail(str(exc))
    except KeyboardInterrupt:
        # Runs catch Ctrl-C themselves and save what they computed; this is the rest (loading,
        # writing the compare table): stop without a traceback.
        print("armbound: interrupted", file=sys.stderr)
        return _interrupt_status()
    return EXIT_USAGE  # pragma: no cover


def _run(args: argparse.Namespace) -> int:
    # Imported here so that `armbound --help` stays fast.
    from .io.build import load
    from .io.resources import DEFAULT_SCENARIO, example_path

    _check_duration(args.duration)
    files = [Path(f) for f in args.files] or [example_path(DEFAULT_SCENARIO)]
    if args.view and len(files) > 1:
        raise InputError(f"--view: replays one run, got {len(files)} files")
    if args.view and args.no_motion:
        raise InputError("--view and --no-motion: the replay needs the motion; drop one of them")
    _check_viewer_options(args)
    _check_live_options(args, len(files))
    # validate every file before running any
    setups = [load(f, meshes_required=not args.no_motion or args.live) for f in files]
    from .sim.simulation import check_budget

    for setup in setups:
        check_budget(setup, args.duration)
        for w in setup.plant.warnings:
            print(f"armbound: warning: {w}", file=sys.stderr)
        _check_rates(setup, args.strict)
    live = _start_live(setups[0], args) if args.live else None  # a busy port before any folder is made
    try:
        folders = _folders(args, setups)
        if len(setups) == 1:
            return _run_one(setups[0], folders[0], args, live)
        return _run_parallel(files, setups, folders, args)
    finally:
        if live is not None:
            live.close()


def _check_live_options(args, n_files: int) -> None:
    if not args.live:
        if args.live_speed is not None:
            raise InputError(f"--live-speed = {args.live_speed!r}: paces the live view; add --live")
        return
    if n_files > 1:
        raise InputError(f"--live: shows one run, got {n_files} files")
    if args.view:
        raise InputError("--live and --view: the live view keeps the final pose, the replay follows the run; drop one")
    if args.speed != 1.0:
        raise InputError(f"--speed = {args.speed!r}: the replay's speed (--view); the live view's is --live-speed")
    if args.live_speed is not None and not args.live_speed > 0:
        raise InputError(f"--live-speed = {args.live_speed!r}: must be > 0 (1: real time, inf: as fast as it goes)")


def _start_live(setup, args):
    """The live view of ``setup``'s run (:mod:`armbound.viz.live`), serving; its URL printed."""
    from .viz import live

    plant = setup.plant
    where = setup.source if setup.source is not None else setup.name
    if not plant.urdf_path:
        raise InputError(f"--live: {where}: the robot was not loaded from a URDF, so there is nothing to draw")
    robot = {
        "urdf": str(plant.urdf_path),
        "package_dirs": list(plant.package_dirs),
        "locked_joints": list(plant.locked_joints),
    }
    duration = args.duration if args.duration is not None else setup.simulation.duration
    c = setup.controller
    scene = live.LiveScene(
        robot,
        lambda t: c.reference(t).q,
        duration,
        setup.q0,
        c.torque_lower,
        c.torque_upper,
        ghost=not args.no_ghost,
        fps=args.fps,
        name=setup.name,
    )
    view = live.LiveView(
        scene, args.host, args.port, fps=args.fps, speed=1.0 if args.live_speed is None else args.live_speed
    )
    url = view.start()
    print(f"viewer: open {url} in a browser to watch the run live (the run does not wait for a page)", flush=True)
    return view


def _run_parallel(files, setups, folders, args) -> int:
    """One process per gains file, as many at once as there are cores."""
    import os
    from concurrent.futures import as_completed

    from tqdm import tqdm

    tqdm.monitor_interval = 0  # no monitor thread: a run's figures may fork (viz/plots.py)

    workers = min(len(files), os.cpu_count() or 1)
    print(f"running {len(files)} scenarios on {workers} processes", flush=True)
    results = [None] * len(files)
    failed: dict[int, ArmboundError] = {}
    interrupted = False
    pool, stop = _pool(workers)
    with pool:
        futures = {
            pool.submit(
                _worker,
                str(f),
                str(d),
                args.duration,
                _figure_spec(args, s),
                None,
                None,
                not args.no_motion,
                None,
                s.source_bytes,
                {r.path: r.sha256 for r in s.inputs},
                fps=args.fps,
            ): k
            for k, (f, d, s) in enumerate(zip(files, folders, setups))
        }
        bar = tqdm(total=len(files), unit="run", desc="scenarios", disable=args.no_progress)
        try:
            for fut in as_completed(futures):
                try:
                    results[futures[fut]] = fut.result()
                except ArmboundError as exc:  # this run could not start (an input changed): the others go on
                    failed[futures[fut]] = exc
                bar.update(1)
        except KeyboardInterrupt:
            interrupted = True  # the workers save their partial results and return
            _stop_workers(pool, futures, stop)
            for fut, k in futures.items():
                try:
                    results[k] = fut.result()
                except BaseException:  # noqa: BLE001 - a worker killed by the interrupt
                    pass
        finally:
            bar.close()
    status = _interrupt_status() if interrupted else EXIT_OK
    for k, (setup, folder, res) in enumerate(zip(setups, folders, results)):
        if k in failed:
            _fail(str(failed[k]))
            status = max(status, EXIT_USAGE)
            continue
        if res is None:
            print(f"{setup.name}: no result", file=sys.stderr)
            status = max(status, EXIT_INCOMPLETE)
            continue
        metrics, code = res[:2]
        print(summary_table(metrics))
        print(f"run folder: {metrics.get('saved_in', folder)}\n")
        if code != EXIT_OK:
            print(f"armbound: {setup.name}: {metrics['message']}; partial results saved", file=sys.stderr)
        status = max(status, code)
    return status


def _simulate_and_save(
    setup,
    folder: Path,
    duration,
    figures: str | bool,
    window=None,
    progress=None,
    motion: bool = True,
    phases=None,
    fps: float | None = None,
    samples=None,
):
    """Simulate, compute the metrics and write the run folder; returns (result, metrics).
    ``samples``: :func:`armbound.sim.simulation.simulate`'s (the live view).
    ``figures``: False, the figures' file format (True: png), or a
    :class:`armbound.viz.plots.Style` (its format, joints and paper style). ``phases``: the
    :class:`armbound.io.timing.Phases` that times (and announces) each phase."""
    from .io import outdir
    from .io.results import compute_metrics, write_metrics, write_run
    from .io.timing import Phases
    from .sim.simulation import simulate

    phases = Phases() if phases is None else phases

    # a Style, or a format (True: png); matplotlib is imported only by a run that draws
    style = None if isinstance(figures, (str, bool)) else figures
    fmt = style.format if style is not None else (figures if isinstance(figures, str) else "png")

    outdir.lock(folder)
    try:
        stop = _WORKER_STOP[0]
        if stop is not None and stop.is_set():  # a worker's queued task, after an interrupt
            raise KeyboardInterrupt
        _IN_RUN[0] = True
        try:
            with phases("simulate"):
                result = simulate(setup, duration=duration, progress=progress, samples=samples)
        finally:
            _IN_RUN[0] = False
        with phases("write"):
            metrics = compute_metrics(setup, result, window=window)
        written: list[Path] = []
        try:
            write_run(
                folder, setup, result, metrics, bool(figures), motion, fmt, written, style=style, phases=phases, fps=fps
            )
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM while saving: say so in metrics.json
            names = ", ".join(p.name for p in written) or "nothing else"
            metrics["complete"] = False
            metrics["message"] = f"interrupted while saving the run folder (written: {names})"
            try:
                written.append(write_metrics(folder, metrics))
            finally:
                outdir.own(folder, written)
            raise
        except OSError as exc:  # the folder was writable before the run; keep what was computed
            outdir.own(folder, written)
            spare = outdir.fallback_folder(setup.name)
            written = write_run(spare, setup, result, metrics, bool(figures), motion, fmt, style=style, fps=fps)
            print(
                f"armbound: {folder}: cannot write the run ({exc.strerror or exc.__class__.__name__}); "
                f"saved it in {spare}",
                file=sys.stderr,
            )
            metrics["saved_in"] = str(spare)
            outdir.own(spare, written)
        else:
            outdir.own(folder, written)
    finally:
        outdir.unlock(folder)
    return result, metrics


def _worker(
    path: str,
    folder: str,
    duration: float | None,
    figures: str | bool,
    variant: str | None = None,
    window=None,
    motion: bool | None = None,
    start=None,
    source: bytes | None = None,
    expected: dict | None = None,
    fps: float | None = None,
):
    """Run one gains file (or one `compare` variant of it) in a worker process; returns
    (metrics, exit status, t, z1, final state). ``start``: (state, time [s]) where a
    continuation variant starts. ``source``: the gains file as the parent read it;
    ``expected``: the SHA-256 of each input the parent read, by path (a file changed since is
    an error)."""
    from .io.build import load
    from .io.timing import Phases

    phases = Phases(from_process_start=False)  # a worker runs several tasks: count from this one's start
    setup = load(path, meshes_required=bool(figures if motion is None else motion), data=source)
    for r in setup.inputs:
        if expected is not None and expected.get(r.path, r.sha256) != r.sha256:
            raise InputError(f"{r.path}: changed since the run started (its SHA-256 is not the one first read)")
    if variant is not None:
        from .studies import compare

        state, t_final = start if start is not None else (None, None)
        chosen = compare.variant(setup, variant, duration, state, t_final)
        assert chosen is not None  # _compare submits only the variants that apply
        setup = chosen
    result, metrics = _simulate_and_save(
        setup,
        Path(folder),
        duration,
        figures,
        None if window is None else tuple(window),
        motion=bool(figures if motion is None else motion),
        phases=phases,
        fps=fps,
    )
    return metrics, _status(result), result.trajectory.t, result.trajectory.z1, result.final_state


def _compare(args) -> int:
    """`armbound compare FILE`."""
    import csv
    import io
    import json
    import os

    from .control import has_network
    from .io.build import load
    from .io.results import _atomic_write, default_run_folder
    from .studies import compare

    _check_duration(args.duration)
    setup = load(args.file, meshes_required=not args.no_figures)
    from .sim.simulation import check_budget

    check_budget(setup, args.duration)
    _check_rates(setup, args.strict)
    duration = args.duration if args.duration is not None else setup.simulation.duration
    window = tuple(args.window) if args.window else compare.default_window(duration)
    if not (0.0 <= window[0] < window[1] <= duration):
        return _fail(f"--window = {list(window)}: must satisfy 0 <= T0 < T1 <= duration = {duration:g} s")
    nn = has_network(setup.controller)
    names = list(compare.VARIANTS) if nn else ["off", *compare.BASELINES]
    out = args.out if args.out is not None else default_run_folder(f"{setup.name}-compare")
    _check_out(out, args.overwrite, "compare", _inputs([setup]))
    from .io import outdir

    # the whole comparison is held (a lock left by a process that has ended is stale), and every
    # variant's folder is armbound's from the start
    held = out
    outdir.lock(held)
    variants = [*names, *(compare.CONTINUATIONS if nn else ())]
    for v in variants:
        outdir.prepare(out / v, "run", False)
    outdir.own(out, variants, "compare")
    span = window[1] - window[0]  # the continuations last as long as the window
    workers = min(len(names), os.cpu_count() or 1)
    print(
        f"comparing {', '.join(names)}"
        + (f", then {' and '.join(compare.CONTINUATIONS)} from the NN run's end for {span:g} s" if nn else "")
        + f", on {workers} processes",
        flush=True,
    )
    figs = _figure_spec(args, setup)
    interrupted = False
    results = {}
    pool, stop = _pool(workers)
    with pool:
        # motion.html for the first variant only (nn, or off for a model-based file): a long
        # replay of a mesh robot is tens of MB
        read = (setup.source_bytes, {r.path: r.sha256 for r in setup.inputs})
        futures = {
            v: pool.submit(
                _worker,
                str(args.file),
                str(out / v),
                duration,
                figs,
                v,
                window,
                bool(figs) and v == names[0],
                None,
                *read,
            )
            for v in names
        }
        try:
            if nn:
                results["nn"] = futures["nn"].result()
                if results["nn"][0]["complete"]:
                    start = (results["nn"][4], duration)
                    for v in compare.CONTINUATIONS:
                        futures[v] = pool.submit(
                            _worker, str(args.file), str(out / v), span, figs, v, (0.0, span), False, start, *read
                        )
            for v, f in futures.items():
                results[v] = f.result()
        except KeyboardInterrupt:
            # the workers save their partial runs and return them; the table reports what came back
            interrupted = True
            _stop_workers(pool, futures.values(), stop)
            for v, f in futures.items():
                try:
                    results.setdefault(v, f.result())
                except BaseException:  # noqa: BLE001 - a worker killed by the interrupt
                    pass
    if not results:
        print("armbound: interrupted before any variant returned", file=sys.stderr)
        return _interrupt_status()
    metrics = {v: r[0] for v, r in results.items()}
    approx = None
    if has_network(setup.controller) and "frozen" in results:  # nn
        theta = setup.controller.theta(results["nn"][4][2 * setup.plant.n :])
        approx = compare.approximation(setup, theta, duration, span)
    summary = compare.summarize(metrics, approx, setup.plant.joint_names)
    summary["gains_file"] = str(args.file)
    summary["duration_s"] = duration
    summary["missing"] = [v for v in futures if v not in results]  # variants that never returned
    files = {"compare.json": (json.dumps(summary, indent=2) + "\n").encode()}
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(compare.csv_rows(summary))
    files["compare.csv"] = buf.getvalue().encode()
    if figs:
        from .viz.plots import compare_errors, learned_term

        series = {v: (r[2] + (duration if v in compare.CONTINUATIONS else 0.0), r[3]) for v, r in results.items()}
        from .viz.plots import close, encode

        rms = {v: [j["rms_z1"] for j in m["joints"]] for v, m in metrics.items()}
        pngs = {
            "compare": compare_errors(
                series,
                setup.plant.joint_names,
                setup.plant.joint_units,
                window,
                (duration, duration + span) if "frozen" in results else None,
                rms,
                figs,
            )
        }
        if approx is not None:
            pngs["learned"] = learned_term(approx, setup.plant.joint_names, setup.plant.joint_units)
        for stem, fig in pngs.items():
            files[f"{stem}.{figs.format}"] = encode(fig, figs.format)
            close(fig)
    try:
        for fname, data in files.items():
            _atomic_write(out / fname, data)
        outdir.own(out, files)
    except OSError as exc:  # keep the comparison: the variants' folders may be gone with it
        spare = outdir.fallback_folder(f"{setup.name}-compare")
        for fname, data in files.items():
            _atomic_write(spare / fname, data)
        print(
            f"armbound: {out}: cannot write the comparison ({exc.strerror or exc.__class__.__name__}); "
            f"saved it in {spare}",
            file=sys.stderr,
        )
        out = spare
    print(compare.table(summary))
    print("walls: " + ", ".join(f"{v} {m['wall_time_s']:.1f} s" for v, m in metrics.items()))
    print(f"compare folder: {out}")
    outdir.unlock(held)
    if interrupted:
        print(f"armbound: interrupted; the variants that returned are in {out}", file=sys.stderr)
        return _interrupt_status()
    return max(r[1] for r in results.values())


def _sweep(args) -> int:
    """`armbound sweep FILE`."""
    import importlib.util
    import os

    from .studies.sweep import load_sweep, run_sweep

    if importlib.util.find_spec("dask") is None or importlib.util.find_spec("distributed") is None:
        raise InputError("armbound sweep runs on Dask, which is not installed: pip install 'armbound[sweep]'")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers = {args.workers}: must be >= 1")
    from .io import outdir
    from .studies.sweep import parse_scheduler

    if not (args.scheduler_timeout > 0 and args.scheduler_timeout <= 3600):
        raise InputError(f"--scheduler-timeout = {args.scheduler_timeout!r}: must be in (0, 3600] s")
    scheduler = args.scheduler or os.environ.get("ARMBOUND_SCHEDULER") or None
    if scheduler is not None:  # before anything is written
        parse_scheduler(scheduler)
    sweep = load_sweep(args.file)
    out = args.out if args.out is not None else Path("runs") / f"{sweep.name}-sweep"
    outdir.prepare(out, "sweep", args.overwrite, resume=not args.overwrite, inputs=[sweep.path, sweep.base])
    outdir.lock(out)  # a second sweep into this folder is refused while this one runs
    from .studies.sweep import SweepInterrupted

    try:
        rows = run_sweep(
            sweep,
            out,
            scheduler=scheduler,
            workers=args.workers,
            progress=not args.no_progress,
            figures=_figures(args),
            scheduler_timeout=args.scheduler_timeout,
        )
    except SweepInterrupted as stop:
        print(
            f"armbound: interrupted; {stop.done} of {stop.total} cases finished, kept in {stop.folder} "
            "(the same command resumes the rest)",
            file=sys.stderr,
        )
        return _interrupt_status()
    finally:
        outdir.unlock(out)
    counts = {s: sum(r["status"] == s for r in rows) for s in ("ok", "incomplete", "error")}
    print(
        f"{len(rows)} cases: {counts['ok']} completed, {counts['incomplete']} stopped early, {counts['error']} failed"
    )
    for r in rows:
        if r["status"] != "ok":
            print(f"  {r['id']} {r['params']}: {r['status']}: {r['error']}")
    from .studies.robustness import line, summary

    print(line(summary(rows, sweep.tolerance)))
    print(f"sweep folder: {out} (sweep.csv, robustness.json)")
    return EXIT_OK if counts["ok"] == len(rows) else EXIT_INCOMPLETE


def _check_rates(setup, strict: bool) -> None:
    """Warn about each joint whose z2 loop is too fast for the control rate or the observer
    (:mod:`armbound.sim.rates`); with ``strict``, the first is an error."""
    from .sim.rates import check_rates

    where = setup.source if setup.source is not None else setup.name
    if setup.chosen:
        print(f"armbound: {where}: {chosen_text(setup)}", file=sys.stderr)
    for v in check_rates(setup):
        if strict:
            raise InputError(f"{where}: {v.message} (--strict)")
        print(f"armbound: warning: {where}: {v.message}", file=sys.stderr)


def chosen_text(setup) -> str:
    """One line: each value a rule chose (``setup.chosen``) and the rule."""
    from .io.results import chosen_values

    why = {
        "K": 'the gain rule (docs/method.md, "The gain rule")',
        "K1": 'the gain rule (docs/method.md, "The gain rule")',
        "mu_plus": "effort - 1 - K1",
        "mu_minus": "-(effort - 1 - K1)",
        "rho": "half the rate rule's limit",
        "gamma": "learning_rate (K1 + k_f) / mean |phi|^2",
        "feedback_gain": "max(0, 4000 /s x lightest M_ii - K1), docs/learning.md",
    }
    values = chosen_values(setup)
    return "chosen by rule: " + "; ".join(
        (f"{k} = [{', '.join(f'{x:.3g}' for x in values[k])}]" if k in values else k) + f" ({why.get(k, 'its rule')})"
        for k in setup.chosen
    )


def _check_viewer_options(args) -> None:
    if args.port is not None and not (0 < args.port < 65536):
        raise InputError(f"--port = {args.port}: must be in 1 .. 65535")
    if not (args.speed > 0 and args.speed < float("inf")):
        raise InputError(f"--speed = {args.speed!r}: must be > 0")
    if not (0 < args.fps <= 1000):
        raise InputError(f"--fps = {args.fps!r}: must be in (0, 1000]")


def _view(folder: Path, args) -> int:
    """Serve the replay of a run folder until Ctrl-C (`armbound view`, `armbound run --view`);
    the caller has checked the options."""
    from .viz import viewer

    motion = viewer.Motion.from_folder(folder)
    commands = viewer.scene_commands(motion, speed=args.speed, ghost=not args.no_ghost, fps=args.fps)

    def ready(url: str) -> None:
        print(f"viewer: open {url} in a browser (Ctrl-C stops the server)", flush=True)

    viewer.serve(commands, host=args.host, port=args.port, on_ready=ready)
    return EXIT_OK


def _status(result) -> int:
    if result.message == "interrupted":
        return _interrupt_status()
    return EXIT_OK if result.complete else EXIT_INCOMPLETE


def _folders(args, setups) -> list[Path]:
    from .io.results import default_run_folder

    inputs = _inputs(setups)
    if args.out is None:
        folders = [default_run_folder(s.name) for s in setups]
        for f in folders:
            _check_out(f, False, inputs=inputs)
        return folders
    if len(setups) == 1:
        folders = [args.out]
    else:
        folders = [args.out / s.name for s in setups]
        if len({f for f in folders}) != len(folders):
            raise InputError("two gains files have the same name: give each its own --out")
    for f in folders:
        _check_out(f, args.overwrite, inputs=inputs)
    return folders


def _check_duration(duration: float | None) -> None:
    if duration is not None and not (0.0 < duration <= 1e5):
        raise InputError(f"--duration = {duration!r}: must be in (0, 1e5] s")


def _check_out(folder: Path, overwrite: bool, kind: str = "run", inputs=()) -> None:
    """An output folder must be new or empty, or (with ``overwrite``) one armbound wrote and no
    other run holds; it is created and checked writable now (:func:`armbound.io.outdir.prepare`).
    ``inputs``: the files the run reads, never removed."""
    from .io import outdir

    outdir.prepare(folder, kind, overwrite, inputs=inputs)


def _inputs(setups) -> list[Path]:
    """Every file the runs of ``setups`` read (gains files, URDFs, meshes, references, networks)."""
    return [Path(r.path) for s in setups for r in getattr(s, "inputs", [])] + [
        Path(s.source) for s in setups if s.source is not None
    ]


def _run_one(setup, folder: Path, args, live=None) -> int:
    from tqdm import tqdm

    tqdm.monitor_interval = 0  # no monitor thread: a run's figures may fork (viz/plots.py)

    from .io.timing import Phases, stderr_line

    duration = args.duration if args.duration is not None else setup.simulation.duration
    bar = tqdm(
        total=duration,
        unit="s",
        desc=setup.name,
        delay=2.0,
        disable=args.no_progress,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]",
    )
    last = [0.0]

    def progress(t: float) -> None:
        if t - last[0] >= 0.01 * duration or t >= duration:
            bar.update(t - last[0])
            last[0] = t

    def announce(text: str) -> None:  # the bar ends with the integration; then a line per phase
        bar.close()
        stderr_line(f"{text} ...")

    phases = Phases(announce=None if args.no_progress else announce)
    try:
        result, metrics = _simulate_and_save(
            setup,
            folder,
            duration,
            _figure_spec(args, setup),
            progress=progress,
            motion=not args.no_motion,
            phases=phases,
            fps=args.fps,
            samples=None if live is None else live.samples,
        )
    finally:
        bar.close()
    tr = result.trajectory
    if live is not None and len(tr.t):
        live.finish(tr.t[-1], tr.q[-1], tr.q_d[-1], tr.mu[-1])
    metrics["timings_s"] = {**metrics.get("timings_s", {}), "total": round(phases.total(), 3)}
    print(summary_table(metrics))
    folder = Path(metrics.get("saved_in", folder))  # where it was saved, after a full disk
    print(f"run folder: {folder}")
    code = _status(result)
    if args.view and result.message != "interrupted":
        _view(folder, args)
    if live is not None and result.message != "interrupted":
        print(f"viewer: the run is over; {live.url} shows its final pose until Ctrl-C", flush=True)
        live.wait()
    if code == _interrupt_status() and result.message == "interrupted":
        print("armbound: interrupted; partial results saved", file=sys.stderr)
    elif code == EXIT_INCOMPLETE:
        print(f"armbound: run incomplete: {result.message}; partial results saved", file=sys.stderr)
    return code


def summary_table(metrics: dict) -> str:
    """A short text table of a run's metrics: every column over the window (stated once above
    them), then the end effector's error for a Cartesian path and whether the torque kept its
    bounds over the whole run."""
    lo, hi = metrics["window_s"]
    s = metrics["solver"]
    lines = [
        f"{metrics['scenario']} ({metrics['controller']}): "
        f"{'complete' if metrics['complete'] else 'INCOMPLETE: ' + metrics['message']}, "
        f"wall {metrics['wall_time_s']:.1f} s, {s['method']} ({s['engine']}): {s['rhs_calls']} RHS calls"
        + (f", {s['jacobian_calls']} Jacobians" if s.get("jacobian_calls") else "")
        + f", {s['steps']} steps",
    ]
    if metrics.get("timings_s"):
        from .io.timing import line

        lines.append(line(metrics["timings_s"]))
    lines += [
        f"over the window [{lo:g}, {hi:g}] s:",
    ]
    w = max([12, *(len(j["name"]) for j in metrics["joints"])])  # whole names: they may share a prefix
    lines.append(f"{'joint':<{w}} {'RMS z1':>10} {'max|z1|':>10}  {'torque range':>18}  {'bounds':>17}  in  {'hf':>6}")
    for j in metrics["joints"]:
        rms = "-" if j["rms_z1"] is None else f"{j['rms_z1']:.3e}"
        mx = "-" if j["max_abs_z1"] is None else f"{j['max_abs_z1']:.3e}"
        t_lo, t_hi = j.get("window_torque_min"), j.get("window_torque_max")
        rng = "-" if t_lo is None or t_hi is None else f"[{t_lo:7.3f}, {t_hi:7.3f}]"
        inside = "-"
        if t_lo is not None and t_hi is not None:
            inside = "yes" if j["bound_lower"] <= t_lo and t_hi <= j["bound_upper"] else "NO"
        bnd = f"[{j['bound_lower']:7.2f}, {j['bound_upper']:7.2f}]"
        f = j.get("hf_torque_fraction")
        hf = "-" if f is None else f"{100.0 * f:.1f}%"
        lines.append(f"{j['name']:<{w}} {rms:>10} {mx:>10}  {rng:>18}  {bnd}  {inside:<3} {hf:>6}  ({j['unit']})")
    from .io.results import HF_WARN

    chatter = [j for j in metrics["joints"] if (j.get("hf_torque_fraction") or 0.0) > HF_WARN]
    if chatter:
        lines.append(
            "warning: the torque chatters on "
            + ", ".join(f"{j['name']} ({100.0 * j['hf_torque_fraction']:.0f}%)" for j in chatter)
            + f": its high-frequency part (hf: the torque minus its {1e3 * 0.021:g} ms moving average, RMS, as a "
            f'share of the half-range) exceeds {100.0 * HF_WARN:g}%; docs/method.md, "The rate rule"'
        )
    ee = metrics.get("ee_position_error")
    if ee is not None:
        lines.append(f"end effector {ee['frame']}: position error RMS {ee['rms']:.3e} m, max {ee['max']:.3e} m")
    held = [j["name"] for j in metrics["joints"] if not j["within_bounds"]]
    until = metrics.get("simulated_until_s", hi)
    lines.append(
        f"torque within its bounds over the whole run [0, {until:g}] s: "
        + ("yes, every joint" if not held else "NO: " + ", ".join(held))
    )
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
