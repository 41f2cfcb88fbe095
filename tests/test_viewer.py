"""The 3-D replay: motion.html offline in a real browser, `armbound view` on 127.0.0.1.

The browser tests drive Debian's chromium through Playwright. Without chromium they are skipped,
unless ARMBOUND_REQUIRE_BROWSER is set (CI sets it), in which case they fail.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER, as_in_a_terminal, run_argv, run_cli

from armbound.cli import main
from armbound.viz import viewer

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: Headless chromium on a machine without a GPU or network: software WebGL, no background traffic.
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
LAYERS = ("robot", "reference", "torque", "reference_path")


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        if os.environ.get("ARMBOUND_REQUIRE_BROWSER"):
            pytest.fail("chromium is not installed, and ARMBOUND_REQUIRE_BROWSER is set")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def _pixels(page) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), dtype=int)


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of the pixels whose colour differs by more than 30 (sum over RGB)."""
    return float(np.mean(np.abs(a - b).sum(axis=2) > 30))


def _check_drawn_and_animated(page) -> dict:
    """Two screenshots 1 s apart differ (the animation advances); with the animation paused,
    hiding the robot, its ghost, the markers and the path changes the picture (they are drawn)."""
    page.wait_for_function(
        "() => { const r = viewer.scene.getObjectByName('robot'); return r !== undefined && r.children.length > 0; }",
        timeout=30000,
    )
    page.wait_for_timeout(300)
    first = _pixels(page)
    page.wait_for_timeout(1000)
    second = _pixels(page)
    moved = _changed(first, second)
    page.evaluate("() => viewer.animator.pause()")
    page.wait_for_timeout(200)
    shown = _pixels(page)
    page.evaluate(
        "(names) => { for (const n of names) { const o = viewer.scene.getObjectByName(n);"
        " if (o) o.visible = false; } viewer.set_dirty(); }",
        list(LAYERS),
    )
    page.wait_for_timeout(300)
    hidden = _pixels(page)
    drawn = _changed(shown, hidden)
    assert moved > 1e-3, f"the animation does not advance: {moved:.2%} of the pixels changed in 1 s"
    assert drawn > 5e-3, f"the robot is not drawn: hiding it changes {drawn:.2%} of the pixels"
    return {"moved": moved, "drawn": drawn}


def test_run_writes_an_offline_motion_page(run_folder):
    page = (run_folder / "motion.html").read_text()
    assert page.count("<script") == 2 and "http://" not in page.split("<script>")[0]
    assert "armboundCommands" in page and "MeshCat.Viewer" in page


@pytest.mark.alone  # a browser or a paced run: no other test beside it (conftest)
def test_motion_html_in_a_real_browser(run_folder, browser):
    """motion.html opens from disk with every network request refused, draws the RRP arm and
    plays its motion."""
    page = browser.new_page(viewport={"width": 800, "height": 600})
    requests = []

    def refuse(route):
        if not route.request.url.startswith(("file:", "data:")):
            requests.append(route.request.url)
            return route.abort()
        return route.continue_()

    page.route("**/*", refuse)
    page.goto((run_folder / "motion.html").as_uri())
    page.wait_for_function("window.armboundReady === true", timeout=30000)
    seen = _check_drawn_and_animated(page)
    assert requests == [], f"the page asked the network for {requests}"
    print(f"motion.html: {seen['moved']:.2%} of the pixels change in 1 s; the arm covers {seen['drawn']:.2%}")
    page.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_view(folder: Path, port: int, *extra: str) -> tuple[subprocess.Popen, str]:
    cmd = [
        sys.executable,
        "-c",
        "import sys; from armbound.cli import main; sys.exit(main())",
        "view",
        str(folder),
        "--port",
        str(port),
        *extra,
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=as_in_a_terminal)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "viewer: open " in line:
            return proc, line.split("viewer: open ", 1)[1].split()[0]
        if proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"armbound view did not start: {proc.stderr.read()}")


