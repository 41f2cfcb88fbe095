"""The layers: the model-free method (armbound/control) and the kernels (armbound/kernels) never
see the model, so importing them loads no dynamics library; `import armbound` alone loads neither
numba nor pinocchio."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import armbound

SRC = Path(armbound.__file__).parent
#: Folders whose modules must not import pinocchio (the model-based controller among them: it
#: receives M, C and G through the RigidBodyDynamics interface).
MODEL_FREE = ("control", "kernels")


def _imports(path: Path) -> list[str]:
    """Every module a source file imports, at any depth (in functions too), resolved."""
    tree = ast.parse(path.read_text())
    package = ".".join(path.relative_to(SRC.parent).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                out.append(".".join(base + ([node.module] if node.module else [])))
            else:
                out.append(node.module or "")
    return out


def test_the_model_free_folders_do_not_import_pinocchio_or_the_plant():
    """Every module in control/ and kernels/ (found by listing the folders, not by a hand-kept
    list) imports neither pinocchio nor armbound's plant, simulation, files or figures."""
    files = [p for folder in MODEL_FREE for p in (SRC / folder).rglob("*.py")]
    assert len(files) >= 10, files
    for path in files:
        for mod in _imports(path):
            assert not mod.startswith(
                ("pinocchio", "armbound.sim", "armbound.io", "armbound.viz", "armbound.studies", "armbound.cli")
            ), f"{path.relative_to(SRC)}: imports {mod}"


def test_importing_the_control_layer_loads_no_pinocchio():
    modules = sorted(
        {
            ".".join(p.relative_to(SRC.parent).with_suffix("").parts).removesuffix(".__init__")
            for folder in MODEL_FREE
            for p in (SRC / folder).rglob("*.py")
        }
    )
    code = (
        "import sys, importlib\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        "from armbound.control import StateFeedbackNN, OutputFeedbackNN, ModelBasedController\n"
        "print('pinocchio' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_import_armbound_loads_neither_numba_nor_pinocchio():
    code = "import sys, armbound; print('numba' in sys.modules, 'pinocchio' in sys.modules, armbound.__version__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[:2] == ["False", "False"]
    # and the lazy names still resolve
    code = "import armbound; print(armbound.StateFeedbackNN.__module__, armbound.simulate.__module__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["armbound.control.neural", "armbound.sim.simulation"]


def test_the_simulation_layer_does_not_import_the_gains_file_layer_at_load():
    """sim/ owns what a run needs (sim/spec.py's protocols): importing the run loop loads none
    of armbound.io (the gains files, the run folder), and no sim module imports io.build or
    io.config, even inside a function (io.inputs, the one-line input errors, it may use)."""
    code = "import sys, armbound.sim.simulation; print(sorted(m for m in sys.modules if m.startswith('armbound.io')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
    for path in sorted((SRC / "sim").glob("*.py")):
        wrong = [m for m in _imports(path) if m.startswith(("armbound.io.build", "armbound.io.config"))]
        assert not wrong, (path.name, wrong)
