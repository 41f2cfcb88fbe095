"""Meshes from a run's URDF: read only from the known roots (the URDF's folder, its package, the
package roots), decoded into motion.html (the vertices and faces, never the file's bytes), and
a warning instead of an error with --no-motion when one is missing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import PAPER, one_error_line, one_joint_robot, run_cli

_TETRA = """# made by hand; SECRET-COMMENT-7f3a must never reach a page
o tetra
v 0 0 0
v 0.1 0 0
v 0 0.1 0
v 0 0 0.1
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""


@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink", "package_above", "file_url"])
def test_a_mesh_outside_the_known_roots_is_an_error_naming_it(tmp_path, capsys, how):
    """A mesh is read only from the URDF's folder, its package and the known package roots: an
    absolute path, '..', a symbolic link out of the folder, or a package:// name that would be
    found by searching the folders above the URDF are refused, with or without --no-motion."""
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "tetra.obj").write_text(_TETRA)
    robot = tmp_path / "pkg" / "robot"
    robot.mkdir(parents=True)
    name = {
        "absolute": str(outside / "tetra.obj"),
        "dotdot": "../../elsewhere/tetra.obj",
        "symlink": "link.obj",
        "package_above": "package://elsewhere/tetra.obj",
        "file_url": f"file://{outside / 'tetra.obj'}",
    }[how]
    if how == "symlink":
        (robot / "link.obj").symlink_to(outside / "tetra.obj")
    gains = one_joint_robot(robot, name)
    for extra in ([], ["--no-motion"]):
        out = tmp_path / f"out{len(extra)}"
        if how == "package_above" and extra:
            # not found under any root, so a warning when nothing will draw it
            assert run_cli(gains, out=out, motion=True, extra=extra) == 0
            assert f"{name!r} not found" in capsys.readouterr().err
            continue
        assert run_cli(gains, out=out, motion=True, extra=extra) == 2
        line = one_error_line(capsys)
        assert repr(name) in line, line
        assert not out.exists()


def test_a_package_mesh_resolves_through_ros_package_path(tmp_path, capsys, monkeypatch):
    share = tmp_path / "share"
    (share / "my_pkg" / "meshes").mkdir(parents=True)
    (share / "my_pkg" / "meshes" / "tetra.obj").write_text(_TETRA)
    gains = one_joint_robot(tmp_path / "robot", "package://my_pkg/meshes/tetra.obj")
    assert run_cli(gains, out=tmp_path / "refused", motion=True) == 2  # no root holds my_pkg
    assert "'package://my_pkg/meshes/tetra.obj' not found" in one_error_line(capsys)
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(share))
    assert run_cli(gains, out=tmp_path / "out", motion=True) == 0
    assert (tmp_path / "out" / "motion.html").is_file()


def test_a_missing_mesh_is_a_warning_with_no_motion(tmp_path, capsys):
    gains = one_joint_robot(tmp_path / "robot", "meshes/nothere.stl")
    assert run_cli(gains, out=tmp_path / "drawn", motion=True) == 2
    assert "'meshes/nothere.stl' not found" in one_error_line(capsys)
    assert run_cli(gains, out=tmp_path / "out") == 0
    err = capsys.readouterr().err
    assert "warning" in err and "'meshes/nothere.stl' not found" in err and "Traceback" not in err
    assert (tmp_path / "out" / "metrics.json").is_file()


def _page_scene(html: str) -> dict:
    """The compact scene a motion.html embeds (armbound.viz.viewer.replay_scene)."""
    import re

    return json.loads(re.search(r"var armboundScene = (.*?);\n", html).group(1))


def test_motion_html_embeds_decoded_geometry_not_the_file(tmp_path):
    """The page carries the mesh's vertices and faces, once for the arm and its ghost, and none of
    the file's bytes (its comment, its object name); the faces keep the file's outward winding."""
    import base64

    import numpy as np

    robot = tmp_path / "robot"
    (robot / "meshes").mkdir(parents=True)
    (robot / "meshes" / "tetra.obj").write_text(_TETRA)
    gains = one_joint_robot(robot, "meshes/tetra.obj")
    assert run_cli(gains, out=tmp_path / "out", motion=True) == 0
    html = (tmp_path / "out" / "motion.html").read_text()
    assert "SECRET-COMMENT" not in html and "tetra" not in html.split("</script>", 1)[1]
    scene = _page_scene(html)
    assert len(scene["parts"]) == 1 and [n["part"] for n in scene["nodes"]] == [0, 0]  # the arm and its ghost
    part = scene["parts"][0]
    q = np.frombuffer(base64.b64decode(part["position"]), dtype="<u2").reshape(-1, 3)
    pos = np.array(part["offset"]) + q * np.array(part["step"])
    faces = np.frombuffer(base64.b64decode(part["index"]), dtype="<u2").reshape(-1, 3)
    expected = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]])
    assert sorted(map(tuple, pos.round(6))) == sorted(map(tuple, expected))
    assert faces.shape == (4, 3) and set(faces.ravel()) == {0, 1, 2, 3}
    # every face's normal (b - a) x (c - a) points away from the solid
    a, b, c = (pos[faces[:, k]] for k in range(3))
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - pos.mean(axis=0))
    assert np.all(outward > 0)


def test_an_example_robot_data_urdf_given_by_path_finds_its_package_meshes(tmp_path, capsys):
    """package://example-robot-data/... resolves for the URDF given by path: its package is the
    folder above it that holds example-robot-data's package.xml."""
    from armbound.sim.robots import robot_urdf

    urdf, _ = robot_urdf("ur5")
    text = Path(PAPER["B"].parent / "ur5.toml").read_text()
    gains = tmp_path / "ur5_by_path.toml"
    gains.write_text(text.replace('[robot]\nname = "ur5"', f'[robot]\nurdf = "{urdf}"'))
    assert f'urdf = "{urdf}"' in gains.read_text()
    assert run_cli(gains, duration=0.01, out=tmp_path / "out", motion=True) == 0
    assert "could not be found" not in capsys.readouterr().err
    assert (tmp_path / "out" / "motion.html").is_file()
