"""Watch a run in the browser: a meshcat scene of the arm replaying its motion.

The scene holds the robot's visual geometry from its URDF (example-robot-data's meshes for the
standard robots), a translucent ghost of the robot at the reference q_d, the end effector's
reference path as a line, and one marker per joint coloured by how close its torque is to its
bound (green at 0, red at the bound). One meshcat animation replays the run in real time (or at
``speed`` times real time), with meshcat's own play, pause and scrub controls.

The scene is built once as a list of meshcat commands. :func:`standalone_html` embeds them with
meshcat's viewer script in one offline page (``motion.html``), and :func:`serve` hands them to a
meshcat server that listens on 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import base64
import errno
import json
import socket
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import ViewerError

#: Frames per second of simulated time in the animation [1/s].
FPS = 30.0
#: The ghost's colour (RGBA) and the reference path's colour (RGB hex).
GHOST_RGBA = (0.30, 0.60, 1.00, 0.30)
PATH_COLOR = 0x22AA44
#: Radius of the torque markers at the joints [m], relative to the arm's size.
MARKER_SCALE = 0.04


@dataclass
class Motion:
    """What a replay needs, read from a run folder or taken from a finished run.

    Attributes:
        t: sample times [s], ``(N,)``.
        q, q_d: joint positions and the reference [rad] / [m], ``(N, n)``.
        mu: applied torques [N m] / [N], ``(N, n)``.
        lower, upper: the guaranteed torque bounds [N m] / [N], ``(n,)``.
        robot: ``{"urdf": path, "package_dirs": [...], "locked_joints": [...]}``.
        name: the scenario's name, for the page title.
    """

    t: np.ndarray
    q: np.ndarray
    q_d: np.ndarray
    mu: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    robot: dict
    name: str = "armbound"

    @classmethod
    def from_folder(cls, folder: str | Path) -> Motion:
        """Read ``timeseries.npz`` and ``metrics.json`` of a run folder, checked as a gains file is:
        each file a regular file within its size cap, each key of the type and shape a run writes,
        the time series finite and increasing, the URDF's hash the one the run recorded, and only
        the package folders armbound itself gives that URDF (:func:`_robot_of`)."""
        from ..control.netfile import read_npz
        from ..io.inputs import read_input, why

        folder = Path(folder)
        if not folder.is_dir():
            raise ViewerError(f"{folder}: not a run folder (no such directory)")
        for f in ("timeseries.npz", "metrics.json"):
            if not (folder / f).exists():
                raise ViewerError(f"{folder}: not a run folder (no {f})")
        mpath = folder / "metrics.json"
        try:
            metrics = json.loads(read_input(mpath, "metrics").decode("utf-8"))
        except OSError as exc:
            raise ViewerError(f"{mpath}: {why(exc)}") from None
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise ViewerError(f"{mpath}: cannot read it as JSON ({_why(exc)})") from None
        if not isinstance(metrics, dict):
            raise ViewerError(f"{mpath}: not a run's metrics (a JSON {type(metrics).__name__})")
        robot = _robot_of(metrics, mpath)
        name = metrics.get("scenario", folder.name)
        if not isinstance(name, str) or len(name) > 200:
            raise ViewerError(f"{mpath}: scenario = {_short(name)}: not a scenario's name")
        tpath = folder / "timeseries.npz"
        keys = ("t", "q", "q_d", "mu", "torque_lower", "torque_upper")

        class _Bad(Exception):
            pass

        try:
            raw = read_input(tpath, "timeseries")
            found = read_npz(raw, {k: "fiu" for k in keys}, max_bytes=2**30, error=_Bad)
        except OSError as exc:
            raise ViewerError(f"{tpath}: {why(exc)}") from None
        except _Bad as exc:
            raise ViewerError(f"{tpath}: cannot read it ({exc})") from None
        missing = [k for k in keys if k not in found]
        if missing:
            raise ViewerError(f"{tpath}: {missing[0]} missing: not a run's time series")
        arrays = {k: np.asarray(found[k], dtype=float) for k in keys}
        t = arrays["t"]
        if t.ndim != 1 or len(t) == 0:
            raise ViewerError(f"{tpath}: t: the run has no samples")
        n = arrays["torque_lower"].shape[0] if arrays["torque_lower"].ndim == 1 else -1
        if not 1 <= n <= 64:
            raise ViewerError(
                f"{tpath}: torque_lower: shape {arrays['torque_lower'].shape}, expected one bound per joint"
            )
        for k in ("q", "q_d", "mu"):
            if arrays[k].shape != (len(t), n):
                raise ViewerError(
                    f"{tpath}: {k}: shape {arrays[k].shape}, expected ({len(t)}, {n}): not a run's time series"
                )
        if arrays["torque_upper"].shape != (n,):
            raise ViewerError(f"{tpath}: torque_upper: shape {arrays['torque_upper'].shape}, expected ({n},)")
        for k in keys:
            if not np.all(np.isfinite(arrays[k])):
                raise ViewerError(f"{tpath}: {k}: not finite: not a run's time series")
        if len(t) > 1 and np.any(np.diff(t) < 0):
            raise ViewerError(f"{tpath}: t: does not increase: not a run's time series")
        frames = (t[-1] - t[0]) * FPS
        if frames > MAX_FRAMES:
            raise ViewerError(
                f"{tpath}: t spans {t[-1] - t[0]:.3g} s, {frames:.3g} frames at {FPS:g} fps; "
                f"the replay holds at most {MAX_FRAMES}"
            )
        return cls(
            arrays["t"],
            arrays["q"],
            arrays["q_d"],
            arrays["mu"],
            arrays["torque_lower"],
            arrays["torque_upper"],
            robot,
            name,
        )


#: The most animation frames a replay holds (a day at 30 fps is 2.6e6).
MAX_FRAMES = 3_000_000


def _short(value, limit: int = 80) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _robot_of(metrics: dict, mpath: Path) -> dict:
    """The robot a run folder's ``metrics.json`` names, checked: ``robot_model.urdf`` an absolute
    path to the URDF whose SHA-256 the run recorded (``inputs``, when the run recorded it),
    ``locked_joints`` a list of names; ``package_dirs`` is not trusted: only the package folder
    armbound gives an example-robot-data URDF is kept."""
    import hashlib

    from ..io.inputs import read_input, why
    from ..sim.robots import package_dirs_of

    robot = metrics.get("robot_model")
    if not robot:
        raise ViewerError(
            f"{mpath}: robot_model: missing; the run's robot was not loaded from a URDF, so there is nothing to draw"
        )
    if not isinstance(robot, dict) or not isinstance(robot.get("urdf"), str):
        raise ViewerError(f"{mpath}: robot_model = {_short(robot)}: not a robot description")
    text = robot["urdf"]
    if not text or len(text) > 4096 or any(ord(c) < 32 for c in text) or not Path(text).is_absolute():
        raise ViewerError(f"{mpath}: robot_model.urdf = {_short(text)}: not the absolute path of a URDF")
    locked = robot.get("locked_joints", [])
    if not (isinstance(locked, list) and len(locked) <= 256 and all(isinstance(j, str) and j for j in locked)):
        raise ViewerError(f"{mpath}: robot_model.locked_joints = {_short(locked)}: not a list of joint names")
    dirs = robot.get("package_dirs", [])
    if not (isinstance(dirs, list) and all(isinstance(d, str) for d in dirs)):
        raise ViewerError(f"{mpath}: robot_model.package_dirs = {_short(dirs)}: not a list of folders")
    urdf = Path(text)
    inputs = metrics.get("inputs")
    if inputs is not None:
        if not (isinstance(inputs, list) and all(isinstance(r, dict) for r in inputs)):
            raise ViewerError(f"{mpath}: inputs = {_short(inputs)}: not a list of the run's input files")
        expected = next((r.get("sha256") for r in inputs if r.get("role") == "urdf" and r.get("path") == text), None)
        if expected is not None:
            try:
                data = read_input(urdf, "urdf")
            except OSError as exc:
                raise ViewerError(f"{urdf}: the run's URDF: {why(exc)}") from None
            if hashlib.sha256(data).hexdigest() != expected:
                raise ViewerError(
                    f"{urdf}: the run's URDF has changed since the run (its SHA-256 is not the one in {mpath.name})"
                )
    trusted = [str(d) for d in package_dirs_of(urdf)]
    return {"urdf": text, "package_dirs": [d for d in dirs if d in trusted], "locked_joints": list(locked)}


def _import_meshcat():
    """Import meshcat, whose server module imports pyzmq's deprecated ``zmq.eventloop.ioloop``
    (a DeprecationWarning that is meshcat's, not the user's)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"zmq\..*")
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=r".*zmq\.eventloop.*")
        import meshcat
        import meshcat.servers.zmqserver  # noqa: F401
        from pinocchio.visualize import MeshcatVisualizer  # noqa: F401
    return meshcat


