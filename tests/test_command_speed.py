"""What makes the whole command fast without changing what it computes: the decoded-mesh cache
(read instead of decoded, and never stale), the bundles' cached constructors, the decimated
figure data, and the lazy imports that keep `armbound --help` light."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from armbound.sim import meshes

URDF = Path(__file__).resolve().parents[1] / "urdf"

#: An ASCII STL tetrahedron; ``{x}`` is the x of its tip [m].
_STL = """solid t
facet normal 0 0 -1
 outer loop
  vertex 0 0 0
  vertex 0 1 0
  vertex 1 0 0
 endloop
endfacet
facet normal 0 -1 0
 outer loop
  vertex 0 0 0
  vertex 1 0 0
  vertex {x} 0 1
 endloop
endfacet
facet normal -1 0 0
 outer loop
  vertex 0 0 0
  vertex {x} 0 1
  vertex 0 1 0
 endloop
endfacet
facet normal 1 1 1
 outer loop
  vertex 1 0 0
  vertex 0 1 0
  vertex {x} 0 1
 endloop
endfacet
endsolid t
"""


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh decoded-mesh cache and an empty in-process memo."""
    monkeypatch.setenv("ARMBOUND_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(meshes, "_DECODED", {})
    return tmp_path / "cache" / "meshes"


def _no_trimesh(monkeypatch):
    """Make a decode by trimesh fail loudly: a cache hit must not reach it."""

    def fail(*args, **kwargs):
        raise AssertionError("decoded by trimesh, not read from the cache")

    monkeypatch.setattr(meshes, "_decode", fail)


def test_a_decoded_mesh_is_read_back_from_the_cache_unchanged(cache, tmp_path, monkeypatch):
    path = tmp_path / "tip.stl"
    path.write_text(_STL.format(x=0.0))
    first = meshes.decode(path.resolve())
    assert len(list(cache.glob("*.npz"))) == 1
    assert first.vertices.shape == (4, 3) and first.faces.shape == (4, 3)  # trimesh merged the corners
    meshes._DECODED.clear()  # a new process: only the disk cache is left
    _no_trimesh(monkeypatch)
    again = meshes.decode(path.resolve())
    for name in ("vertices", "faces", "normals"):
        a, b = getattr(first, name), getattr(again, name)
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert (first.colors is None) == (again.colors is None)
    assert (first.color is None) == (again.color is None)
    if first.color is not None:
        assert np.array_equal(first.color, again.color)


def test_an_edited_mesh_file_is_decoded_afresh(cache, tmp_path, monkeypatch):
    path = tmp_path / "tip.stl"
    path.write_text(_STL.format(x=0.0))
    before = meshes.decode(path.resolve())
    path.write_text(_STL.format(x=0.5))  # the tip moves 0.5 m along x
    meshes._DECODED.clear()
    after = meshes.decode(path.resolve())
    assert len(list(cache.glob("*.npz"))) == 2
    tip_before = before.vertices[np.argmax(before.vertices[:, 2])]
    tip_after = after.vertices[np.argmax(after.vertices[:, 2])]
    np.testing.assert_allclose(tip_before, [0.0, 0.0, 1.0], atol=0)
    np.testing.assert_allclose(tip_after, [0.5, 0.0, 1.0], atol=0)


def test_a_damaged_cache_entry_is_decoded_again(cache, tmp_path):
    path = tmp_path / "tip.stl"
    path.write_text(_STL.format(x=0.0))
    first = meshes.decode(path.resolve())
    (entry,) = cache.glob("*.npz")
    entry.write_bytes(b"not an npz")
    meshes._DECODED.clear()
    again = meshes.decode(path.resolve())
    assert np.array_equal(first.vertices, again.vertices)
    with np.load(entry) as z:  # and the entry is written anew
        assert np.array_equal(z["vertices"], first.vertices)


def test_an_entry_with_wrong_shapes_is_not_used(cache, tmp_path):
    path = tmp_path / "tip.stl"
    path.write_text(_STL.format(x=0.0))
    first = meshes.decode(path.resolve())
    (entry,) = cache.glob("*.npz")
    np.savez(
        entry,
        vertices=np.zeros((2, 3), np.float32),
        faces=np.array([[0, 1, 5]], np.uint32),
        normals=np.zeros((2, 3), np.float32),
    )
    meshes._DECODED.clear()
    again = meshes.decode(path.resolve())  # face index 5 > 1: refused, decoded again
    assert np.array_equal(first.faces, again.faces)


def test_no_cache_when_the_variable_is_empty(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMBOUND_CACHE_DIR", "")
    monkeypatch.setattr(meshes, "_DECODED", {})
    assert meshes.cache_dir() is None
    path = tmp_path / "tip.stl"
    path.write_text(_STL.format(x=0.0))
    assert meshes.decode(path.resolve()).faces.shape == (4, 3)


def test_an_unwritable_cache_does_not_stop_the_decode(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder would go")
    monkeypatch.setenv("ARMBOUND_CACHE_DIR", str(blocker))
    monkeypatch.setattr(meshes, "_DECODED", {})
    path = tmp_path / "tip.stl"
    path.write_text(_STL.format(x=0.0))
    assert meshes.decode(path.resolve()).vertices.shape == (4, 3)


def test_a_cache_entry_is_the_old_one_or_the_whole_new_one(tmp_path):
    """meshes.cache_write, which both caches use: a writer that fails half way leaves the old
    entry and no temporary file; one that finishes replaces it; an unwritable place is no error."""
    where = tmp_path / "deep" / "entry.json"
    assert meshes.cache_write(where, lambda out: out.write(b"old"))
    assert where.read_bytes() == b"old"

    def half(out):
        out.write(b"ne")
        raise OSError("disk full")

    assert meshes.cache_write(where, half) is False
    assert where.read_bytes() == b"old"
    assert sorted(p.name for p in where.parent.iterdir()) == ["entry.json"]
    with pytest.raises(KeyboardInterrupt):  # an interrupt is not swallowed, and leaves nothing
        meshes.cache_write(where, lambda out: (_ for _ in ()).throw(KeyboardInterrupt))
    assert sorted(p.name for p in where.parent.iterdir()) == ["entry.json"]
    assert meshes.cache_write(where, lambda out: out.write(b"new"))
    assert where.read_bytes() == b"new"
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder would go")
    assert meshes.cache_write(blocker / "entry.json", lambda out: out.write(b"x")) is False


def test_a_damaged_mesh_is_still_an_error(cache, tmp_path):
    path = tmp_path / "bad.stl"
    path.write_bytes(b"\x00" * 10)
    with pytest.raises(meshes.MeshError):
        meshes.decode(path.resolve())
    assert not cache.exists() or not list(cache.glob("*.npz"))


def test_the_bundles_are_made_by_constructors_cached_on_disk():
    from numba import njit
    from numba.core.caching import FunctionCache

    from armbound.kernels import bundles

    for ctor in (bundles._new_law, bundles._new_net, bundles._new_columns, bundles._new_dopri, bundles._new_work):
        assert isinstance(ctor._cache, FunctionCache)  # not numba's per-process constructor
    K = np.array([1.0, 2.0])
    zero = np.zeros(2)
    law = bundles.law(K, [3.0, 4.0], [5.0, 6.0], [-5.0, -6.0], (zero, zero, zero, zero, None, None, 0.0), varsigma=0.25)
    assert isinstance(law, bundles.Law)

    @njit
    def fields(b):
        return b.K, b.K1, b.mu_minus, b.varsigma, b.tanh_law, b.cycle

    k, k1, mu_minus, varsigma, tanh_law, cycle = fields(law)
    assert np.array_equal(k, K) and np.array_equal(k1, [3.0, 4.0]) and np.array_equal(mu_minus, [-5.0, -6.0])
    assert varsigma == 0.25 and tanh_law is False and cycle == 0.0


def test_the_fast_engines_tableau_is_scipys_rk45_bit_for_bit():
    from scipy.integrate import RK45

    from armbound.sim import engine

    assert np.array_equal(engine._C, RK45.C)
    assert np.array_equal(engine._A[:6, :5], RK45.A) and not engine._A[:6, 5:].any()
    assert np.array_equal(engine._A[6, :6], RK45.B) and engine._A[6, 6] == 0.0
    assert np.array_equal(engine._E, RK45.E)
    assert np.array_equal(engine._P, RK45.P)


def _check(path):
    from armbound.sim.urdf_checks import check_urdf

    return check_urdf(path, (), (), False, path.read_bytes())


def test_a_parsed_urdf_is_read_back_from_the_cache_without_yourdfpy(cache, tmp_path, monkeypatch):
    from armbound.sim import urdf_checks

    urdf = tmp_path / "rrp.urdf"
    urdf.write_bytes((URDF / "rrp.urdf").read_bytes())
    first = _check(urdf)
    (entry,) = (cache.parent / "urdf").glob("*.json")
    parsed = urdf_checks._robot(urdf, urdf.read_bytes())[0]
    monkeypatch.setitem(sys.modules, "yourdfpy", None)  # importing it now fails
    assert _check(urdf) == first
    assert urdf_checks._robot(urdf, urdf.read_bytes())[0] == parsed
    assert [j["type"] for j in parsed["joints"] if j["type"] != "fixed"] == ["revolute", "revolute", "prismatic"]
    assert entry.is_file()


def test_an_edited_urdf_is_parsed_afresh(cache, tmp_path):
    urdf = tmp_path / "rrp.urdf"
    text = (URDF / "rrp.urdf").read_text()
    urdf.write_text(text)
    errors, warnings = _check(urdf)
    assert not errors and not any("effort" in w for w in warnings)
    urdf.write_text(text.replace('effort="13" velocity="5"', 'effort="0" velocity="5"', 1))
    errors, warnings = _check(urdf)  # the old summary is not used: the new bytes hash differently
    assert any("has no effort limit" in w for w in warnings)
    assert len(list((cache.parent / "urdf").glob("*.json"))) == 2


def test_the_summary_matches_yourdfpy_on_a_robot_with_meshes_and_a_gripper(cache):
    """The plain summary the checks read holds what yourdfpy parsed (example-robot-data's Panda:
    meshes, a mimic finger joint)."""
    import yourdfpy

    from armbound.sim.robots import robot_urdf
    from armbound.sim.urdf_checks import _robot

    path = Path(robot_urdf("panda")[0])
    data = path.read_bytes()
    robot = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False).robot
    summary, why = _robot(path, data)
    assert why == "" and summary is not None
    assert [j["name"] for j in summary["joints"]] == [j.name for j in robot.joints]
    for j, s in zip(robot.joints, summary["joints"]):
        assert s["type"] == j.type and s["child"] == j.child and s["parent"] == j.parent
        assert s["mimic"] == (None if j.mimic is None else j.mimic.joint)
        assert s["effort"] == (None if j.limit is None else j.limit.effort)
    assert any(s["mimic"] for s in summary["joints"])
    for link, s in zip(robot.links, summary["links"]):
        mass = 0.0 if link.inertial is None or link.inertial.mass is None else link.inertial.mass
        assert s["name"] == link.name and s["mass"] == mass
        if link.inertial is not None and link.inertial.inertia is not None:
            assert np.array_equal(np.asarray(s["inertia"]), link.inertial.inertia)
        names = [g.geometry.mesh.filename for g in [*link.visuals, *link.collisions] if g.geometry.mesh is not None]
        assert s["meshes"] == names
    assert sum(len(s["meshes"]) for s in summary["links"]) > 10
    again, _ = _robot(path, data)  # from the cache now
    assert again == summary


@pytest.mark.parametrize("kind", ["computed_torque", "pd_gravity"])
def test_the_baseline_loop_gives_the_controllers_torque_bit_for_bit(kind):
    """The baseline loop's right-hand side and Jacobian base point compute the clamped torque
    without the controller's ``evaluate``: the same bits, for states inside and outside the
    clamp, and a non-finite state is still the controller's NonFiniteInput."""
    from armbound.control import NonFiniteInput
    from armbound.io.build import load
    from armbound.sim.implicit import BaselineLoop
    from armbound.studies import compare

    setup = compare.variant(load(Path(__file__).resolve().parents[1] / "examples" / "ur5.toml", False), kind, 20.0)
    c, plant = setup.controller, setup.plant
    loop = BaselineLoop(plant, c)
    n = plant.n
    rng = np.random.default_rng(7)
    clamped = 0
    for k in range(40):
        t = float(rng.uniform(0.0, 20.0))
        q = c.reference(t).q + rng.normal(0.0, 0.3 if k % 2 else 1e-3, n)
        dq = rng.normal(0.0, 2.0 if k % 2 else 1e-2, n)
        y = np.concatenate((q, dq))
        tau = c.evaluate(t, q, dq, np.zeros(0)).tau
        clamped += int(np.any((tau == c.torque_lower) | (tau == c.torque_upper)))
        np.testing.assert_array_equal(loop(t, y), np.concatenate((dq, plant.forward_dynamics(q, dq, tau))))
        f0, _, _ = loop.jacobian(t, y)
        np.testing.assert_array_equal(f0[:n], dq)
    assert clamped > 0  # some states drive the law into its clamp
    bad = np.concatenate((c.reference(1.0).q, np.full(n, np.nan)))
    with pytest.raises(NonFiniteInput):
        loop(1.0, bad)
    with pytest.raises(NonFiniteInput):
        loop.jacobian(1.0, bad)


def _modules_after(args: list[str], tmp_path) -> set[str]:
    """The modules loaded once ``armbound ARGS`` has run in a fresh interpreter (their top-level
    package names, and the full names of scipy's)."""
    import json
    import subprocess

    code = (
        "import json, sys\n"
        "from armbound.cli import main\n"
        "try:\n"
        f"    main({args!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "names = {m.split('.')[0] for m in sys.modules} | {m for m in sys.modules if m.startswith('scipy.')}\n"
        "print(json.dumps(sorted(names)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_help_and_version_load_no_heavy_library(tmp_path):
    for args in (["--help"], ["--version"], ["run", "--help"], ["compare", "--help"]):
        loaded = _modules_after(args, tmp_path)
        assert not loaded & {"numpy", "numba", "pinocchio", "scipy", "matplotlib", "trimesh", "yourdfpy"}, args


def test_a_run_without_figures_imports_neither_matplotlib_nor_scipy(tmp_path):
    """A run of the RRP arm with figures and replay off: the figures' library and scipy's
    integrators, splines and optimizers stay unloaded (numba's own compiled NumPy imports
    scipy.linalg's BLAS; a run that draws still draws: the CLI tests cover it)."""
    gains = Path(__file__).resolve().parents[1] / "examples" / "paper_state_feedback.toml"
    loaded = _modules_after(
        [
            "run",
            str(gains),
            "-o",
            str(tmp_path / "out"),
            "--duration",
            "0.2",
            "--no-figures",
            "--no-motion",
            "--no-progress",
        ],
        tmp_path,
    )
    assert (tmp_path / "out" / "metrics.json").is_file()
    assert "numba" in loaded and "pinocchio" in loaded  # it did run
    assert not loaded & {"matplotlib", "trimesh", "yourdfpy", "scipy.integrate", "scipy.interpolate", "scipy.optimize"}


def test_a_replay_of_a_robot_drawn_with_shapes_loads_no_mesh_library(tmp_path):
    """The RRP arm's URDF draws its links as boxes and cylinders: its replay (motion.html) is
    tessellated in NumPy, and neither trimesh (about a second to import) nor yourdfpy is loaded."""
    gains = Path(__file__).resolve().parents[1] / "examples" / "paper_state_feedback.toml"
    args = ["run", str(gains), "-o", str(tmp_path / "out"), "--duration", "0.2", "--no-figures", "--no-progress"]
    loaded = _modules_after(args, tmp_path)
    assert (tmp_path / "out" / "motion.html").is_file()
    assert not loaded & {"trimesh", "yourdfpy"}, loaded & {"trimesh", "yourdfpy"}
