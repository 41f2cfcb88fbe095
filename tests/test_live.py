"""The live view, `armbound run --live`: what it streams against the recorded run, how often, and
a page that leaves mid-run.

A page is played by a websocket client (tornado's, as in tests/test_viewer.py) on a thread of
its own; the poses it receives are checked against Pinocchio's forward kinematics of the
recorded time series, computed here from the URDF. The browser test drives Debian's chromium
through Playwright, skipped without it (unless ARMBOUND_REQUIRE_BROWSER is set).
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import PAPER, URDF, as_in_a_terminal, gains_file

from armbound.cli import main
from armbound.io.build import load
from armbound.sim.simulation import simulate
from armbound.viz import live, viewer

#: meshcat's transforms travel as msgpack doubles: a pose matches to rounding.
TOL = 1e-9


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _robot(setup) -> dict:
    p = setup.plant
    return {"urdf": str(p.urdf_path), "package_dirs": list(p.package_dirs), "locked_joints": list(p.locked_joints)}


def _scene(setup, duration: float, fps: float = viewer.FPS) -> live.LiveScene:
    c = setup.controller
    return live.LiveScene(
        _robot(setup), lambda t: c.reference(t).q, duration, setup.q0, c.torque_lower, c.torque_upper, fps=fps
    )


class _Page:
    """A page of the live view: a websocket client on its own thread and event loop that keeps
    every message, decoded. ``leave_after``: close after that many messages (a tab that closes);
    ``abrupt``: drop the connection without a closing handshake (a tab that crashes or reloads)."""

    def __init__(self, port: int, leave_after: int | None = None, abrupt: bool = False) -> None:
        self.port, self.leave_after, self.abrupt = port, leave_after, abrupt
        self.messages: list[dict] = []
        self.closed_by_server = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._visit()), daemon=True)
        self._thread.start()

    async def _visit(self) -> None:
        import umsgpack
        from tornado.websocket import websocket_connect

        conn = await websocket_connect(f"ws://127.0.0.1:{self.port}/", max_message_size=1 << 30)
        while not self._stop.is_set():
            try:
                msg = await asyncio.wait_for(conn.read_message(), timeout=0.1)
            except asyncio.TimeoutError:
                continue
            if msg is None:
                self.closed_by_server = True
                break
            self.messages.append(umsgpack.unpackb(msg))
            if self.leave_after is not None and len(self.messages) >= self.leave_after:
                break
        stream = conn.protocol.stream if conn.protocol is not None else None
        if stream is not None and (self.abrupt or self.closed_by_server):
            stream.close()  # no closing handshake: the socket just goes
        conn.close()
        await asyncio.sleep(0.2)  # the closing handshake
        if stream is not None and not stream.closed():
            stream.close()

    def wait_for(self, condition, timeout: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition(self):
                return True
            time.sleep(0.05)
        return False

    def leave(self) -> None:
        self._stop.set()
        self._thread.join(10)


def _frames(messages: list[dict], first: str) -> list[dict]:
    """The poses a page received, one dict per frame (path -> 4x4 matrix, or the marker's
    colour), a frame starting at each transform of ``first``."""
    frames: list[dict] = []
    for m in messages:
        if not m["path"].startswith(("/meshcat/robot/", "/meshcat/reference/", "/meshcat/torque/")):
            continue  # the camera, the path
        if m["type"] == "set_transform":
            if m["path"] == first:
                frames.append({})
            if frames:
                frames[-1][m["path"]] = np.asarray(m["matrix"], dtype=float).reshape(4, 4).T
        elif m["type"] == "set_property" and m["property"] == "color" and frames:
            frames[-1][m["path"]] = list(m["value"])
    return frames


class _Kinematics:
    """Pinocchio's forward kinematics of the URDF, built here (not by the viewer): each visual's
    placement and each joint's, for a pose (the page's meshes have their scale applied)."""

    def __init__(self, urdf: Path) -> None:
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.visual = pin.buildGeomFromUrdf(self.model, str(urdf), pin.GeometryType.VISUAL)
        self.data, self.gdata = self.model.createData(), pin.GeometryData(self.visual)

    def visuals(self, q: np.ndarray) -> dict[str, np.ndarray]:
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateGeometryPlacements(self.model, self.data, self.visual, self.gdata)
        return {g.name: M.homogeneous.copy() for g, M in zip(self.visual.geometryObjects, self.gdata.oMg)}

    def joints(self, q: np.ndarray) -> dict[str, np.ndarray]:
        pin.forwardKinematics(self.model, self.data, q)
        return {self.model.names[j]: self.data.oMi[j].homogeneous.copy() for j in range(1, self.model.njoints)}


def _expected(kin: _Kinematics, q, q_d, mu, bound) -> dict:
    """The frame of one sample: the robot at q, the ghost at q_d, the markers at the joints
    coloured by |mu| / bound."""
    out = {f"/meshcat/robot/visuals/{k}": T for k, T in kin.visuals(q).items()}
    out.update({f"/meshcat/reference/visuals/{k}": T for k, T in kin.visuals(q_d).items()})
    for j, (name, T) in enumerate(kin.joints(q).items()):
        out[f"/meshcat/torque/{name}"] = T
        out[f"/meshcat/torque/{name}/<object>"] = [*viewer.torque_color(abs(mu[j]) / bound[j]), 1.0]
    return out


def _error(frame: dict, expected: dict) -> float:
    assert set(frame) == set(expected), sorted(set(frame) ^ set(expected))
    return max(float(np.max(np.abs(np.asarray(frame[k]) - np.asarray(v)))) for k, v in expected.items())


def _match(frames: list[dict], kin: _Kinematics, t, q, q_d, mu, bound) -> list[int]:
    """For each frame, the recorded sample whose pose it is (within TOL); fails on a frame that
    is no recorded sample's."""
    first = "/meshcat/robot/visuals/" + kin.visual.geometryObjects[-1].name  # the last link: it moves
    tips = np.array([kin.visuals(x)[first[len("/meshcat/robot/visuals/") :]] for x in q])
    found = []
    for k, frame in enumerate(frames):
        assert first in frame, f"frame {k} of {len(frames)} has no {first}: {sorted(frame)}"
        candidates = np.flatnonzero(np.max(np.abs(tips - frame[first]), axis=(1, 2)) < TOL)
        errors = [(_error(frame, _expected(kin, q[i], q_d[i], mu[i], bound)), int(i)) for i in candidates]
        good = [i for e, i in errors if e < TOL]
        assert good, f"frame {k} of {len(frames)} is the pose of no recorded sample: {min(errors, default=None)}"
        found.append(good[-1] if found and good[-1] >= found[-1] else good[0])
    return found