class _CommandLog:
    """A meshcat window that keeps the commands instead of sending them anywhere."""

    def __init__(self) -> None:
        self.commands: list[tuple[str, str, bytes]] = []

    def send(self, command) -> None:
        import umsgpack

        data = command.lower()
        self.commands.append((data["type"], data["path"], umsgpack.packb(data)))


#: The mesh Pinocchio reads in place of each of the robot's (one triangle).
_STAND_IN_STL = (
    "solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid s\n"
)


def robot_models(robot: dict) -> tuple[pin.Model, pin.GeometryModel]:
    """The kinematic model and the visual geometry of a run's robot (joints locked as in the run).

    Each mesh name in the URDF is resolved by :func:`armbound.sim.meshes.resolve` (inside the URDF's
    folder or a known package root, or an error), and Pinocchio is handed the URDF with those
    files written in, so that it reads exactly the files that were checked."""
    import xml.etree.ElementTree as ET

    from ..io.inputs import read_input, why
    from ..sim.meshes import MeshError, resolve

    urdf = Path(robot["urdf"])
    if not urdf.exists():
        raise ViewerError(f"{urdf}: the run's URDF is gone (no such file)")
    package_dirs = [str(d) for d in robot.get("package_dirs", []) if isinstance(d, str)]
    try:
        root = ET.fromstring(read_input(urdf, "urdf"))
    except OSError as exc:
        raise ViewerError(f"{urdf}: the run's URDF: {why(exc)}") from None
    except ET.ParseError as exc:
        raise ViewerError(f"{urdf}: cannot read the URDF ({_why(exc)})") from None
    if root.tag != "robot":
        raise ViewerError(f"{urdf}: not a URDF (its root element is <{_short(root.tag, 40)}>)")
    import tempfile

    from ..sim.plant import pinocchio_urdf, unbound_continuous

    # Pinocchio is handed a one-triangle stand-in for each mesh (it would read and index every
    # mesh for collision checks the replay never makes); each geometry then gets its checked file
    # back as meshPath, which the replay decodes itself (armbound.sim.meshes.decode).
    with tempfile.TemporaryDirectory(prefix="armbound-visual-") as tmp:
        stand_ins: dict[str, str] = {}
        try:
            for mesh in root.iter("mesh"):
                filename = mesh.get("filename")
                if filename:
                    real = str(resolve(filename, urdf, package_dirs))
                    if real not in stand_ins.values():
                        stand_in = Path(tmp, f"mesh{len(stand_ins)}.stl")
                        stand_in.write_text(_STAND_IN_STL, encoding="ascii")
                        stand_ins[str(stand_in)] = real
                    mesh.set("filename", next(k for k, v in stand_ins.items() if v == real))
        except MeshError as exc:
            raise ViewerError(f"{urdf}: {exc}") from None
        xml, continuous = pinocchio_urdf(root)  # one angle per continuous joint, as in the run
        try:
            model = pin.buildModelFromXML(xml)
            visual = pin.buildGeomFromUrdfString(model, xml, pin.GeometryType.VISUAL)
            unbound_continuous(model, continuous)
        except (ValueError, RuntimeError) as exc:  # a URDF Pinocchio cannot read
            raise ViewerError(f"{urdf}: cannot load the visual geometry: {' '.join(str(exc).split())}") from None
    for g in visual.geometryObjects:
        if g.meshPath in stand_ins:
            g.meshPath = stand_ins[g.meshPath]
    locked = list(robot.get("locked_joints", []))
    if locked:
        unknown = [name for name in locked if not model.existJointName(name)]
        if unknown:
            raise ViewerError(f"{urdf}: has no joint {_short(unknown[0], 60)} (locked_joints of the run)")
        ids = [model.getJointId(name) for name in locked]
        q_ref = np.clip(pin.neutral(model), model.lowerPositionLimit, model.upperPositionLimit)
        model, visual = pin.buildReducedModel(model, visual, ids, q_ref)
    return model, visual


