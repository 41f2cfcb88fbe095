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
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER, as_in_a_terminal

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
def run_folder(tmp_path_factory):
    """A 2 s run of the paper's Section IV-B scenario, with its motion.html."""
    out = tmp_path_factory.mktemp("viewer") / "run"
    assert main(["run", str(PAPER["B"]), "--duration", "2", "-o", str(out), "--no-figures", "--no-progress"]) == 0
    return out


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
