"""The user documentation stays true to the code: the README's integrator table names every
registered plugin, the README stays short, every relative link resolves, the quick start
holds its two commands, and no tracked file points at material users do not have.

Fast: reads files only, renders nothing.
"""
from __future__ import annotations

import pathlib
import re
import subprocess
import unicodedata

import pytest

from lightcuts.plugins import BSDFS, INTEGRATORS

REPO = pathlib.Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = sorted((REPO / "docs").glob("*.md"))
MAX_README_BYTES = 15 * 1024
QUICK_START = ("./lc animate --frames 1 --out out/crowd", "./lc test")
#: strings that point at the project's private reference material
PRIVATE = ("../shared", "system.md", "beyond.md")
TRACKED_SUFFIXES = (".py", ".md", ".ipynb", ".xml", ".toml")


def _sections(text: str) -> dict[str, str]:
    """Level-2 sections of a markdown text by heading (code blocks do not start sections)."""
    out, name, body, fenced = {}, "", [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        if not fenced and line.startswith("## "):
            out[name] = "\n".join(body)
            name, body = line[3:].strip(), []
        else:
            body.append(line)
    out[name] = "\n".join(body)
    return out


def _tables(text: str) -> list[list[list[str]]]:
    """Every markdown table in ``text``: its rows (header first, separator dropped) of cells."""
    tables, rows = [], []
    for line in text.splitlines() + [""]:
        line = line.strip()
        if line.startswith("|"):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip("|"))]
            if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                rows.append(cells)
        elif rows:
            tables.append(rows)
            rows = []
    return tables


def _integrator_table() -> list[list[str]]:
    text = README.read_text(encoding="utf-8")
    section = next((body for name, body in _sections(text).items()
                    if name.lower().startswith("integrators")), None)
    assert section is not None, "README.md has no '## Integrators …' section"
    for table in _tables(section):
        if table[0][0].lower() == "plugin":
            return table
    raise AssertionError("README.md's Integrators section has no table whose first column "
                         "is 'plugin'")


def test_integrator_table_names_every_plugin():
    table = _integrator_table()
    names = set()
    for row in table[1:]:
        m = re.match(r"`([A-Za-z0-9_]+)`", row[0])
        assert m, f"integrator table row without a `name` in its first cell: {row}"
        names.add(m.group(1))
    missing = [n for n in INTEGRATORS + BSDFS if n not in names]
    assert not missing, f"README.md's integrator table lacks {missing}"
    unknown = sorted(names - set(INTEGRATORS + BSDFS))
    assert not unknown, f"README.md's integrator table names unregistered plugins {unknown}"


def test_integrator_table_rows_have_parameters():
    for row in _integrator_table()[1:]:
        assert len(row) >= 3 and row[2], f"row without a parameters cell: {row}"


def test_readme_is_short():
    size = README.stat().st_size
    assert size <= MAX_README_BYTES, f"README.md is {size} bytes, over {MAX_README_BYTES}"


def test_quick_start_holds_the_two_commands():
    sections = _sections(README.read_text(encoding="utf-8"))
    quick = next((body for name, body in sections.items()
                  if name.lower().startswith("quick start")), None)
    assert quick is not None, "README.md has no '## Quick start' section"
    blocks = re.findall(r"```[a-z]*\n(.*?)```", quick, re.S)
    assert blocks, "the quick start has no code block"
    commands = [line.split("#")[0].strip() for line in blocks[0].splitlines()]
    commands = [c for c in commands if c]
    assert commands == list(QUICK_START), f"quick start commands are {commands}"


def _tracked_files() -> list[pathlib.Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True,
                             check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    names = [n for n in out.decode("utf-8", "replace").split("\0") if n]
    return [REPO / n for n in names if n.endswith(TRACKED_SUFFIXES)]


def test_no_tracked_file_points_at_private_references():
    offenders = []
    for path in _tracked_files():
        if path == pathlib.Path(__file__).resolve() or not path.is_file():
            continue  # this file names the strings it looks for
        text = path.read_text(encoding="utf-8", errors="replace")
        found = [s for s in PRIVATE if s in text]
        if found:
            offenders.append(f"{path.relative_to(REPO)}: {', '.join(found)}")
    assert not offenders, "files that mention material users do not have:\n" + \
        "\n".join(offenders)


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", lambda m: "_" if m.group() == "_" else "", heading.strip())
    text = "".join(c for c in text.lower()
                   if c in " -_" or unicodedata.category(c)[0] in "LN")
    return text.replace(" ", "-")


def _anchors(path: pathlib.Path) -> set[str]:
    anchors, seen, fenced = set(), {}, False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            fenced = not fenced
        m = None if fenced else re.match(r"#{1,6} (.*)", line)
        if m:
            slug = _slug(m.group(1))
            n = seen.get(slug, 0)
            seen[slug] = n + 1
            anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def _links(text: str) -> list[str]:
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks hold no links
    text = re.sub(r"`[^`\n]*`", "", text)
    return re.findall(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", text)


DOC_FILES = [README] + DOCS + [REPO / "benchmarks" / "README.md"]


@pytest.mark.parametrize("doc", DOC_FILES, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_resolve(doc):
    if not doc.exists():
        pytest.skip(f"{doc.name} does not exist")
    broken = []
    for target in _links(doc.read_text(encoding="utf-8")):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (doc.parent / file_part).resolve() if file_part else doc
        if not dest.exists():
            broken.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(target)
    assert not broken, f"{doc.relative_to(REPO)}: broken links {broken}"


def test_docs_exist_and_readme_links_them():
    text = README.read_text(encoding="utf-8")
    for name in ("docs/design.md", "docs/benchmarks.md"):
        assert (REPO / name).is_file(), f"{name} is missing"
        assert f"]({name})" in text, f"README.md does not link {name}"


def test_module_paths_named_in_docs_exist():
    """Paths like `lightcuts/cut/refine.py` or `benchmarks/scaling.py` named in the docs exist."""
    missing = []
    for doc in [README] + DOCS:
        for path in set(re.findall(r"(?<![\w/.])((?:lightcuts|plugins|crowd|benchmarks|tests|"
                                   r"scenes|notebooks)/[\w/.-]*\w)", doc.read_text("utf-8"))):
            if "*" in path:
                continue
            if not (REPO / path).exists():
                missing.append(f"{doc.name}: {path}")
    assert not missing, "docs name paths that do not exist:\n" + "\n".join(sorted(missing))


def test_parameter_tables_name_every_parameter():
    """Every parameter the plugins read (``p.int("name", …)`` and friends in the shared render
    loop and in plugins/*.py) appears in the README's Integrators section tables."""
    sources = [REPO / "lightcuts" / "integrators" / "base.py"] + sorted((REPO / "plugins").glob("*.py"))
    names = set()
    for src in sources:
        for m in re.finditer(r"\bp\.(?:int|float|bool|choice|string)\(\s*f?\"([A-Za-z0-9_{}]+)\"",
                             src.read_text(encoding="utf-8")):
            names.add(re.sub(r"\{\w+\}", "a", m.group(1)))  # atten_{k} -> atten_a
    assert names, "no Params reads found: the pattern no longer matches the plugins' code"
    text = README.read_text(encoding="utf-8")
    section = next(body for name, body in _sections(text).items()
                   if name.lower().startswith("integrators"))
    cells = " ".join(" ".join(" ".join(row) for row in table) for table in _tables(section))
    missing = sorted(n for n in names if f"`{n}" not in cells)
    assert not missing, f"README.md's parameter tables lack {missing}"