def _decoded_visualizer():
    """Pinocchio's MeshcatVisualizer, drawing each mesh from its decoded geometry
    (:func:`armbound.sim.meshes.decode`) instead of sending the file's bytes to the page."""
    import meshcat.geometry as mg
    from pinocchio.visualize import MeshcatVisualizer

    from ..sim.meshes import MeshError, decode

    class _Geometry(mg.Geometry):
        """A triangle mesh with vertex normals and, when it has them, vertex colours."""

        def __init__(self, mesh) -> None:
            super().__init__()
            self.mesh = mesh

        def lower(self, object_data):
            m = self.mesh
            attrs = {"position": mg.pack_numpy_array(m.vertices.T), "normal": mg.pack_numpy_array(m.normals.T)}
            if m.colors is not None:
                attrs["color"] = mg.pack_numpy_array(m.colors.T)
            return {
                "uuid": self.uuid,
                "type": "BufferGeometry",
                "data": {"attributes": attrs, "index": mg.pack_numpy_array(m.faces.T)},
            }

    class _Visualizer(MeshcatVisualizer):
        cache: dict = {}
        #: The first mesh that could not be decoded (Pinocchio turns the error into a warning).
        failed: str | None = None

        def loadMeshFromFile(self, geometry_object):
            path = Path(geometry_object.meshPath)
            mesh = self.cache.get(path)
            if mesh is None:
                try:
                    mesh = self.cache[path] = decode(path)
                except MeshError as exc:
                    self.failed = self.failed or str(exc)
                    raise
            rgba = np.asarray(geometry_object.meshColor, dtype=float)
            ghost = geometry_object.overrideMaterial
            if ghost or mesh.colors is None:
                # the URDF's colour (or the ghost's), unless the file gives the mesh one colour
                rgb = rgba[:3] if ghost or mesh.color is None or _has_urdf_color(geometry_object) else mesh.color
                material = mg.MeshPhongMaterial(color=_hex(rgb))
            else:
                material = mg.MeshPhongMaterial(color=0xFFFFFF, vertexColors=True)
            if rgba[3] < 1.0:
                material.transparent, material.opacity = True, float(rgba[3])
            return mg.Mesh(_Geometry(mesh), material)

    return _Visualizer


_DEFAULT_MESH_COLOR = (0.9, 0.9, 0.9, 1.0)  # Pinocchio's colour for a visual without a <material>


def _has_urdf_color(geometry_object) -> bool:
    return not np.allclose(np.asarray(geometry_object.meshColor, dtype=float), _DEFAULT_MESH_COLOR)


def _hex(rgb) -> int:
    r, g, b = (int(round(255 * float(np.clip(c, 0.0, 1.0)))) for c in rgb[:3])
    return (r << 16) | (g << 8) | b


def _frame_indices(t: np.ndarray, fps: float) -> np.ndarray:
    """Sample indices nearest to the times 0, 1/fps, 2/fps, ... [s] within the run."""
    times = np.arange(t[0], t[-1] + 0.5 / fps, 1.0 / fps)
    idx = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
    return idx


def torque_color(ratio: float) -> list[float]:
    """RGB in [0, 1] for ``|mu| / bound`` in [0, 1]: green, through yellow, to red at the bound."""
    r = float(np.clip(ratio, 0.0, 1.0))
    return [min(1.0, 2.0 * r), min(1.0, 2.0 * (1.0 - r)), 0.1]


def scene_commands(
    motion: Motion,
    speed: float = 1.0,
    ghost: bool = True,
    path: bool = True,
    torque: bool = True,
    fps: float = FPS,
    repetitions: int = 1000,
    animate: bool = True,
    visuals: bool = True,
) -> list[tuple[str, str, bytes]]:
    """The meshcat commands that draw and animate ``motion`` (``speed``: playback rate, 1 = real
    time). Returns ``(type, path, msgpack bytes)`` per command. ``animate=False``: the scene
    alone (the robot, its ghost, the path of ``motion.q_d``, the markers and the camera), for a
    caller that places the robot itself (:mod:`armbound.viz.live`); ``visuals=False`` (with
    ``animate=False``): without the robot and its ghost, for a caller that draws them itself."""
    if animate and not visuals:
        raise ValueError("an animation needs the visuals")
    meshcat = _import_meshcat()
    import meshcat.geometry as mg
    from meshcat.animation import Animation
    from pinocchio.visualize.meshcat_visualizer import applyScalingOnHomegeneousTransform

    if not (np.isfinite(speed) and speed > 0):
        raise ViewerError(f"speed must be > 0, got {speed!r}")
    model, visual = robot_models(motion.robot)
    if model.nq != motion.q.shape[1]:
        raise ViewerError(f"{motion.robot['urdf']}: the model has {model.nq} joints, the run {motion.q.shape[1]}")
    log = _CommandLog()
    vis = meshcat.Visualizer(window=log)
    layers = [("robot", visual, motion.q)]
    if ghost:
        ghost_visual = visual.copy()
        for g in ghost_visual.geometryObjects:
            g.meshColor = np.array(GHOST_RGBA)
            g.overrideMaterial = True
        layers.append(("reference", ghost_visual, motion.q_d))
    drawn = []
    MeshcatVisualizer = _decoded_visualizer()
    for root, geom, qs in layers if visuals else []:
        viz = MeshcatVisualizer(model, visual_model=geom)
        viz.initViewer(viewer=vis)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Pinocchio's report of a failed mesh
            viz.loadViewerModel(rootNodeName=root)
        if viz.failed:
            raise ViewerError(viz.failed)
        drawn.append((viz, geom, pin.GeometryData(geom), qs))

    data = model.createData()
    frames = _frame_indices(motion.t, fps)
    reach = 0.0
    tip = model.nframes - 1  # the last frame of the chain: the end effector
    if path:
        tips = []
        for qd in motion.q_d[frames]:
            pin.framesForwardKinematics(model, data, qd)
            tips.append(data.oMf[tip].translation.copy())
        pts = np.array(tips)
        reach = float(np.max(np.linalg.norm(pts, axis=1))) if len(pts) else 0.0
        vis["reference_path"].set_object(
            mg.Line(mg.PointsGeometry(pts.T.astype(np.float32)), mg.LineBasicMaterial(color=PATH_COLOR, linewidth=3))
        )
    bound = np.maximum(np.abs(motion.lower), np.abs(motion.upper))
    radius = MARKER_SCALE * max(reach, 0.5)
    if torque:
        for j in range(1, model.njoints):
            vis[f"torque/{model.names[j]}"].set_object(mg.Sphere(radius), mg.MeshLambertMaterial(color=0x00FF00))

    anim = Animation(default_framerate=fps * speed)
    for k, i in enumerate(frames if animate else []):
        with anim.at_frame(vis, k) as frame:
            for layer, (viz, geom, gdata, qs) in enumerate(drawn):
                pin.forwardKinematics(model, data, qs[i])
                pin.updateGeometryPlacements(model, data, geom, gdata)
                for gid, obj in enumerate(geom.geometryObjects):
                    T = applyScalingOnHomegeneousTransform(gdata.oMg[gid].homogeneous, obj.meshScale)
                    frame[viz.getViewerNodeName(obj, pin.GeometryType.VISUAL)].set_transform(T)
                if layer > 0 or not torque:
                    continue
                # the markers sit on the robot's joints, placed by the kinematics just computed
                for j in range(1, model.njoints):
                    node = frame[f"torque/{model.names[j]}"]
                    node.set_transform(data.oMi[j].homogeneous)
                    ratio = abs(motion.mu[i, j - 1]) / bound[j - 1] if bound[j - 1] > 0 else 0.0
                    node["<object>"].set_property("material.color", "color", torque_color(ratio))
    if animate:
        vis.set_animation(anim, play=True, repetitions=repetitions)
    pin.framesForwardKinematics(model, data, motion.q[0])
    gdata = drawn[0][2] if drawn else pin.GeometryData(visual)
    pin.updateGeometryPlacements(model, data, visual, gdata)
    seen = [data.oMf[k].translation for k in range(model.nframes)]
    seen += [gdata.oMg[k].translation for k in range(len(visual.geometryObjects))]
    _frame_camera(vis, np.array(seen + ([*pts] if path else [])))
    return log.commands