def test_a_frame_is_the_kinematics_of_its_sample():
    """LiveScene.frame against Pinocchio's kinematics of the URDF, built here, at poses across
    the joints' ranges and torques from 0 to beyond the bound."""
    setup = load(PAPER["B"])
    scene = _scene(setup, 0.5)
    kin = _Kinematics(URDF / "rrp.urdf")
    bound = np.maximum(np.abs(setup.controller.torque_lower), np.abs(setup.controller.torque_upper))
    rng = np.random.default_rng(3)
    lo, hi = setup.plant.lower, setup.plant.upper
    for _ in range(20):
        q, q_d = rng.uniform(lo, hi), rng.uniform(lo, hi)
        mu = rng.uniform(-1.5, 1.5, size=len(q)) * bound
        import umsgpack

        msgs = [umsgpack.unpackb(d) for _, _, d in scene.frame(q, q_d, mu)]
        frame = _frames(msgs, msgs[0]["path"])
        assert len(frame) == 1
        assert _error(frame[0], _expected(kin, q, q_d, mu, bound)) < TOL
    # the red end of the scale at the bound and beyond, green at 0
    assert viewer.torque_color(1.0) == viewer.torque_color(1.5) == [1.0, 0.0, 0.1]


def test_one_frame_per_frame_interval_of_simulated_time():
    """The frames kept from the samples: the first sample at or after each k / fps [s], whatever
    the chunks the integrator hands over, and the run's last sample."""
    setup = load(PAPER["B"])
    view = live.LiveView(_scene(setup, 1.0), fps=30.0)  # not started: no page, never paced
    kept: list[float] = []
    publish = view._publish

    def keep(t, q, q_d, mu):
        kept.append(t)
        publish(t, q, q_d, mu)

    view._publish = keep  # type: ignore[method-assign]
    t = np.round(np.arange(0, 1001) * 1e-3, 12)  # 1 ms samples
    n = setup.plant.n
    rng = np.random.default_rng(0)
    k = 0
    while k < len(t):
        m = int(rng.integers(1, 40))  # chunks of 1 to 39 samples, as steps of different sizes give
        chunk = t[k : k + m]
        zeros = np.zeros((len(chunk), n))
        view.samples(chunk, zeros, zeros, zeros)
        k += m
    view.finish(t[-1], np.zeros(n), np.zeros(n), np.zeros(n))
    bins = np.floor(np.asarray(kept[:-1]) * 30.0 + 1e-9)
    assert np.all(np.diff(bins) >= 1), "two frames in one 1/30 s of simulated time"
    assert len(kept) - 1 <= 31 and kept[-1] == 1.0
    # a chunk ends within 39 ms after each frame time: no frame is more than that late
    assert np.all(np.asarray(kept[:-1]) - bins / 30.0 < 0.039 + 1e-9)


