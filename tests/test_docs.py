"""The README's Python examples run as written (from the repository root, in a subprocess)."""

from __future__ import annotations

import re
import subprocess
import sys

from conftest import ROOT


def test_readme_python_blocks_run():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has a Python example"
    for code in blocks:
        proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                              env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"}, timeout=300)
        assert proc.returncode == 0, proc.stderr


def test_readme_opens_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    first = re.search(r"```bash\n(.*?)```", text, flags=re.S).group(1)
    commands = [ln for ln in first.splitlines() if ln and not ln.startswith("#")]
    assert commands[0].endswith("pip install . && armbound run")
    assert commands[1].endswith("pip install '.[test]' && pytest")
    ci = (ROOT / ".ci" / "run").read_text()
    assert commands[1] in ci