#: The most triangles the replay page draws of the robot (its ghost shares the geometry): finer
#: meshes are simplified by vertex clustering (:func:`_clustered`) on one grid for the whole
#: robot, so a page of a mesh robot stays a few MB and draws fast in a software renderer.
MAX_FACES = 60_000


@dataclass
class _Part:
    """One visual of the robot as the replay page draws it: vertices [m] (the URDF's scale
    applied), triangles, per-vertex RGB in [0, 1] or None, and the material's RGB and opacity."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None
    rgb: tuple[float, float, float]
    opacity: float


#: Sections around the axis of a drawn cylinder, capsule or sphere, and rings from pole to pole
#: of a sphere (a capsule's two halves share them).
SECTIONS, RINGS = 32, 16


@dataclass(frozen=True)
class _Shape:
    """A tessellated URDF shape: vertices [m] and triangles (outward winding)."""

    vertices: np.ndarray
    faces: np.ndarray


def _outward(vertices: np.ndarray, faces: np.ndarray) -> _Shape:
    """``faces`` wound so that the closed surface's signed volume is positive (normals out)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    if float(np.einsum("ij,ij->", a, np.cross(b, c))) < 0.0:
        faces = faces[:, ::-1]
    return _Shape(vertices, np.ascontiguousarray(faces, dtype=np.int64))


def _revolve(profile: np.ndarray, sections: int = SECTIONS) -> _Shape:
    """The surface swept by ``profile`` (rows (r, z) [m], from one pole on the axis, r = 0, to the
    other) about the z axis: a ring of ``sections`` vertices per profile point, one vertex per
    pole, two triangles per quad and one per quad at a pole."""
    r, z = profile[:, 0], profile[:, 1]
    angle = 2.0 * np.pi * np.arange(sections) / sections
    inner = np.arange(1, len(profile) - 1)
    ring = np.stack(
        [np.outer(r[inner], np.cos(angle)), np.outer(r[inner], np.sin(angle)), np.repeat(z[inner, None], sections, 1)],
        axis=-1,
    ).reshape(-1, 3)
    vertices = np.vstack([[0.0, 0.0, z[0]], ring, [0.0, 0.0, z[-1]]])
    top = len(vertices) - 1
    j = np.arange(sections)
    nxt = (j + 1) % sections
    faces = [np.stack([np.zeros(sections, np.int64), 1 + nxt, 1 + j], axis=1)]  # the first pole's fan
    for k in range(len(inner) - 1):
        lo, hi = 1 + k * sections, 1 + (k + 1) * sections
        faces += [np.stack([lo + j, lo + nxt, hi + nxt], axis=1), np.stack([lo + j, hi + nxt, hi + j], axis=1)]
    last = 1 + (len(inner) - 1) * sections
    faces.append(np.stack([np.full(sections, top), last + j, last + nxt], axis=1))  # the other pole's fan
    return _outward(vertices, np.vstack(faces))