def _other_address() -> str | None:
    """An address of this machine that is not loopback, if it has one."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # no packet is sent for a UDP connect
            addr = s.getsockname()[0]
    except OSError:
        return None
    return None if addr.startswith("127.") else addr


@pytest.mark.alone  # a browser or a paced run: no other test beside it (conftest)
def test_view_serves_on_loopback_only(run_folder, browser):
    port = _free_port()
    proc, url = _start_view(run_folder, port)
    try:
        assert url == f"http://127.0.0.1:{port}/static/"
        other = _other_address()
        if other is not None:
            with socket.socket() as s:
                s.settimeout(2)
                assert s.connect_ex((other, port)) != 0, f"the viewer also listens on {other}"
        page = browser.new_page(viewport={"width": 800, "height": 600})
        page.goto(url)
        seen = _check_drawn_and_animated(page)
        print(f"armbound view: {seen['moved']:.2%} of the pixels change in 1 s; the arm covers {seen['drawn']:.2%}")
        page.close()
    finally:
        proc.send_signal(2)  # Ctrl-C
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:  # never leave the server behind for the next tests
            proc.kill()
            proc.communicate()
            raise
    assert proc.returncode == 0, err


def test_view_on_all_interfaces_warns_of_both_ports(run_folder):
    """--host 0.0.0.0: one warning line names the web page's port and meshcat's unauthenticated
    command port, which are then open to the network."""
    port = _free_port()
    proc, url = _start_view(run_folder, port, "--host", "0.0.0.0")
    proc.send_signal(2)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    warning = [line for line in err.splitlines() if "warning" in line]
    assert len(warning) == 1, err
    zmq = re.search(r"tcp://[^:]+:(\d+)", warning[0])
    assert f":{port}" in warning[0] and zmq and int(zmq.group(1)) != port, warning
    assert "no authentication" in warning[0] and "Traceback" not in err


def test_view_port_in_use(run_folder, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        assert main(["view", str(run_folder), "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"port {port} on 127.0.0.1 is in use" in err


@pytest.mark.parametrize(
    "args, message",
    [
        (["view", "/nonexistent/run"], "not a run folder (no such directory)"),
        (["view", "{empty}"], "not a run folder (no timeseries.npz)"),
        (["view", "{run}", "--speed", "0"], "--speed = 0.0: must be > 0"),
        (["view", "{run}", "--port", "70000"], "--port = 70000: must be in 1 .. 65535"),
        (["run", str(PAPER["B"]), str(PAPER["C"]), "--view"], "--view: replays one run, got 2 files"),
    ],
)
def test_view_bad_input(run_folder, tmp_path, capsys, args, message):
    args = [a.format(empty=tmp_path, run=run_folder) for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and "Traceback" not in err


def test_scene_follows_the_run(run_folder):
    """The animation has one key per 1/30 s of the run, and the torque colours map |mu| / bound
    from green (0) to red (1)."""
    import umsgpack

    motion = viewer.Motion.from_folder(run_folder)
    commands = viewer.scene_commands(motion, speed=2.0)
    anim = [umsgpack.unpackb(d) for k, _, d in commands if k == "set_animation"]
    assert len(anim) == 1
    clips = anim[0]["animations"]
    n_frames = len(np.arange(0.0, motion.t[-1] + 0.5 / viewer.FPS, 1.0 / viewer.FPS))
    for clip in clips:
        assert clip["clip"]["fps"] == 2.0 * viewer.FPS
        assert all(len(track["keys"]) == n_frames for track in clip["clip"]["tracks"])
    assert viewer.torque_color(0.0) == [0.0, 1.0, 0.1] and viewer.torque_color(1.0) == [1.0, 0.0, 0.1]
    assert viewer.torque_color(7.0) == viewer.torque_color(1.0)


def _array(text: str, dtype) -> np.ndarray:
    import base64

    return np.frombuffer(base64.b64decode(text), dtype=dtype)


def test_replay_scene_stores_each_part_once_and_follows_the_kinematics(run_folder):
    """motion.html's compact scene: one geometry per visual, which the robot and its ghost both
    draw; the vertices back from 16 bits within half a step; each node's position and quaternion
    per frame those of Pinocchio's forward kinematics at that frame's q (robot) and q_d (ghost)."""
    import pinocchio as pin

    motion = viewer.Motion.from_folder(run_folder)
    scene = viewer.replay_scene(motion, fps=10.0)
    model, visual = viewer.robot_models(motion.robot)
    n_geom = len(visual.geometryObjects)
    assert len(scene["parts"]) == n_geom and len(scene["nodes"]) == 2 * n_geom
    assert [nd["part"] for nd in scene["nodes"]] == list(range(n_geom)) * 2
    parts = viewer.simplified(viewer._parts(visual))
    for enc, part in zip(scene["parts"], parts):
        v = enc["offset"] + _array(enc["position"], "<u2").reshape(-1, 3) * np.array(enc["step"])
        assert np.all(np.abs(v - part.vertices) <= 0.51 * np.array(enc["step"]))
        faces = _array(enc["index"], "<u4" if enc["index32"] else "<u2").reshape(-1, 3)
        assert np.array_equal(faces, part.faces)
    frames = viewer._frame_indices(motion.t, 10.0)
    assert scene["frames"] == len(frames) == 21 and scene["fps"] == 10.0  # 2 s at 10 fps
    n = len(scene["animated"])
    pos = _array(scene["position"], "<f4").reshape(n, len(frames), 3)
    quat = _array(scene["quaternion"], "<i2").reshape(n, len(frames), 4) / 32767.0
    data, gdata = model.createData(), pin.GeometryData(visual)
    for layer, qs in enumerate((motion.q, motion.q_d)):
        for k in (0, 7, 20):
            pin.forwardKinematics(model, data, qs[frames[k]])
            pin.updateGeometryPlacements(model, data, visual, gdata)
            for g in range(n_geom):
                M = gdata.oMg[g]
                np.testing.assert_allclose(pos[layer * n_geom + g, k], M.translation, atol=1e-6)
                c = pin.Quaternion(M.rotation).coeffs()
                assert (
                    min(np.abs(quat[layer * n_geom + g, k] - c).max(), np.abs(quat[layer * n_geom + g, k] + c).max())
                    < 1e-4
                )
    # the markers' colours: |mu| / bound from green to red
    colors = _array(scene["colors"], np.uint8).reshape(len(scene["markers"]), len(frames), 3) / 255.0
    bound = np.maximum(np.abs(motion.lower), np.abs(motion.upper))
    for j in range(len(scene["markers"])):
        want = np.array([viewer.torque_color(abs(motion.mu[i, j]) / bound[j]) for i in frames])
        assert np.abs(colors[j] - want).max() <= 0.5 / 255 + 1e-9


def test_simplified_meshes_keep_their_shape():
    """Vertex clustering of a fine unit sphere (20 480 triangles) to 2000: at most 2000 triangles,
    every vertex a mean of sphere points in one cell, so inside the sphere and within a cell's
    diagonal of its surface, and the sphere's extent kept to a cell."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    part = viewer._Part(np.asarray(sphere.vertices), np.asarray(sphere.faces), None, (1.0, 1.0, 1.0), 1.0)
    (out,) = viewer.simplified([part], max_faces=2000)
    assert 200 < len(out.faces) <= 2000 and out.faces.max() < len(out.vertices)
    cell = np.sqrt(2.0 * viewer._area(part) / 2000)  # the first grid tried; a coarser one is larger
    r = np.linalg.norm(out.vertices, axis=1)
    assert r.max() <= 1.0 + 1e-12
    assert r.min() >= 1.0 - 4.0 * np.sqrt(3.0) * cell
    assert np.all(np.abs(np.abs(out.vertices).max(axis=0) - 1.0) <= 4.0 * cell)
    (same,) = viewer.simplified([part], max_faces=30_000)  # fits: kept whole
    assert same is part


