"""docs/layout.md drawn from the code: its tables name the package's modules and the repository's
paths as they are."""

from __future__ import annotations

import re

from conftest import ROOT

LAYOUT = ROOT / "docs" / "layout.md"
PACKAGE = ROOT / "src" / "armbound"


def _tables(text: str) -> list[dict[str, str]]:
    """The page's tables in order, each as first cell (its backquotes removed) -> the rest."""
    tables: list[dict[str, str]] = []
    inside = False
    for line in text.splitlines():
        if not line.startswith("|"):
            inside = False
            continue
        if not inside:
            tables.append({})
            inside = True
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 2 and not set(cells[0]) <= {"-"}:
            tables[-1][cells[0].strip("`")] = " | ".join(cells[1:])
    return tables


def test_every_module_of_the_package_is_listed_and_every_listed_module_exists():
    """The package table's row for each subpackage (and "top level") names exactly the .py files
    in that folder (the subpackages' __init__.py aside): a module added, moved or removed without
    its line in docs/layout.md fails here."""
    paths, rows = _tables(LAYOUT.read_text())
    assert "path" in paths and "package" in rows, "docs/layout.md: the path table, then the package table"
    folders = sorted(p.parent for p in PACKAGE.glob("*/__init__.py"))
    assert folders, PACKAGE
    for folder in [*folders, PACKAGE]:
        key = "top level" if folder == PACKAGE else f"{folder.name}/"
        assert key in rows, f"docs/layout.md has no row for {key}"
        listed = set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*\.py)`", rows[key]))
        present = {p.name for p in folder.glob("*.py")} - ({"__init__.py"} if folder != PACKAGE else set())
        assert listed == present, (
            key,
            "listed, not present:",
            listed - present,
            "present, not listed:",
            present - listed,
        )


def test_every_path_of_the_repository_table_exists():
    """The first table's paths (`README.md`, `docs/`, `.ci/run`, ...) exist, and so does every
    tests/ file it names."""
    rows = _tables(LAYOUT.read_text())[0]
    paths = [p.strip("`") for key in rows if key != "path" for p in re.split(r",\s*", key)]
    assert "README.md" in paths and "src/armbound/" in paths and len(paths) >= 10, paths
    for p in paths:
        assert (ROOT / p).exists(), p
    for name in re.findall(r"`([a-z_]+\.py)`", rows["tests/"]):
        assert (ROOT / "tests" / name).is_file(), name
