"""The documentation runs as written: README.md and docs/*.md.

The rules, stated for contributors in docs/index.md ("For contributors: the code blocks run"):

- A ```bash block runs with ``bash -e``. Each page has its own temporary folder holding copies of
  the repository's examples/, urdf/ and tests/data/; its bash blocks run there, in order, so they
  read as commands typed in the repository root and cannot write into it. ``$ARMBOUND_REPO``
  names the repository.
- A ```python block runs in a subprocess from the repository root.
- Both get ``MPLBACKEND=Agg`` and ``PATH`` = the virtualenv's bin folder (that of
  ``sys.executable``), /usr/bin and /bin, and must exit with status 0.
- A bash or python block right after a line ``<!-- not run: REASON -->`` is not run.
- ```text blocks are not run; ```toml blocks must parse. No other kind of fence is allowed.
- docs/gains.md is what ``python -m armbound.io.schema_doc`` prints; relative links and their
  anchors resolve inside the repository.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import ROOT

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DOCS = ROOT / "docs"
README = ROOT / "README.md"
PAGES = [README, *sorted(DOCS.glob("*.md"))]
RUNNABLE = ("bash", "python")
KINDS = ("bash", "python", "text", "toml")
#: What a page's bash blocks find in their folder: copies of these repository folders.
COPIED = ("examples", "urdf", "tests/data")
BLOCK_TIMEOUT = 120  # [s]
FENCE = re.compile(r"^( *)```([A-Za-z0-9_+-]*)\s*$")
NOT_RUN = re.compile(r"^\s*<!--\s*not run:(.*?)-->\s*$")
REGENERATE = "python -m armbound.io.schema_doc > docs/gains.md"


@dataclass
class Block:
    page: Path
    line: int  # the opening fence's line, from 1
    lang: str
    code: str
    not_run: str | None  # the reason of a <!-- not run: ... --> marker right before the fence

    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks(page: Path) -> list[Block]:
    """The fenced code blocks of a page; an unclosed fence is an error."""
    lines = page.read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, lang, start = len(m.group(1)), m.group(2), i
        i += 1
        body = []
        while i < len(lines) and not (FENCE.match(lines[i]) and lines[i].strip() == "```"):
            body.append(lines[i][indent:] if lines[i][:indent].strip() == "" else lines[i])
            i += 1
        if i == len(lines):
            raise AssertionError(f"{page.relative_to(ROOT)}:{start + 1}: a code block that is never closed")
        marker = NOT_RUN.match(lines[start - 1]) if start > 0 else None
        out.append(Block(page, start + 1, lang, "\n".join(body) + "\n", marker.group(1).strip() if marker else None))
        i += 1
    return out


def _env() -> dict[str, str]:
    return {"MPLBACKEND": "Agg", "PATH": f"{Path(sys.executable).parent}:/usr/bin:/bin", "ARMBOUND_REPO": str(ROOT)}


def _workdir(tmp_path: Path) -> Path:
    for name in COPIED:
        shutil.copytree(ROOT / name, tmp_path / name, symlinks=True)
    return tmp_path


def _run(block: Block, workdir: Path) -> str | None:
    """Run one block; None when it passes, else what went wrong."""
    if block.lang == "python":
        argv, cwd = [sys.executable, "-c", block.code], ROOT
    else:
        argv, cwd = ["bash", "-e", "-c", block.code], workdir
    try:
        proc = subprocess.run(argv, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=BLOCK_TIMEOUT)
    except subprocess.TimeoutExpired:
        return f"{block.where()} ({block.lang}): did not finish within {BLOCK_TIMEOUT} s"
    if proc.returncode == 0:
        return None
    tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-12:])
    return f"{block.where()} ({block.lang}): exit status {proc.returncode}\n{tail}"


def _failures(page: Path, tmp_path: Path, langs=RUNNABLE) -> list[str]:
    """Run a page's runnable blocks in order, all of them; what went wrong."""
    todo = [b for b in blocks(page) if b.lang in langs and b.not_run is None]
    if not todo:
        return []
    workdir = _workdir(tmp_path) if any(b.lang == "bash" for b in todo) else tmp_path
    return [f for f in (_run(b, workdir) for b in todo) if f is not None]


def _run_page(page: Path, tmp_path: Path, langs=RUNNABLE) -> None:
    failures = _failures(page, tmp_path, langs)
    assert not failures, "\n\n".join(failures)


# -- the README -------------------------------------------------------------------------------


def test_readme_python_blocks_run(tmp_path):
    assert any(b.lang == "python" for b in blocks(README)), "the README has a Python example"
    _run_page(README, tmp_path, ("python",))