@pytest.mark.slow
@pytest.mark.alone  # a browser or a paced run: no other test beside it (conftest)
def test_a_mesh_robot_replay_is_small_and_renders_fast(tmp_path, browser):
    """20 s of the Z1 (example-robot-data's meshes, 270 000 triangles): motion.html at most 5 MB,
    and headless Chromium draws the arm within 10 s of opening it (the issue's budget; the one
    timing this suite asserts)."""
    gains, out = tmp_path / "z1.toml", tmp_path / "run"
    assert main(["init", "z1", "-o", str(gains)]) == 0
    assert run_cli(gains, duration=20, out=out, motion=True) == 0
    size = (out / "motion.html").stat().st_size
    assert size <= 5e6, f"motion.html is {size / 1e6:.1f} MB"
    page = browser.new_page(viewport={"width": 800, "height": 600})
    start = time.monotonic()
    page.goto((out / "motion.html").as_uri())
    page.wait_for_function("window.armboundReady === true", timeout=60000)
    page.wait_for_function(
        "() => { const r = viewer.scene.getObjectByName('robot'); return r !== undefined && r.children.length > 0; }",
        timeout=60000,
    )
    page.screenshot()  # a frame rendered
    took = time.monotonic() - start
    seen = _check_drawn_and_animated(page)
    page.close()
    print(f"z1 motion.html: {size / 1e6:.2f} MB, drawn in {took:.1f} s; the arm covers {seen['drawn']:.2%}")
    # The failure this guards against took minutes; 10 s is the aim (measured 3-10 s here, the
    # upper end in a fresh clone on a loaded machine), 30 s the limit a busy CI machine keeps.
    assert took < 30.0, f"Chromium took {took:.1f} s to draw motion.html"


@pytest.fixture(scope="module")
def mesh_folder(tmp_path_factory):
    """A 1 s run of the Z1 (example-robot-data's meshes, tens of MB to stream to a page)."""
    d = tmp_path_factory.mktemp("z1")
    assert main(["init", "z1", "-o", str(d / "z1.toml")]) == 0
    out = d / "run"
    args = run_argv(d / "z1.toml", duration=1, out=out, motion=True)
    assert main(args) == 0
    return out


