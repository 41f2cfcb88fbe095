"""Watch a run while it integrates: ``armbound run --live``.

The scene is the replay's (:func:`armbound.viz.viewer.scene_commands` without its animation: the
robot's visual geometry, the translucent ghost at the reference, the end effector's reference
path, a torque marker per joint), served by the same meshcat server as ``armbound view``
(:func:`armbound.viz.viewer.start`), on a thread of its own. The simulation hands the live view
the samples it has recorded, between steps (:func:`armbound.sim.simulation.simulate`'s
``samples``); the view keeps one per ``1 / fps`` of simulated time, and the server sends the
newest of them to each page at most :data:`MAX_WALL_FPS` times per second of wall-clock time
(a page still reading the previous frame skips to a newer one). With no page open the view only
keeps the newest sample and its server does not wake, so the integration runs as fast as
without it; while a page is open,
the run is held to ``speed`` times real time (``inf``: as fast as it goes). A page that opens
(or reloads) mid-run gets the whole scene at the current pose; a page that closes is dropped
without a word. After the run the final pose stays served until Ctrl-C.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from ..errors import ViewerError
from . import viewer

if TYPE_CHECKING:
    from tornado.ioloop import PeriodicCallback

#: The most frames a page is sent per second of wall-clock time [1/s].
MAX_WALL_FPS = 60.0
#: Points of the reference path drawn at the start, at most (a long run draws a coarser path).
MAX_PATH_POINTS = 2000
#: How far [s] the paced run may fall behind the wall clock before it stops catching up (a slow
#: stretch of the integration is not followed by a burst).
MAX_LAG = 0.25


class LiveScene:
    """The live view's scene of a robot: the commands that draw it once (:attr:`commands`), and
    those that place it at a sample (:meth:`frame`).

    Args:
        robot: ``{"urdf": path, "package_dirs": [...], "locked_joints": [...]}`` as in ``metrics.json``.
        reference: ``q_d(t)`` [rad] / [m] for the path drawn at the start.
        duration: the run's simulated time [s].
        q0: the initial pose [rad] / [m] (the camera frames it and the path).
        lower, upper: the guaranteed torque bounds [N m] / [N], for the markers' colours.
        ghost: draw the reference as a translucent robot.
        fps: frames per second of simulated time (the path's sampling too).
        name: the scenario's name.
    """

    def __init__(
        self,
        robot: dict,
        reference: Callable[[float], np.ndarray],
        duration: float,
        q0: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        ghost: bool = True,
        fps: float = viewer.FPS,
        name: str = "armbound",
    ) -> None:
        viewer._import_meshcat()  # first: it quiets meshcat's import of pyzmq's deprecated loop
        from pinocchio.visualize.meshcat_visualizer import applyScalingOnHomegeneousTransform

        self._scaled = applyScalingOnHomegeneousTransform
        n_path = int(min(math.floor(duration * fps) + 1, MAX_PATH_POINTS))
        t = np.linspace(0.0, duration, max(n_path, 2))
        q_d = np.array([np.asarray(reference(float(s)), dtype=float) for s in t])
        q = q_d.copy()
        q[0] = q0
        lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        motion = viewer.Motion(t, q, q_d, np.zeros_like(q), lower, upper, robot, name)
        self.model, self.visual = viewer.robot_models(robot)
        parts = viewer._parts(self.visual)
        # the path through each sample of q_d above (one frame per sample), the markers, the
        # camera; the robot and its ghost from the replay's simplified meshes when it has them
        self.commands = viewer.scene_commands(
            motion, ghost=ghost, fps=(len(t) - 1) / duration, animate=False, visuals=parts is None
        )
        if parts is not None:
            self.commands = _visual_commands(self.visual, viewer.simplified(parts), ghost) + self.commands
        self.data = self.model.createData()
        self.gdata = pin.GeometryData(self.visual)
        self.layers = ["robot", "reference"] if ghost else ["robot"]
        self.names = [g.name for g in self.visual.geometryObjects]
        # meshcat's own meshes are scaled by their transform; the simplified ones have it applied
        self.scales = [
            np.asarray(g.meshScale, dtype=float) if parts is None else np.ones(3) for g in self.visual.geometryObjects
        ]
        self.joints = [self.model.names[j] for j in range(1, self.model.njoints)]
        self.bound = np.maximum(np.abs(lower), np.abs(upper))
        self.commands += self.frame(q[0], q_d[0], np.zeros(len(q0)))  # the pose at the start

    def frame(self, q: np.ndarray, q_d: np.ndarray, mu: np.ndarray) -> list[tuple[str, str, bytes]]:
        """The commands that put the robot at ``q``, its ghost at ``q_d`` [rad] / [m] and colour
        each joint's marker by ``|mu| / bound`` (:func:`armbound.viz.viewer.torque_color`):
        ``(type, path, msgpack bytes)`` each."""
        import umsgpack

        model, data, visual, gdata = self.model, self.data, self.visual, self.gdata
        if len(q) != model.nq or len(q_d) != model.nq or len(mu) != model.nq:
            raise ViewerError(f"the live view draws {model.nq} joints; got a sample of {len(q)}")
        out: list[tuple[str, str, bytes]] = []

        def put(kind: str, path: str, **fields) -> None:
            out.append((kind, path, umsgpack.packb({"type": kind, "path": path, **fields})))

        for layer, pose in zip(self.layers, (q, q_d)):
            pin.forwardKinematics(model, data, np.asarray(pose, dtype=float))
            pin.updateGeometryPlacements(model, data, visual, gdata)
            for gid, name in enumerate(self.names):
                T = self._scaled(gdata.oMg[gid].homogeneous, self.scales[gid])
                put("set_transform", f"/meshcat/{layer}/visuals/{name}", matrix=T.T.reshape(-1).tolist())
            if layer != "robot":
                continue
            for j, name in enumerate(self.joints, start=1):
                put("set_transform", f"/meshcat/torque/{name}", matrix=data.oMi[j].homogeneous.T.reshape(-1).tolist())
                b = self.bound[j - 1]
                ratio = abs(float(mu[j - 1])) / b if b > 0 else 0.0
                rgba = [*viewer.torque_color(ratio), 1.0]
                put("set_property", f"/meshcat/torque/{name}/<object>", property="color", value=rgba)
        return out


def _visual_commands(visual: pin.GeometryModel, parts: list, ghost: bool) -> list[tuple[str, str, bytes]]:
    """meshcat's ``set_object`` of each visual of the robot (and of its ghost) as the replay page
    draws them (:func:`armbound.viz.viewer.replay_scene`): its simplified triangles, its colours,
    flat shading on both sides, no normals."""
    import meshcat.geometry as mg
    import umsgpack

    out = []
    for root in ("robot", "reference") if ghost else ("robot",):
        for g, p in zip(visual.geometryObjects, parts):
            path = f"/meshcat/{root}/visuals/{g.name}"
            attrs = {"position": mg.pack_numpy_array(np.asarray(p.vertices, dtype=np.float32).T)}
            if root == "reference":
                rgb, opacity, vertex_colors = viewer.GHOST_RGBA[:3], viewer.GHOST_RGBA[3], False
            else:
                vertex_colors = p.colors is not None
                rgb, opacity = ((1.0, 1.0, 1.0) if vertex_colors else p.rgb), p.opacity
                if vertex_colors:
                    attrs["color"] = mg.pack_numpy_array(np.asarray(p.colors, dtype=np.float32).T)
            index = mg.pack_numpy_array(np.asarray(p.faces, dtype=np.uint32).T)
            command = {
                "type": "set_object",
                "path": path,
                "object": {
                    "metadata": {"version": 4.5, "type": "Object"},
                    "geometries": [
                        {"uuid": f"{path}/g", "type": "BufferGeometry", "data": {"attributes": attrs, "index": index}}
                    ],
                    "materials": [
                        {
                            "uuid": f"{path}/m",
                            "type": "MeshPhongMaterial",
                            "color": viewer._hex(rgb),
                            "vertexColors": vertex_colors,
                            "transparent": opacity < 1.0,
                            "opacity": float(opacity),
                            "flatShading": True,
                            "side": 2,
                        }
                    ],
                    "object": {"uuid": f"{path}/o", "type": "Mesh", "geometry": f"{path}/g", "material": f"{path}/m"},
                },
            }
            out.append(("set_object", path, umsgpack.packb(command)))
    return out


def _live_bridge_class():
    """The server of :func:`armbound.viz.viewer.bridge_class` for a live view: no meshcat command
    port (the run draws in-process), a page that connects gets the scene at the newest pose, and
    the web server is kept so that :meth:`LiveView.close` can shut it."""
    from meshcat.servers.tree import walk

    base = viewer.bridge_class()

    class _LiveBridge(base):
        live: LiveView | None = None

        def make_app(self):
            app = super().make_app()
            listen = app.listen
            self.servers = []

            def kept(p, **kw):
                server = listen(p, **kw)
                self.servers.append(server)
                return server

            app.listen = kept
            return app

        def setup_zmq(self, url):
            return None, None, None

        def send_scene(self, websocket):
            live = self.live
            if live is not None:
                live._update_tree()
                live._ticking(True)
            future = None
            for node in walk(self.tree):
                for data in [node.object, *node.properties, node.transform, node.animation]:
                    if data is not None:
                        future = viewer._send(websocket, data)
                        if future is None:
                            return
            websocket.armbound_seq = live._built if live is not None else -1
            websocket.armbound_last = future

    return _LiveBridge


class LiveView:
    """A meshcat server on its own thread that shows a run as it integrates.

    Args:
        scene: the :class:`LiveScene` to draw.
        host, port: where the web page is served (port None: the first free one from 7000).
        fps: frames per second of simulated time [1/s].
        speed: while a page is open, the run is held to ``speed`` times real time (``inf``: not
            held); with no page it is never held.
    """

    def __init__(
        self,
        scene: LiveScene,
        host: str = "127.0.0.1",
        port: int | None = None,
        fps: float = viewer.FPS,
        speed: float = 1.0,
    ) -> None:
        if not (fps > 0 and math.isfinite(fps)):
            raise ViewerError(f"fps must be > 0, got {fps!r}")
        if not speed > 0:
            raise ViewerError(f"speed must be > 0, got {speed!r}")
        self.scene, self.host, self.port = scene, host, port
        self.fps, self.speed = float(fps), float(speed)
        self.url = ""
        self.published = 0  #: frames handed to the server (at most one per 1 / fps of simulated time, and the last)
        self.sent = 0  #: frames the server has sent to pages
        self._lock = threading.Lock()
        self._pending: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._seq = 0  # frames published
        self._built = 0  # the frame the scene tree holds
        self._messages: list[tuple[str, str, bytes]] = []
        self._next = 0.0  # the simulated time [s] of the next frame
        self._anchor: tuple[float, float] | None = None  # (wall, simulated) times where pacing started
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._ticks: PeriodicCallback | None = None
        self.bridge = None

    # the server's thread

    def start(self) -> str:
        """Start serving; returns the page's URL. Raises :class:`ViewerError` when the server
        cannot listen (a busy port, an address not of this machine)."""
        self._thread = threading.Thread(target=self._serve, name="armbound-live", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            self._thread.join()
            raise self._error
        return self.url

    def _serve(self) -> None:
        import asyncio

        from tornado.ioloop import PeriodicCallback

        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            bridge = viewer.start(self.scene.commands, self.host, self.port, kind=_live_bridge_class())
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            self._error = exc
            self._ready.set()
            loop.close()
            return
        bridge.live = self
        self.bridge = bridge
        self.url = bridge.web_url
        self._ticks = PeriodicCallback(self._tick, 1000.0 / MAX_WALL_FPS)  # while a page is open
        self._ready.set()
        try:
            bridge.run()
        finally:
            for server in bridge.servers:
                server.stop()
            bridge.ioloop.close(all_fds=True)

    def _pages(self) -> list:
        bridge = self.bridge
        return list(bridge.websocket_pool) if bridge is not None else []

    def _update_tree(self) -> None:
        """Bring the server's scene to the newest frame (on the server's thread)."""
        from meshcat.servers.tree import find_node

        with self._lock:
            frame, seq = self._pending, self._seq
        if frame is None or seq == self._built:
            return
        self._messages = self.scene.frame(*frame[1:])
        assert self.bridge is not None
        for kind, path, data in self._messages:
            node = find_node(self.bridge.tree, [p for p in path.split("/") if p])
            if kind == "set_transform":
                node.transform = data
            else:  # the marker's colour: the one property of its node
                node.properties = [data]
        self._built = seq

    def _ticking(self, on: bool) -> None:
        """Start or stop :meth:`_tick` (on the server's thread): with no page open the server
        does not wake up at all."""
        ticks = self._ticks
        if ticks is None or ticks.is_running() == on:
            return
        if on:
            ticks.start()
        else:
            ticks.stop()

    def _tick(self) -> None:
        """Send the newest frame to each page that has not had it and has read the last one."""
        pages = self._pages()
        if not pages:
            self._ticking(False)
            return
        self._update_tree()
        seq = self._built
        for page in pages:
            if getattr(page, "armbound_seq", -1) == seq:
                continue
            last = getattr(page, "armbound_last", None)
            if last is not None and not last.done():
                continue  # still reading: it gets a newer frame once it has caught up
            future = None
            for _, _, data in self._messages:
                future = viewer._send(page, data)
                if future is None:
                    break
            page.armbound_seq, page.armbound_last = seq, future
            self.sent += 1

    # the simulation's thread

    def watched(self) -> bool:
        """Whether a page is open."""
        bridge = self.bridge
        return bridge is not None and len(bridge.websocket_pool) > 0

    def samples(self, t: np.ndarray, q: np.ndarray, q_d: np.ndarray, mu: np.ndarray) -> float | None:
        """The samples recorded since the last call (:func:`armbound.sim.simulation.simulate`):
        the newest becomes the frame when it reaches the next frame's time; then, while a page
        is open, wait until the wall clock catches up with ``speed``. Returns the simulated time
        [s] of the next call it needs: the next frame's, or (paced, a page open) the next step's."""
        if t[-1] >= self._next:
            self._publish(float(t[-1]), q[-1], q_d[-1], mu[-1])
            self._next = (math.floor(t[-1] * self.fps + 1e-9) + 1.0) / self.fps
        if math.isfinite(self.speed):
            self._pace(float(t[-1]))
            if self.watched():
                return None
        return self._next

    def finish(self, t: float, q: np.ndarray, q_d: np.ndarray, mu: np.ndarray) -> None:
        """The run's last sample: the pose the page keeps."""
        self._publish(float(t), q, q_d, mu)

    def _publish(self, t: float, q, q_d, mu) -> None:
        frame = (t, np.array(q, dtype=float), np.array(q_d, dtype=float), np.array(mu, dtype=float))
        with self._lock:
            self._pending = frame
            self._seq += 1
        self.published += 1

    def _pace(self, t: float) -> None:
        if not self.watched():
            self._anchor = None
            return
        now = time.perf_counter()
        if self._anchor is None:
            self._anchor = (now, t)
            return
        target = self._anchor[0] + (t - self._anchor[1]) / self.speed
        if now - target > MAX_LAG:  # behind the wall clock: carry on from here, no burst
            self._anchor = (now, t)
            return
        while target > now:
            time.sleep(min(target - now, 0.05))
            if not self.watched():
                self._anchor = None
                return
            now = time.perf_counter()

    def wait(self) -> None:
        """Serve until Ctrl-C (SIGTERM or SIGHUP too), then stop."""
        try:
            while self._thread is not None and self._thread.is_alive():
                self._thread.join(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()

    def close(self) -> None:
        """Stop the server and free its port."""
        bridge, thread = self.bridge, self._thread
        if bridge is not None and thread is not None and thread.is_alive():
            bridge.ioloop.add_callback(bridge.ioloop.stop)
            thread.join(10.0)
