"""Compile the kernels once before the suite: ``python tests/warm_kernels.py GROUP``.

The compiled kernels are cached on disk (numba's ``cache=True``), so a kernel compiled by one
process loads in the next. In a fresh environment the first test to meet a kernel compiles it,
a minute or more; with pytest-xdist, every worker met it at once and compiled it again, and a
browser or timed test that met it first ran out of time. ``tests/conftest.py`` runs this script's
groups side by side, one process each, before any test runs. Each group runs short simulations
that between them meet every kernel specialization the suite and the shipped files use: the
RODAS4 engine (``implicit``), and the Dormand-Prince engine (``fast``, in continuous time and
sampled). A group that fails only leaves its kernels to be compiled by the tests."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

#: group -> (gains file, engine, edits); engine ``None``: the file's own; edits: ``(old, new)``
#: replacements in the file's text.
SAMPLED_OBSERVER = '[simulation]\nmode = "sampled"\nvelocity = "observer"'
Run = tuple[str, "str | None", tuple[tuple[str, str], ...]]
GROUPS: dict[str, list[Run]] = {
    "implicit": [
        ("paper_state_feedback.toml", "implicit", ()),
        ("paper_output_feedback.toml", "implicit", ()),
        ("paper_model_based.toml", "implicit", ()),
        ("ur5.toml", None, ()),
    ],
    "fast": [
        ("paper_state_feedback.toml", "fast", ()),
        ("paper_output_feedback.toml", "fast", ()),
        ("paper_model_based.toml", "fast", ()),
        ("ur5_sampled.toml", None, ()),
        ("ur5_output_feedback.toml", None, ()),
        ("paper_state_feedback.toml", "scipy", ()),
        ("ur5_output_feedback.toml", None, (("[simulation]", SAMPLED_OBSERVER),)),
    ],
}


def warm(group: str, duration: float = 0.02) -> None:
    """Run each of ``GROUPS[group]`` for ``duration`` [s] of simulated time, through the same
    loader and ``simulate`` the command line uses."""
    from conftest import with_engine

    from armbound.io.build import load
    from armbound.sim.simulation import simulate

    for name, engine, edits in GROUPS[group]:
        text = (EXAMPLES / name).read_text()
        for old, new in edits:
            assert text.count(old) == 1, (name, old)
            text = text.replace(old, new)
        setup = load(EXAMPLES / name, meshes_required=False, data=text.encode())
        if engine is not None:
            with_engine(setup, engine)
        simulate(setup, duration=duration)


if __name__ == "__main__":
    for g in sys.argv[1:] or list(GROUPS):
        warm(g)