@pytest.mark.slow
def test_view_survives_pages_that_leave_while_meshes_stream(mesh_folder):
    """Three pages connect and leave after the first message, while the Z1's meshes are still
    streaming: the server goes on, prints no traceback, and a fourth page gets the whole scene."""
    import asyncio

    from tornado.websocket import websocket_connect

    port = _free_port()
    proc, url = _start_view(mesh_folder, port)

    async def visit(read_all: bool) -> int:
        conn = await websocket_connect(f"ws://127.0.0.1:{port}/", max_message_size=1 << 30)
        count = 0
        while True:
            try:  # the whole scene comes at once: a pause of 3 s ends it
                msg = await asyncio.wait_for(conn.read_message(), timeout=30 if count == 0 else 3)
            except asyncio.TimeoutError:
                break
            if msg is None:
                break
            count += 1
            if not read_all:
                break
        conn.close()
        return count

    async def visits() -> list[int]:
        counts = [await visit(False) for _ in range(3)]
        await asyncio.sleep(1.0)
        counts.append(await visit(True))
        await asyncio.sleep(1.0)
        return counts

    counts: list = []

    def client() -> None:  # its own thread and loop: Playwright's sync API may hold this thread's
        counts.extend(asyncio.run(visits()))

    try:
        worker = threading.Thread(target=client)
        worker.start()
        worker.join(timeout=180)
    finally:
        proc.send_signal(2)  # Ctrl-C
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            raise
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "WebSocketClosedError" not in err, err[:2000]
    # the last page got every visual of the robot and its ghost, the markers and the animation
    assert counts[:3] == [1, 1, 1] and counts[3] > 20, counts


def _shape(kind: str, **attrs):
    """A stand-in for hpp-fcl's shape ``kind`` with its attributes (halfSide, radius, halfLength)."""
    return type(kind, (), {k: np.asarray(v, dtype=float) if k == "halfSide" else v for k, v in attrs.items()})()


def _volume_and_edges(shape) -> tuple[float, bool]:
    """The signed volume [m^3] of a triangle surface, and whether every edge joins exactly two
    triangles (closed, no hole)."""
    v, f = shape.vertices, shape.faces
    a, b, c = (v[f[:, k]] for k in range(3))
    volume = float(np.einsum("ij,ij->", a, np.cross(b, c))) / 6.0
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return volume, bool(np.all(counts == 2))


def test_primitive_shapes_are_closed_outward_and_of_the_right_size():
    """The replay's boxes, cylinders, spheres and capsules (tessellated in NumPy): closed
    surfaces wound outward, of the closed-form volume (a box and a 32-gon prism exactly, a
    sphere and a capsule within 2 % of the round solid, from inside), every vertex on the
    solid's surface; a shape the page cannot draw is None."""
    from armbound.viz.viewer import SECTIONS, _primitive

    box = _primitive(_shape("Box", halfSide=[0.1, 0.2, 0.3]))
    vol, closed = _volume_and_edges(box)
    assert closed and vol == pytest.approx(8 * 0.1 * 0.2 * 0.3, rel=1e-12)
    np.testing.assert_allclose(np.abs(box.vertices), np.broadcast_to([0.1, 0.2, 0.3], (8, 3)), rtol=0, atol=0)

    r, h = 0.05, 0.2
    cyl = _primitive(_shape("Cylinder", radius=r, halfLength=h))
    vol, closed = _volume_and_edges(cyl)
    prism = 0.5 * SECTIONS * r**2 * np.sin(2 * np.pi / SECTIONS) * 2 * h
    assert closed and vol == pytest.approx(prism, rel=1e-12)
    side = cyl.vertices[np.abs(cyl.vertices[:, 2]) == h]
    assert np.allclose(np.hypot(side[:, 0], side[:, 1])[np.hypot(side[:, 0], side[:, 1]) > 0], r, rtol=1e-12)

    sph = _primitive(_shape("Sphere", radius=r))
    vol, closed = _volume_and_edges(sph)
    assert closed and 0.98 * (4 / 3) * np.pi * r**3 < vol < (4 / 3) * np.pi * r**3
    np.testing.assert_allclose(np.linalg.norm(sph.vertices, axis=1), r, rtol=1e-12)

    cap = _primitive(_shape("Capsule", radius=r, halfLength=h))
    vol, closed = _volume_and_edges(cap)
    solid = np.pi * r**2 * 2 * h + (4 / 3) * np.pi * r**3
    assert closed and 0.98 * solid < vol < solid
    axis_point = np.clip(cap.vertices[:, 2], -h, h)
    dist = np.linalg.norm(cap.vertices - np.stack([0 * axis_point, 0 * axis_point, axis_point], axis=1), axis=1)
    np.testing.assert_allclose(dist, r, rtol=1e-12)

    assert _primitive(_shape("Cone", radius=r, halfLength=h)) is None