def test_readme_bash_blocks_run(tmp_path):
    _run_page(README, tmp_path, ("bash",))


def test_readme_opens_with_the_two_commands():
    text = README.read_text()
    first = re.search(r"```bash\n(.*?)```", text, flags=re.S).group(1)
    commands = [ln for ln in first.splitlines() if ln and not ln.startswith("#")]
    assert commands[0].endswith("pip install . && armbound run")
    assert commands[1].endswith("pip install '.[test]' && pytest")
    ci = (ROOT / ".ci" / "run").read_text()
    assert commands[1] in ci


# -- docs/ ------------------------------------------------------------------------------------


class _OnDemand(dict):
    """A page's failures, run when its test asks for them (under pytest-xdist, whose workers
    already share the cores: a pool in each worker would run every page in each)."""

    def __init__(self, tmp_path_factory) -> None:
        super().__init__()
        self.tmp = tmp_path_factory

    def __missing__(self, page: Path):
        done: Future = Future()
        done.set_result(_failures(page, self.tmp.mktemp(page.stem)))
        self[page] = done
        return done


@pytest.fixture(scope="module")
def page_runs(request, tmp_path_factory):
    """The selected pages' blocks, run two pages at a time (one per core; each page's blocks in
    order), the longest first; a page's test waits for its own. Under pytest-xdist, each page
    runs in its own test instead."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        yield _OnDemand(tmp_path_factory)
        return
    pages = [
        item.callspec.params["page"]
        for item in request.session.items
        if getattr(item, "originalname", "") == "test_docs_blocks_run" and hasattr(item, "callspec")
    ]
    pages.sort(key=lambda p: -sum(b.lang in RUNNABLE and b.not_run is None for b in blocks(p)))
    with ThreadPoolExecutor(max_workers=max(1, min(2, os.cpu_count() or 1))) as pool:
        yield {p: pool.submit(_failures, p, tmp_path_factory.mktemp(p.stem)) for p in pages}


@pytest.mark.parametrize("page", sorted(DOCS.glob("*.md")), ids=lambda p: p.name)
def test_docs_blocks_run(page, page_runs):
    failures = page_runs[page].result()
    assert not failures, "\n\n".join(failures)


def test_blocks_follow_the_rules():
    problems = []
    for page in PAGES:
        lines = page.read_text().splitlines()
        fences = {b.line: b for b in blocks(page)}
        for b in fences.values():
            if b.lang not in KINDS:
                problems.append(f"{b.where()}: a ```{b.lang} block; use one of {', '.join(KINDS)}")
            if b.not_run is not None and b.lang not in RUNNABLE:
                problems.append(f"{b.where()}: a not-run marker before a {b.lang or 'plain'} block, which never runs")
            if b.not_run is not None and not b.not_run:
                problems.append(f"{b.where()}: a not-run marker without its reason")
        for k, line in enumerate(lines, start=1):
            if NOT_RUN.match(line) and (k + 1) not in fences:
                problems.append(f"{page.relative_to(ROOT)}:{k}: a not-run marker that is not right before a block")
    assert not problems, "\n".join(problems)


def test_cli_page_names_every_command_and_flag():
    from armbound.cli import get_argument_parser

    parser = get_argument_parser()
    text = (DOCS / "cli.md").read_text()
    sections = {m.group(1): m.group(2) for m in re.finditer(r"^## armbound (\S+)\n(.*?)(?=^## |\Z)", text, re.S | re.M)}
    missing = [
        f"--{a.dest}"
        for a in parser._actions
        if a.option_strings and a.dest != "help" and f"--{a.dest}" not in sections.get(f"--{a.dest}", "")
    ]
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    for name, sub in commands.items():
        if name not in sections:
            missing.append(f"armbound {name} (no section '## armbound {name}')")
            continue
        for action in sub._actions:
            for flag in action.option_strings:
                if flag.startswith("--") and flag != "--help" and flag not in sections[name]:
                    missing.append(f"armbound {name} {flag}")
    assert not missing, "docs/cli.md does not document: " + ", ".join(missing)


def test_toml_blocks_parse():
    problems = []
    for page in PAGES:
        for b in blocks(page):
            if b.lang == "toml":
                try:
                    tomllib.loads(b.code)
                except tomllib.TOMLDecodeError as exc:
                    problems.append(f"{b.where()}: {exc}")
    assert not problems, "\n".join(problems)


# -- generated and linked ---------------------------------------------------------------------


def test_gains_page_is_generated_from_the_schema():
    from armbound.io.schema_doc import render

    page = (DOCS / "gains.md").read_text()
    expected = render()
    if page != expected:
        old, new = page.splitlines(), expected.splitlines()
        k = next((i for i, (a, b) in enumerate(zip(old, new)) if a != b), min(len(old), len(new)))
        pytest.fail(
            f"docs/gains.md is out of date with the schema (first difference at line {k + 1}); "
            f"regenerate it with `{REGENERATE}`",
            pytrace=False,
        )


def test_schema_doc_runs_as_a_module():
    from armbound.io.schema_doc import render

    proc = subprocess.run(
        [sys.executable, "-m", "armbound.io.schema_doc"],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == render()


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    fenced = {n for b in blocks(page) for n in range(b.line, b.line + b.code.count("\n") + 2)}
    for k, line in enumerate(page.read_text().splitlines(), start=1):
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m and k not in fenced:
            s = _slug(m.group(1))
            seen[s] = seen.get(s, -1) + 1
            if seen[s]:
                seen[f"{s}-{seen[s]}"] = 0
    return set(seen)


def _links(page: Path) -> list[tuple[int, str]]:
    out = []
    fenced = {n for b in blocks(page) for n in range(b.line, b.line + b.code.count("\n") + 2)}
    for k, line in enumerate(page.read_text().splitlines(), start=1):
        if k in fenced:
            continue
        line = re.sub(r"(`+).*?\1", "", line)  # inline code is not a link
        out += [(k, m.group(1)) for m in re.finditer(r"!?\[[^\]]*\]\(([^)\s]+)\)", line)]
    return out


def test_links_resolve():
    problems = []
    for page in PAGES:
        for k, target in _links(page):
            if re.match(r"^[a-z]+:", target):
                continue  # an address outside the repository
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            where = f"{page.relative_to(ROOT)}:{k}: {target}"
            if ROOT not in dest.parents and dest != ROOT:
                problems.append(f"{where}: points outside the repository")
            elif not dest.exists():
                problems.append(f"{where}: no such file")
            elif anchor and (dest.suffix != ".md" or anchor not in _anchors(dest)):
                problems.append(f"{where}: no heading with that anchor")
    assert not problems, "\n".join(problems)


def test_index_lists_every_page():
    linked = {(DOCS / t.partition("#")[0]).resolve() for _, t in _links(DOCS / "index.md") if t.partition("#")[0]}
    missing = [p.name for p in sorted(DOCS.glob("*.md")) if p != DOCS / "index.md" and p.resolve() not in linked]
    assert not missing, f"docs/index.md does not link {', '.join(missing)}"


def test_docs_stand_alone():
    """The docs speak of the repository alone: every Markdown file they name exists in it, no
    relative path points at a folder beside the repository (one a reader's clone would not have),
    and no machine's paths."""
    import re

    in_repo = {p.name for p in ROOT.rglob("*.md") if ".venv" not in p.parts}
    problems = []
    for page in PAGES:
        for k, line in enumerate(page.read_text().splitlines(), start=1):
            for name in re.findall(r"[\w.-]+\.md\b", line):
                if name not in in_repo:
                    problems.append(f"{page.relative_to(ROOT)}:{k}: names {name}, which the repository does not hold")
            for rel in re.findall(r"(?:\.\./)+[\w.-]+", line):
                beside = (ROOT / rel).resolve()
                if beside.exists() and not beside.is_relative_to(ROOT):
                    problems.append(f"{page.relative_to(ROOT)}:{k}: {rel} is a folder beside the repository")
            for word in (str(ROOT), "/home/", "/tmp/"):
                if word in line:
                    problems.append(f"{page.relative_to(ROOT)}:{k}: mentions {word!r}")
    assert not problems, "\n".join(problems)


# -- license and citation ---------------------------------------------------------------------


def test_license_is_bsd_3_clause():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License")
    assert "Copyright (c) 2026, the armbound developers" in text
    assert "Neither the name of the copyright holder nor the names of its" in text
    assert 'license = { text = "BSD-3-Clause" }' in (ROOT / "pyproject.toml").read_text()


def test_citation_names_the_software_and_the_paper():
    yaml = pytest.importorskip("yaml")
    import armbound

    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0"
    assert cff["title"] == "armbound" and cff["license"] == "BSD-3-Clause"
    assert str(cff["version"]) == armbound.__version__
    paper = cff["preferred-citation"]
    assert paper["type"] == "article"
    assert paper["title"] == (
        "Asymmetric Bounded Neural Control for an Uncertain Robot by State Feedback and Output Feedback"
    )
    assert [a["family-names"] for a in paper["authors"]] == ["Kong", "He", "Dong", "Cheng", "Yang", "Li"]
    assert "Kong" in README.read_text() and paper["title"] in " ".join(README.read_text().split())