def _box(half: np.ndarray) -> _Shape:
    """A box of half-sides ``half`` [m], centred: 8 vertices, 12 triangles."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * half
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], dtype=np.int64)
    # each quad is wound outward (the volume test checks it); _outward would flip them all if not
    return _outward(corners, faces)


def _primitive(geometry) -> _Shape | None:
    """A URDF box, cylinder, sphere or capsule (hpp-fcl's shapes, centred, along z), tessellated
    in NumPy (no mesh library is imported for a robot drawn with shapes), or None for another
    shape."""
    kind = type(geometry).__name__
    if kind == "Box":
        return _box(np.asarray(geometry.halfSide, dtype=float))
    if kind == "Sphere":
        r = float(geometry.radius)
        polar = np.linspace(0.0, np.pi, RINGS + 1)
        return _revolve(np.stack([r * np.sin(polar), -r * np.cos(polar)], axis=1))
    if kind == "Cylinder":
        r, h = float(geometry.radius), float(geometry.halfLength)
        return _revolve(np.array([[0.0, -h], [r, -h], [r, h], [0.0, h]]))
    if kind == "Capsule":
        r, h = float(geometry.radius), float(geometry.halfLength)
        polar = np.linspace(0.0, 0.5 * np.pi, RINGS // 2 + 1)
        bottom = np.stack([r * np.sin(polar), -h - r * np.cos(polar)], axis=1)
        top = np.stack([r * np.sin(polar[::-1]), h + r * np.cos(polar[::-1])], axis=1)
        return _revolve(np.vstack([bottom, top]))
    return None


def _parts(visual: pin.GeometryModel) -> list[_Part] | None:
    """The robot's visuals as :class:`_Part` (None when one is a shape the page cannot draw)."""
    from ..sim.meshes import MeshError, decode

    parts = []
    for g in visual.geometryObjects:
        rgba = np.asarray(g.meshColor, dtype=float)
        path = str(getattr(g, "meshPath", "") or "")
        scale = np.asarray(g.meshScale, dtype=float)
        colors = None
        if path and Path(path).suffix.lower().lstrip(".") in ("dae", "obj", "stl", "ply", "glb"):
            try:
                mesh = decode(Path(path))
            except MeshError as exc:
                raise ViewerError(str(exc)) from None
            vertices, faces = mesh.vertices.astype(float) * scale, mesh.faces.astype(np.int64)
            # the URDF's colour, unless the file gives the mesh one colour (as meshcat draws it)
            rgb = rgba[:3] if mesh.color is None or _has_urdf_color(g) else np.asarray(mesh.color, dtype=float)
            if mesh.colors is not None:
                colors = np.asarray(mesh.colors, dtype=float)
        else:
            shape = _primitive(g.geometry)
            if shape is None:
                return None
            vertices, faces, rgb = np.asarray(shape.vertices, dtype=float), np.asarray(shape.faces, np.int64), rgba[:3]
        parts.append(_Part(vertices, faces, colors, (float(rgb[0]), float(rgb[1]), float(rgb[2])), float(rgba[3])))
    return parts


def _area(p: _Part) -> float:
    v = p.vertices
    return 0.5 * float(
        np.linalg.norm(np.cross(v[p.faces[:, 1]] - v[p.faces[:, 0]], v[p.faces[:, 2]] - v[p.faces[:, 0]]), axis=1).sum()
    )


def _clustered(p: _Part, cell: float) -> _Part:
    """``p`` simplified by vertex clustering: the vertices in each cube of side ``cell`` [m]
    merged into their mean (their colours too), and the triangles that collapse dropped, as
    are repeated ones (the page draws both sides)."""
    v = p.vertices
    key = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
    span = key.max(axis=0) + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
    _, inverse = np.unique(flat, return_inverse=True)
    inverse = inverse.reshape(-1)
    faces = inverse[p.faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[keep]
    if len(faces) == 0:  # smaller than a cell: keep it whole
        return p
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    faces = faces[np.sort(first)]
    used, faces = np.unique(faces, return_inverse=True)
    faces = faces.reshape(-1, 3)
    count = np.bincount(inverse, minlength=used.max() + 1)[used].astype(float)

    def mean(a: np.ndarray) -> np.ndarray:
        return (
            np.stack([np.bincount(inverse, weights=a[:, k])[used] for k in range(a.shape[1])], axis=1) / count[:, None]
        )

    colors = None if p.colors is None else mean(p.colors)
    return _Part(mean(v), faces, colors, p.rgb, p.opacity)


def simplified(parts: list[_Part], max_faces: int = MAX_FACES) -> list[_Part]:
    """``parts`` with at most about ``max_faces`` triangles in all: whole when they have fewer,
    else clustered on one grid whose cell [m] is chosen from their surface area and enlarged
    until they fit."""
    total = sum(len(p.faces) for p in parts)
    if total <= max_faces:
        return parts
    area = sum(_area(p) for p in parts)
    cell = max(np.sqrt(2.0 * area / max_faces), 1e-6)
    for _ in range(8):
        out = [_clustered(p, cell) for p in parts]
        total = sum(len(p.faces) for p in out)
        if total <= max_faces:
            return out
        cell *= 1.1 * np.sqrt(total / max_faces)
    return out


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _encoded(p: _Part) -> dict:
    """A part for the page: vertices quantised to 16 bits over their box, triangles as 16-bit
    indices where they fit, colours as bytes, all base64 little-endian typed arrays."""
    lo, hi = p.vertices.min(axis=0), p.vertices.max(axis=0)
    step = np.maximum(hi - lo, 1e-9) / 65535.0
    q = np.clip(np.round((p.vertices - lo) / step), 0, 65535).astype("<u2")
    wide = len(p.vertices) > 65535
    out = {
        "position": _b64(q),
        "offset": [float(x) for x in lo],
        "step": [float(x) for x in step],
        "index": _b64(p.faces.astype("<u4" if wide else "<u2")),
        "index32": wide,
        "colors": None if p.colors is None else _b64(np.clip(np.round(255 * p.colors), 0, 255).astype(np.uint8)),
    }
    return out


def _quaternions(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotation matrices ``R`` ``(..., 3, 3)``."""
    out = np.empty(R.shape[:-2] + (4,))
    flat_R, flat = R.reshape(-1, 3, 3), out.reshape(-1, 4)
    for k in range(len(flat_R)):
        flat[k] = pin.Quaternion(flat_R[k]).coeffs()  # x, y, z, w
    return out


def replay_scene(
    motion: Motion,
    speed: float = 1.0,
    ghost: bool = True,
    path: bool = True,
    torque: bool = True,
    fps: float = FPS,
    repetitions: int = 1000,
    max_faces: int = MAX_FACES,
) -> dict | None:
    """The replay of ``motion`` for :func:`standalone_html`, compact: each visual's geometry once
    (the ghost draws the same arrays), simplified to ``max_faces`` triangles
    (:func:`simplified`), and the animation as typed arrays (each node's position and
    quaternion per frame, each marker's colour per frame) that the page turns into meshcat's
    commands, and meshcat's commands for the rest (the path, the markers, the camera) as JSON.
    None when a visual is a shape it cannot draw."""
    if not (np.isfinite(speed) and speed > 0):
        raise ViewerError(f"speed must be > 0, got {speed!r}")
    if not (np.isfinite(fps) and fps > 0):
        raise ViewerError(f"fps must be > 0, got {fps!r}")
    model, visual = robot_models(motion.robot)
    if model.nq != motion.q.shape[1]:
        raise ViewerError(f"{motion.robot['urdf']}: the model has {model.nq} joints, the run {motion.q.shape[1]}")
    parts = _parts(visual)
    if parts is None:
        return None
    parts = simplified(parts, max_faces)
    names = [g.name for g in visual.geometryObjects]
    layers = [("robot", motion.q)] + ([("reference", motion.q_d)] if ghost else [])
    frames = _frame_indices(motion.t, fps)
    data, gdata = model.createData(), pin.GeometryData(visual)
    n_geom, n_frames = len(names), len(frames)
    joints = list(range(1, model.njoints)) if torque else []
    pos = np.zeros((len(layers) * n_geom + len(joints), n_frames, 3))
    rot = np.zeros((len(layers) * n_geom + len(joints), n_frames, 3, 3))
    for layer, (_, qs) in enumerate(layers):
        for k, i in enumerate(frames):
            pin.forwardKinematics(model, data, qs[i])
            pin.updateGeometryPlacements(model, data, visual, gdata)
            for gid in range(n_geom):
                M = gdata.oMg[gid]
                pos[layer * n_geom + gid, k], rot[layer * n_geom + gid, k] = M.translation, M.rotation
            if layer == 0:
                for m, j in enumerate(joints):
                    pos[len(layers) * n_geom + m, k] = data.oMi[j].translation
                    rot[len(layers) * n_geom + m, k] = data.oMi[j].rotation
    quat = _quaternions(rot)
    bound = np.maximum(np.abs(motion.lower), np.abs(motion.upper))
    colours = np.zeros((len(joints), n_frames, 3))
    for m, j in enumerate(joints):
        b = bound[j - 1]
        ratio = np.abs(motion.mu[frames, j - 1]) / b if b > 0 else np.zeros(n_frames)
        r = np.clip(ratio, 0.0, 1.0)
        colours[m] = np.stack(
            [np.minimum(1.0, 2.0 * r), np.minimum(1.0, 2.0 * (1.0 - r)), np.full_like(r, 0.1)], axis=1
        )

    nodes = []
    for root, _ in layers:
        for gid, p in enumerate(parts):
            if root == "reference":
                rgb, opacity, vertex_colors = GHOST_RGBA[:3], GHOST_RGBA[3], False
            else:
                vertex_colors = p.colors is not None
                rgb, opacity = ((1.0, 1.0, 1.0) if vertex_colors else p.rgb), p.opacity
            nodes.append(
                {
                    "path": f"/meshcat/{root}/visuals/{names[gid]}",
                    "part": gid,
                    "color": _hex(rgb),
                    "opacity": float(opacity),
                    "vertexColors": vertex_colors,
                }
            )
    animated = [n["path"] for n in nodes] + [f"/meshcat/torque/{model.names[j]}" for j in joints]

    commands: list[dict] = []
    tip = model.nframes - 1  # the last frame of the chain: the end effector
    pts = np.zeros((0, 3))
    if path:
        tips = []
        for qd in motion.q_d[frames]:
            pin.framesForwardKinematics(model, data, qd)
            tips.append(data.oMf[tip].translation.copy())
        pts = np.array(tips)
        line = {"itemSize": 3, "type": "Float32Array", "array": [round(float(x), 6) for x in pts.reshape(-1)]}
        commands.append(
            _object(
                "/meshcat/reference_path",
                {"type": "BufferGeometry", "data": {"attributes": {"position": line}}},
                {"type": "LineBasicMaterial", "color": PATH_COLOR, "linewidth": 3},
                "Line",
            )
        )
    reach = float(np.max(np.linalg.norm(pts, axis=1))) if len(pts) else 0.0
    radius = MARKER_SCALE * max(reach, 0.5)
    for j in joints:
        commands.append(
            _object(
                f"/meshcat/torque/{model.names[j]}",
                {"type": "SphereGeometry", "radius": radius, "widthSegments": 20, "heightSegments": 20},
                {"type": "MeshLambertMaterial", "color": 0x00FF00},
                "Mesh",
            )
        )
    pin.framesForwardKinematics(model, data, motion.q[0])
    pin.updateGeometryPlacements(model, data, visual, gdata)
    seen = [data.oMf[k].translation for k in range(model.nframes)]
    seen += [gdata.oMg[k].translation for k in range(n_geom)]
    commands += _camera_commands(np.array(seen + [*pts]))
    scene = {
        "commands": commands,
        "fps": float(fps * speed),
        "frames": int(n_frames),
        "repetitions": int(repetitions),
        "parts": [_encoded(p) for p in parts],
        "nodes": nodes,
        "animated": animated,
        "position": _b64(pos.astype("<f4")),  # (animated, frames, 3)
        "quaternion": _b64(np.round(np.clip(quat, -1.0, 1.0) * 32767).astype("<i2")),  # (animated, frames, 4)
        "markers": [f"/meshcat/torque/{model.names[j]}/<object>" for j in joints],
        "colors": _b64(np.round(255 * colours).astype(np.uint8)),  # (markers, frames, 3)
    }
    return scene


def _object(path: str, geometry: dict, material: dict, kind: str) -> dict:
    """meshcat's ``set_object`` command (three.js's object JSON) as the page hands it over."""
    return {
        "type": "set_object",
        "path": path,
        "object": {
            "metadata": {"version": 4.5, "type": "Object"},
            "geometries": [{"uuid": f"{path}/g", **geometry}],
            "materials": [{"uuid": f"{path}/m", **material}],
            "object": {"uuid": f"{path}/o", "type": kind, "geometry": f"{path}/g", "material": f"{path}/m"},
        },
    }


def _camera_commands(pts: np.ndarray) -> list[dict]:
    """:func:`_frame_camera`'s commands, as JSON for the page."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    size = max(float(np.linalg.norm(hi - lo)), 0.5) + 0.3
    matrix = pin.SE3(np.eye(3), centre).homogeneous.T.reshape(-1)  # column-major, as three.js reads it
    return [
        {"type": "set_transform", "path": "/Cameras/default", "matrix": [float(x) for x in matrix]},
        {
            "type": "set_property",
            "path": "/Cameras/default/rotated/<object>",
            "property": "position",
            "value": [0.8 * size, 0.35 * size, 0.6 * size],
        },
    ]


def _frame_camera(vis, pts: np.ndarray) -> None:
    """Point meshcat's camera at the middle of ``pts`` [m] from a distance that shows them all."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    size = max(float(np.linalg.norm(hi - lo)), 0.5) + 0.3
    vis["/Cameras/default"].set_transform(pin.SE3(np.eye(3), centre).homogeneous)
    # meshcat's camera sits in a frame rotated so that its y axis is the world's z axis
    vis["/Cameras/default/rotated/<object>"].set_property("position", [0.8 * size, 0.35 * size, 0.6 * size])


_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#armbound-label {{ position: absolute; left: 8px; top: 6px; font: 13px sans-serif; color: #fff;
  text-shadow: 0 0 3px #000; pointer-events: none; }}</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="armbound-label">{label}</div>
<script>
{viewer_js}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
function armboundBytes(text) {{
  var bin = atob(text);
  var bytes = new Uint8Array(bin.length);
  for (var j = 0; j < bin.length; j++) bytes[j] = bin.charCodeAt(j);
  return bytes;
}}
function armboundArray(text, T) {{ return new T(armboundBytes(text).buffer); }}
var armboundScene = {scene};
if (armboundScene !== null) {{
  // the robot's parts, each stored once: the robot and its ghost draw the same arrays
  var S = armboundScene, parts = [];
  for (var k = 0; k < S.parts.length; k++) {{
    var P = S.parts[k], q = armboundArray(P.position, Uint16Array), v = new Float32Array(q.length);
    for (var j = 0; j < q.length; j++) v[j] = P.offset[j % 3] + q[j] * P.step[j % 3];
    var attrs = {{position: {{itemSize: 3, type: "Float32Array", array: v}}}};
    if (P.colors !== null) {{
      var c8 = armboundArray(P.colors, Uint8Array), c = new Float32Array(c8.length);
      for (var j = 0; j < c8.length; j++) c[j] = c8[j] / 255;
      attrs.color = {{itemSize: 3, type: "Float32Array", array: c}};
    }}
    var index = P.index32 ? armboundArray(P.index, Uint32Array) : armboundArray(P.index, Uint16Array);
    var kind = P.index32 ? "Uint32Array" : "Uint16Array";
    parts.push({{attributes: attrs, index: {{itemSize: 1, type: kind, array: index}}}});
  }}
  for (var k = 0; k < S.nodes.length; k++) {{
    var N = S.nodes[k];
    viewer.handle_command({{type: "set_object", path: N.path, object: {{
      metadata: {{version: 4.5, type: "Object"}},
      geometries: [{{uuid: "armbound-g" + k, type: "BufferGeometry", data: parts[N.part]}}],
      materials: [{{uuid: "armbound-m" + k, type: "MeshPhongMaterial", color: N.color, vertexColors: N.vertexColors,
                   transparent: N.opacity < 1, opacity: N.opacity, flatShading: true, side: 2}}],
      object: {{uuid: "armbound-o" + k, type: "Mesh", geometry: "armbound-g" + k, material: "armbound-m" + k}}}}}});
  }}
}}
var armboundCommands = {commands};
for (var k = 0; k < armboundCommands.length; k++) viewer.handle_command_bytearray(armboundBytes(armboundCommands[k]));
if (armboundScene !== null) {{
  for (var k = 0; k < armboundScene.commands.length; k++) viewer.handle_command(armboundScene.commands[k]);
  // one clip per node: its position and quaternion per frame, and each marker's colour
  var S = armboundScene, F = S.frames, animations = [];
  var pos = armboundArray(S.position, Float32Array), quat = armboundArray(S.quaternion, Int16Array);
  var frames = function () {{ var t = new Float32Array(F); for (var j = 0; j < F; j++) t[j] = j; return t; }};
  for (var k = 0; k < S.animated.length; k++) {{
    var qk = new Float32Array(4 * F);
    for (var j = 0; j < 4 * F; j++) qk[j] = quat[4 * F * k + j] / 32767;
    animations.push({{path: S.animated[k], clip: {{fps: S.fps, name: "default", tracks: [
      {{name: ".position", type: "vector3", times: frames(), values: pos.slice(3 * F * k, 3 * F * (k + 1))}},
      {{name: ".quaternion", type: "quaternion", times: frames(), values: qk}}]}}}});
  }}
  var col = armboundArray(S.colors, Uint8Array);
  for (var k = 0; k < S.markers.length; k++) {{
    var ck = new Float32Array(3 * F);
    for (var j = 0; j < 3 * F; j++) ck[j] = col[3 * F * k + j] / 255;
    animations.push({{path: S.markers[k], clip: {{fps: S.fps, name: "default", tracks: [
      {{name: ".material.color", type: "color", times: frames(), values: ck}}]}}}});
  }}
  var options = {{play: true, repetitions: S.repetitions}};
  viewer.handle_command({{type: "set_animation", animations: animations, options: options}});
}}
window.armboundReady = true;
</script>
</body>
</html>
"""

_LABEL = (
    "{name}: the arm, its reference as a blue ghost and a green path; joint markers from green "
    "(no torque) to red (at the bound). Open Animations in the controls to pause or scrub."
)


def standalone_html(commands: list[tuple[str, str, bytes]], name: str = "armbound", scene: dict | None = None) -> str:
    """One offline page with meshcat's viewer script and the scene: no server, no network.
    ``commands``: meshcat's commands, run in order; ``scene``: the compact part of
    :func:`replay_scene` (the robot, its ghost and the animation), built by the page itself."""
    viewer_js = _viewer_script().read_text(encoding="utf-8")
    blobs = json.dumps([base64.b64encode(data).decode("ascii") for _, _, data in commands])
    scene_js = json.dumps(scene, separators=(",", ":")).replace("</", "<\\/")
    safe = name.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return _PAGE.format(
        title=f"{safe}: armbound motion",
        label=_LABEL.format(name=safe),
        viewer_js=viewer_js.replace("</script", "<\\/script"),
        commands=blobs,
        scene=scene_js,
    )


def _viewer_script() -> Path:
    """meshcat's viewer script (found without importing meshcat, whose server modules are slow
    to import)."""
    import importlib.util

    spec = importlib.util.find_spec("meshcat")
    for root in (spec.submodule_search_locations or []) if spec is not None else []:
        path = Path(root, "viewer", "dist", "main.min.js")
        if path.is_file():
            return path
    _import_meshcat()
    from meshcat.servers.zmqserver import VIEWER_ROOT

    return Path(VIEWER_ROOT, "main.min.js")


def motion_page(motion: Motion, fps: float = FPS) -> str:
    """``motion.html`` of ``motion``: the compact page of :func:`replay_scene`, or (for a robot
    with a visual shape it cannot draw that way) meshcat's own commands of :func:`scene_commands`."""
    scene = replay_scene(motion, fps=fps)
    if scene is not None:
        return standalone_html([], motion.name, scene)
    return standalone_html(scene_commands(motion, fps=fps), motion.name)


def _why(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200] or exc.__class__.__name__


def check_host(host: str) -> None:
    """Raise :class:`ViewerError` (one line) when ``host`` is not an address this machine can
    listen on (checked on a free port, before meshcat tries its ports one by one)."""
    _check_port(host, 0)


def is_loopback(host: str) -> bool:
    import ipaddress

    try:
        return all(
            ipaddress.ip_address(info[4][0]).is_loopback
            for info in socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
        )
    except (socket.gaierror, ValueError):
        return False


def _check_port(host: str, port: int) -> None:
    """Raise :class:`ViewerError` when ``host:port`` cannot be listened on."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ViewerError(f"--host {host}: not an address of this machine ({exc.strerror})") from None
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ViewerError(
                    f"port {port} on {host} is in use: pass --port with a free one, "
                    "or leave it out to take the first free port from 7000"
                ) from None
            raise ViewerError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None


def _send(websocket, data: bytes):
    """Write one binary message to a page: the write's future, or None once the page has gone.
    A write that fails later (the page closed while it was under way) is collected here, so
    that it prints no "exception was never retrieved" traceback."""
    from tornado.websocket import WebSocketClosedError

    conn = websocket.ws_connection
    if conn is None or conn.is_closing():
        return None
    try:
        future = websocket.write_message(data, binary=True)
    except WebSocketClosedError:
        return None
    future.add_done_callback(_collected)
    return future


def _collected(future) -> None:
    if not future.cancelled():
        future.exception()


_BRIDGE: list = []


def _no_log(handler) -> None:
    """Tornado's access log, silenced: a page's requests are not the user's business."""


def bridge_class():
    """meshcat's server (``ZMQWebSocketBridge``) as armbound runs it: the web server bound to
    its host only, pages that leave (a tab closed or reloaded) dropped quietly, and an IPv6
    host written as zmq reads it. Built once, on first use (meshcat's server is slow to import)."""
    if _BRIDGE:
        return _BRIDGE[0]
    _import_meshcat()
    from meshcat.servers.tree import walk
    from meshcat.servers.zmqserver import WebSocketHandler, ZMQWebSocketBridge

    class _Page(WebSocketHandler):
        """A page's websocket, which comes and goes without a line on stderr (meshcat prints two)."""

        def open(self):
            self.bridge.websocket_pool.add(self)
            self.bridge.send_scene(self)

        def on_close(self):
            self.bridge.websocket_pool.discard(self)

    class _Bridge(ZMQWebSocketBridge):
        """meshcat's bridge, with the web server bound to ``host`` only (meshcat binds all)."""

        def make_app(self):
            app = super().make_app()
            app.settings["log_function"] = _no_log  # no line per request (a 404 for favicon.ico)
            for rule in app.wildcard_router.rules:
                if rule.target is WebSocketHandler:
                    rule.target = _Page
            listen, address = app.listen, self.host

            def bound_listen(p, **kw):
                return listen(p, address=address, **kw)

            app.listen = bound_listen
            return app

        def send_scene(self, websocket):
            """The scene to a page that has just connected, message by message, until the page
            goes (a tab closed or reloaded while the meshes stream): then quietly stop."""
            for node in walk(self.tree):
                messages = [node.object, *node.properties, node.transform, node.animation]
                for data in messages:
                    if data is not None and not _send(websocket, data):
                        return

        def forward_to_websockets(self, frames):
            _, _, data = frames
            for websocket in list(self.websocket_pool):
                _send(websocket, data)

        def setup_zmq(self, url):
            """meshcat's command socket; an IPv6 host in brackets, with IPv6 on (meshcat
            writes ``tcp://::1:6000``, which zmq cannot parse)."""
            import zmq
            from zmq.eventloop.zmqstream import ZMQStream

            if ":" not in self.host:
                return super().setup_zmq(url)
            url = f"tcp://[{self.host}]:{url.rsplit(':', 1)[1]}"
            sock = self.context.socket(zmq.REP)
            sock.setsockopt(zmq.IPV6, 1)
            sock.bind(url)
            stream = ZMQStream(sock)
            stream.on_recv(self.handle_zmq)
            return sock, stream, url

    _BRIDGE.append(_Bridge)
    return _Bridge


def start(commands: list[tuple[str, str, bytes]], host: str = "127.0.0.1", port: int | None = None, kind=None):
    """A meshcat server (``kind``, default :func:`bridge_class`) listening on ``host`` (default
    loopback only) and ``port`` (default: the first free one from 7000), holding the scene of
    ``commands``, on the current thread's event loop; it serves once that loop runs
    (``bridge.run()``). Raises :class:`ViewerError` when it cannot listen, and warns on stderr
    when ``host`` is not loopback."""
    kind = bridge_class() if kind is None else kind
    from meshcat.servers.tree import find_node

    check_host(host)  # before meshcat, which would try and report its ports one by one
    if port is not None:
        _check_port(host, port)  # before meshcat, whose server leaks its socket on failure
    try:
        bridge = kind(host=host, port=port)
    except OSError as exc:
        raise ViewerError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    except Exception as exc:  # noqa: BLE001 - meshcat raises a plain Exception when no port is free
        raise ViewerError(f"cannot listen on {host}: {_why(exc)}") from None
    if ":" in host:  # an IPv6 address in a URL goes in brackets
        bridge.web_url = f"http://[{host}]:{bridge.fileserver_port}/static/"
    if not is_loopback(host):
        opened = (
            f"the web page ({bridge.web_url}) and meshcat's command port ({bridge.zmq_url}, which takes scene "
            "commands from anyone and has no authentication) are"
            if bridge.zmq_url is not None
            else f"the web page ({bridge.web_url}) is"
        )
        print(
            f"viewer: warning: --host {host} is not loopback: {opened} open to the network", file=sys.stderr, flush=True
        )
    for kind_, path, data in commands:
        node = find_node(bridge.tree, [p for p in path.split("/") if p])
        if kind_ == "set_object":
            node.object, node.properties = data, []
        elif kind_ == "set_transform":
            node.transform = data
        elif kind_ == "set_property":
            node.properties.append(data)
        elif kind_ == "set_animation":
            node.animation = data
    return bridge


def serve(
    commands: list[tuple[str, str, bytes]],
    host: str = "127.0.0.1",
    port: int | None = None,
    on_ready: Callable[[str], None] | None = None,
) -> None:
    """Serve the scene with meshcat's server on ``host`` (default loopback only) until Ctrl-C.

    ``port``: the web port (default: the first free one from 7000). ``on_ready(url)`` is called
    once the server listens. Raises :class:`ViewerError` when the port is taken.
    """
    bridge = start(commands, host, port)
    if on_ready is not None:
        on_ready(bridge.web_url)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    finally:
        sys.stderr.flush()