def test_the_stream_is_the_recorded_run():
    """A page connected before the run: every pose it receives is a recorded sample's (the robot
    at q, the ghost at q_d, the markers' colours from mu, to 1e-9), in the order of the run, at
    most one per 1/30 s of simulated time, ending with the last sample; the run itself is the
    same as one without the live view."""
    setup = load(PAPER["B"])
    duration = 1.0
    port = _free_port()
    view = live.LiveView(_scene(setup, duration), port=port, speed=1.0)
    assert view.start() == f"http://127.0.0.1:{port}/static/"
    page = _Page(port)
    try:
        assert page.wait_for(lambda p: len(p.messages) > 0 and view.watched()), "the page got no scene"
        result = simulate(setup, duration, samples=view.samples)
        tr = result.trajectory
        view.finish(tr.t[-1], tr.q[-1], tr.q_d[-1], tr.mu[-1])
        kin = _Kinematics(URDF / "rrp.urdf")
        bound = np.maximum(np.abs(result.torque_lower), np.abs(result.torque_upper))
        first = "/meshcat/robot/visuals/" + kin.visual.geometryObjects[0].name
        last_pose = _expected(kin, tr.q[-1], tr.q_d[-1], tr.mu[-1], bound)

        def has_last(p) -> bool:
            frames = _frames(list(p.messages), first)
            return bool(frames) and len(frames[-1]) == len(last_pose) and _error(frames[-1], last_pose) < TOL

        assert page.wait_for(has_last), "the page never got the run's last sample"
    finally:
        page.leave()
        view.close()
    frames = _frames(page.messages, first)[1:]  # the first: the scene as the page opened, before the run
    if set(frames[-1]) != set(last_pose):  # the page left while finish()'s copy of the last frame came
        frames = frames[:-1]
    index = _match(frames, kin, tr.t, tr.q, tr.q_d, tr.mu, bound)
    live_frames = index[:-1]  # and the last, the run's last sample (which may repeat the frame before)
    assert np.all(np.diff(index) >= 0), "the frames come out of the run's order"
    assert index[-1] == len(tr.t) - 1
    bins = np.floor(tr.t[live_frames] * 30.0 + 1e-9)
    assert np.all(np.diff(bins) >= 1), "two frames in one 1/30 s of simulated time"
    # paced at real time with the page open, most of the 31 frames get through
    assert len(live_frames) >= 10, f"only {len(live_frames)} frames of the run reached the page"
    plain = simulate(setup, duration).trajectory
    for k in ("t", "q", "dq", "mu", "z1"):
        assert np.array_equal(getattr(plain, k), getattr(tr, k)), k


def test_live_on_all_interfaces_warns_of_the_page(capsys):
    """--host 0.0.0.0: one warning names the page's port; the live view opens no meshcat command
    port (the run draws in-process), so the warning names none."""
    setup = load(PAPER["B"])
    port = _free_port()
    view = live.LiveView(_scene(setup, 0.5), host="0.0.0.0", port=port)
    try:
        assert view.start() == f"http://0.0.0.0:{port}/static/"
        assert view.bridge.zmq_url is None
    finally:
        view.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"viewer: warning: --host 0.0.0.0 is not loopback: the web page (http://0.0.0.0:{port}/static/) "
        "is open to the network"
    ]
    with socket.socket() as s:  # closed: the port is free again
        s.bind(("127.0.0.1", port))


