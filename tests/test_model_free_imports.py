"""The model-free controllers never see the model: importing them loads no dynamics library."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import armbound

SRC = Path(armbound.__file__).parent
MODEL_FREE = ["controllers/base.py", "controllers/neural.py", "rbf.py", "observer.py",
              "numerics.py", "reference.py", "controllers/model_based.py", "_kernels.py",
              "layouts.py", "realtime.py", "netfile.py", "_rosenbrock.py"]


def test_sources_do_not_import_pinocchio():
    """No model-free module (nor the model-based one, which gets M, C, G through an interface)
    mentions pinocchio in an import."""
    for rel in MODEL_FREE:
        for line in (SRC / rel).read_text().splitlines():
            stripped = line.strip()
            if stripped.startswith(("import ", "from ")):
                assert "pinocchio" not in stripped, f"{rel}: {stripped}"


def test_importing_controllers_loads_no_pinocchio():
    code = (
        "import sys, armbound.controllers, armbound.rbf, armbound.observer, armbound.reference,"
        " armbound.realtime, armbound.layouts, armbound.netfile, armbound._rosenbrock;"
        "from armbound.controllers import StateFeedbackNN, OutputFeedbackNN, ModelBasedController;"
        "print('pinocchio' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