def _start_run(args: list[str], cwd: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-c", "import sys; from armbound.cli import main; sys.exit(main())", "run", *args]
    return subprocess.Popen(
        cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=as_in_a_terminal
    )


def _read_until(proc: subprocess.Popen, text: str, lines: list[str], timeout: float = 180.0) -> str:
    """Read the process's stdout into ``lines`` until a line holds ``text``; that line."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
        lines.append(line)
        if text in line:
            return line
    proc.kill()
    raise AssertionError(f"no {text!r} in the output: {''.join(lines)}{proc.stderr.read()}")


def _stop(proc: subprocess.Popen) -> tuple[str, str]:
    proc.send_signal(2)  # Ctrl-C
    try:
        return proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:  # never leave the server behind for the next tests
        proc.kill()
        proc.communicate()
        raise


def _port_of(line: str) -> int:
    return int(line.split("http://127.0.0.1:", 1)[1].split("/", 1)[0])


def _same_run(a: Path, b: Path) -> None:
    """Two run folders hold the same run: the same time series, and the same metrics but for
    the wall times."""
    sa, sb = np.load(a / "timeseries.npz"), np.load(b / "timeseries.npz")
    assert sorted(sa.files) == sorted(sb.files)
    for k in sa.files:
        assert np.array_equal(sa[k], sb[k]), k
    ma, mb = (json.loads((f / "metrics.json").read_text()) for f in (a, b))
    for m in (ma, mb):
        m.pop("wall_time_s"), m.pop("timings_s", None)
    assert ma == mb


def _quiet(err: str) -> list[str]:
    """The lines on stderr, but numba's compile notice (printed by whichever run compiles first)."""
    return [line for line in err.splitlines() if line.strip() and "compiling the numerical kernels" not in line]


def test_pages_that_leave_mid_run_change_nothing(tmp_path):
    """`armbound run --live` on IV-B paced at real time: a page that closes, one that drops the
    connection (a crash or a reload) and one that stays; no traceback and nothing more on stderr
    than a run without --live prints, and the same run folder; after the run the final pose is
    served until Ctrl-C (status 0)."""
    common = [str(PAPER["B"]), "--duration", "1.5", "--no-figures", "--no-motion", "--no-progress"]
    plain = _start_run([*common, "-o", str(tmp_path / "plain")], tmp_path)
    _, plain_err = plain.communicate(timeout=300)
    assert plain.returncode == 0, plain_err
    port = _free_port()
    proc = _start_run([*common, "-o", str(tmp_path / "live"), "--live", "--port", str(port)], tmp_path)
    out: list[str] = []
    line = _read_until(proc, "viewer: open ", out)
    assert f"http://127.0.0.1:{port}/static/" in line
    leaving = _Page(port, leave_after=40)
    crashing = _Page(port, leave_after=60, abrupt=True)
    staying = _Page(port)
    try:
        _read_until(proc, "viewer: the run is over", out)
        after = _Page(port)  # a page that opens after the run: the final pose
        assert after.wait_for(lambda p: len(p.messages) > 10)
        time.sleep(0.5)
    finally:
        for p in (leaving, crashing, staying):
            p.leave()
        rest, err = _stop(proc)
        after.leave()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "WebSocketClosedError" not in err and "opened:" not in err, err
    assert _quiet(err) == _quiet(plain_err), err
    assert len(leaving.messages) == 40 and len(crashing.messages) == 60
    assert not staying.closed_by_server
    _same_run(tmp_path / "plain", tmp_path / "live")
    tr = np.load(tmp_path / "live" / "timeseries.npz")
    kin = _Kinematics(URDF / "rrp.urdf")
    bound = np.maximum(np.abs(tr["torque_lower"]), np.abs(tr["torque_upper"]))
    final = _expected(kin, tr["q"][-1], tr["q_d"][-1], tr["mu"][-1], bound)
    first = "/meshcat/robot/visuals/" + kin.visual.geometryObjects[0].name
    for p in (staying, after):
        frames = _frames(p.messages, first)
        assert _error(frames[-1], final) < TOL
    assert "".join(out + [rest]).count("viewer: open") == 1


def _slow_iv_b(folder: Path) -> Path:
    """IV-B at its former settings (rtol 1e-6, every 1 ms): slow enough that a page connects
    while it still integrates (at the shipped accuracy 5 s of it take a fraction of a second)."""
    return gains_file(
        folder,
        PAPER["B"],
        ("accuracy = 1e-5 ", "rtol = 1e-6\natol = 1e-8\n# "),
        ("output_dt = 0.01 ", "output_dt = 0.001\n# "),
        name="slow_iv_b.toml",
    )


@pytest.mark.alone  # a browser or a paced run: no other test beside it (conftest)
def test_ctrl_c_mid_run_saves_the_partial_run_and_stops_the_server(tmp_path):
    """Ctrl-C while a page watches a run held to a fifth of real time: the partial run is saved
    (status 130) and the server stops with it."""
    port = _free_port()
    out_dir = tmp_path / "run"
    # long enough to be under way when the page has connected, however long that takes
    args = [
        str(_slow_iv_b(tmp_path)),
        "--duration",
        "300",
        "--no-figures",
        "--no-motion",
        "--no-progress",
        "-o",
        str(out_dir),
    ]
    proc = _start_run([*args, "--live", "--live-speed", "0.2", "--port", str(port)], tmp_path)
    out: list[str] = []
    _read_until(proc, "viewer: open ", out)
    page = _Page(port)
    try:  # frames arrive: the run is under way
        assert page.wait_for(lambda p: sum(m["type"] == "set_transform" for m in p.messages) > 200, timeout=120)
    finally:
        page.leave()
        rest, err = _stop(proc)
    assert proc.returncode == 130, err
    assert "armbound: interrupted; partial results saved" in err and "Traceback" not in err, err
    assert "viewer: the run is over" not in rest
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["complete"] is False and metrics["message"] == "interrupted"
    assert 0 < metrics["simulated_until_s"] < 300.0
    with socket.socket() as s:  # the server has gone with the process
        assert s.connect_ex(("127.0.0.1", port)) != 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["--live", "--live-speed", "-1"], "--live-speed = -1.0: must be > 0 (1: real time, inf: as fast as it goes)"),
        (["--live", "--live-speed", "0"], "--live-speed = 0.0: must be > 0"),
        (["--live", "--live-speed", "nan"], "--live-speed = nan: must be > 0"),
        (["--live-speed", "2"], "--live-speed = 2.0: paces the live view; add --live"),
        (["--live", "--view"], "--live and --view: "),
        (["--live", "--speed", "2"], "--speed = 2.0: the replay's speed (--view); the live view's is --live-speed"),
        ([str(PAPER["C"]), "--live"], "--live: shows one run, got 2 files"),
        (["--live", "--fps", "0"], "--fps = 0.0: must be in (0, 1000]"),
        (["--live", "--port", "0"], "--port = 0: must be in 1 .. 65535"),
    ],
)
def test_live_bad_input(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    assert main(["run", str(PAPER["B"]), *args, "--duration", "0.1", "-o", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("armbound: error:")]
    assert len(errors) == 1 and message in errors[0] and "Traceback" not in "\n".join(err), err
    assert not out.exists()


def test_live_port_in_use(tmp_path, capsys):
    """A busy port: the one-line error, status 2, and no run folder."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        out = tmp_path / "run"
        assert main(["run", str(PAPER["B"]), "--duration", "0.1", "-o", str(out), "--live", "--port", str(port)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("armbound: error:")]
    assert len(err) == 1 and f"port {port} on 127.0.0.1 is in use" in err[0]
    assert not out.exists()


def _final_pose_of_a_mesh_robot(tmp_path: Path, gains: Path, *extra: str) -> None:
    """Run ``gains`` with --live (and ``extra``), then open a page after the run: it gets every
    visual (meshes) and the run's final pose, to TOL, against the kinematics of the URDF."""
    port = _free_port()
    out_dir = tmp_path / "run"
    args = [str(gains), "--duration", "0.3", "--no-figures", "--no-progress", "-o", str(out_dir)]
    proc = _start_run([*args, "--live", "--live-speed", "inf", "--port", str(port), *extra], tmp_path)
    out: list[str] = []
    page = None
    try:
        _read_until(proc, "viewer: the run is over", out)
        page = _Page(port)
        metrics = json.loads((out_dir / "metrics.json").read_text())
        robot = metrics["robot_model"]
        model, visual = viewer.robot_models(robot)  # the URDF with its locked joints, as the run
        first = f"/meshcat/robot/visuals/{visual.geometryObjects[0].name}"
        n_visuals = len(visual.geometryObjects)
        assert page.wait_for(lambda p: len(_frames(list(p.messages), first)) > 0 and len(p.messages) > 3 * n_visuals)
        time.sleep(0.5)
    finally:
        if page is not None:
            page.leave()
        rest, err = _stop(proc)
    assert proc.returncode == 0, err
    assert "Traceback" not in err, err
    objects = [m for m in page.messages if m["type"] == "set_object" and "/visuals/" in m["path"]]
    assert len(objects) == 2 * n_visuals  # the robot and its ghost
    tr = np.load(out_dir / "timeseries.npz")
    data, gdata = model.createData(), pin.GeometryData(visual)
    pin.forwardKinematics(model, data, tr["q"][-1])
    pin.updateGeometryPlacements(model, data, visual, gdata)
    frame = _frames(page.messages, first)[-1]
    for g, M in zip(visual.geometryObjects, gdata.oMg):
        assert np.max(np.abs(frame[f"/meshcat/robot/visuals/{g.name}"] - M.homogeneous)) < TOL, g.name
    # each visual's triangles as the replay page draws them (at most MAX_FACES for the robot)
    faces = [len(m["object"]["geometries"][0]["data"]["index"]["array"].data) // 12 for m in objects]
    assert 0 < sum(faces[:n_visuals]) <= viewer.MAX_FACES
    if "--no-motion" in extra:
        assert not (out_dir / "motion.html").exists()


def test_live_z1_with_no_motion(tmp_path):
    """The Z1 (example-robot-data's meshes), from `armbound init`, with --no-motion."""
    assert main(["init", "z1", "-o", str(tmp_path / "z1.toml")]) == 0
    _final_pose_of_a_mesh_robot(tmp_path, tmp_path / "z1.toml", "--no-motion")


def test_live_sampled_ur5(tmp_path):
    """A sampled run (1 kHz, encoder noise) of the UR5's meshes."""
    _final_pose_of_a_mesh_robot(tmp_path, PAPER["B"].parent / "ur5_sampled.toml")


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.alone  # a browser or a paced run: no other test beside it (conftest)
def test_live_page_in_a_real_browser(tmp_path):
    """Chromium opens the live page of a run paced at real time: the arm is drawn and moves
    between two screenshots; the page reloads mid-run and draws it again; no traceback."""
    if CHROMIUM is None:
        if os.environ.get("ARMBOUND_REQUIRE_BROWSER"):
            pytest.fail("chromium is not installed, and ARMBOUND_REQUIRE_BROWSER is set")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright
    from test_viewer import CHROMIUM_ARGS, _changed, _pixels

    port = _free_port()
    # long enough to be under way when chromium has started, paced at 20x real time once it has
    args = [str(_slow_iv_b(tmp_path)), "--duration", "200", "--no-figures", "--no-motion", "--no-progress"]
    proc = _start_run(
        [*args, "-o", str(tmp_path / "run"), "--live", "--live-speed", "20", "--port", str(port)], tmp_path
    )
    out: list[str] = []
    drawn = (
        "() => { const r = viewer.scene.getObjectByName('robot'); return r !== undefined && r.children.length > 0; }"
    )
    try:
        url = _read_until(proc, "viewer: open ", out).split("viewer: open ", 1)[1].split()[0]
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 800, "height": 600})
            page.goto(url)
            page.wait_for_function(drawn, timeout=60000)
            # the frames come once the integration has started: after loading the compiled kernels,
            # or in a fresh install after compiling them (minutes, beside other tests)
            n0 = page.evaluate("() => viewer.num_messages_received")
            page.wait_for_function(f"() => viewer.num_messages_received > {n0} + 100", timeout=600000)
            first = _pixels(page)
            page.wait_for_timeout(1000)
            second = _pixels(page)
            page.reload()
            page.wait_for_function(drawn, timeout=60000)
            browser.close()
        _read_until(proc, "viewer: the run is over", out)
    finally:
        _, err = _stop(proc)
    assert proc.returncode == 0, err
    assert all(line.startswith("armbound: warning: ") for line in _quiet(err)), err  # no traceback, no request log
    moved = _changed(first, second)
    assert moved > 1e-3, f"the live page does not move: {moved:.2%} of the pixels changed in 1 s"
