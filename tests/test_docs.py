"""The documentation a user reads: the README and the pages under ``docs/``.

- every Python block of README.md and docs/*.md runs, as written or with the short-horizon
  override declared in the comment line above it, ``<!-- docs-test: OLD -> NEW; ... -->``
  (each OLD must occur in the block, so an override cannot silently stop applying);
- ``mkdocs build --strict`` passes (a broken link, a missing page or an API reference that
  does not resolve fails it);
- the README stays a front page (at most 15 KB), and no file points outside the repository.
"""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
DIRECTIVE = re.compile(r"<!-- docs-test: (.*?) -->\s*\n\s*$")


def python_blocks(path: Path) -> list[tuple[int, str, list[tuple[str, str]]]]:
    """The ```python blocks of `path`: (line, source, overrides), the overrides read from a
    ``<!-- docs-test: OLD -> NEW; ... -->`` line right above the block."""
    text = path.read_text()
    blocks = []
    for m in FENCE.finditer(text):
        before = text[: m.start()]
        line = before.count("\n") + 1
        d = DIRECTIVE.search(before)
        overrides = []
        if d and before[d.start() :].count("\n") == 1:
            for part in d.group(1).split(";"):
                old, new = (s.strip() for s in part.split("->"))
                overrides.append((old, new))
        blocks.append((line, m.group(1), overrides))
    return blocks


BLOCKS = [(p, line, src, ov) for p in PAGES for line, src, ov in python_blocks(p)]


def test_the_block_reader_sees_blocks_and_overrides(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("text\n\n<!-- docs-test: a=1 -> a=2; b -> c -->\n```python\nprint(1)\n```\n\n```python\nx = 2\n```\n```bash\nls\n```\n")
    assert python_blocks(page) == [(4, "print(1)\n", [("a=1", "a=2"), ("b", "c")]), (8, "x = 2\n", [])]


def test_every_page_with_code_has_its_blocks_collected():
    """The README's tour and own-controller example are among the blocks run below."""
    readme = [b for b in BLOCKS if b[0].name == "README.md"]
    assert len(readme) >= 2
    assert len(BLOCKS) >= 5


@pytest.mark.slow
@pytest.mark.parametrize("path, line, source, overrides", BLOCKS, ids=[f"{p.relative_to(ROOT)}:{line}" for p, line, _, _ in BLOCKS])
def test_python_block_runs(path, line, source, overrides, tmp_path, monkeypatch, capsys):
    for old, new in overrides:
        assert old in source, f"{path.name}:{line}: the override {old!r} -> {new!r} no longer applies"
        source = source.replace(old, new)
    monkeypatch.chdir(tmp_path)  # a block may write its outputs into the working folder
    exec(compile(source, f"{path.relative_to(ROOT)}:{line}", "exec"), {"__name__": "__docs__"})
    assert capsys.readouterr().out.strip(), "each block prints what it computed"


def test_readme_is_a_front_page():
    size = len((ROOT / "README.md").read_bytes())
    assert size <= 15 * 1024, f"README.md is {size} bytes; at most 15 KB (move the rest into docs/)"


#: The paths outside the repository that no file may name (joined here, so that this file
#: does not name them itself).
NEEDLES = ("/".join(("..", "shared")), "/".join(("", "work", "shared")))


def test_nothing_points_outside_the_repository():
    """The project's files stand alone: the reading notes are docs/NOTES.md, not a path
    beside the repository."""
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    bad = []
    for rel in tracked:
        if not rel.endswith((".py", ".md", ".toml", ".yml", ".cfg", ".txt")):
            continue
        text = (ROOT / rel).read_text(errors="replace")
        for needle in NEEDLES:
            if needle in text:
                bad.append(f"{rel}: {needle}")
    assert not bad, "\n".join(bad)


def test_license_is_the_one_pyproject_names():
    import tomllib

    license = (ROOT / "LICENSE").read_text()
    assert license.startswith("MIT License")
    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["license"] == {"text": "MIT"}


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None, reason='mkdocs is not installed (pip install -e ".[docs]")')
def test_mkdocs_build_strict(tmp_path):
    """The site builds with no warning: every page in the nav, every link and anchor
    resolving, every API page's object found by mkdocstrings."""
    env = {"NO_MKDOCS_2_WARNING": "1", "PATH": str(Path(sys.executable).parent)}
    out = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert (tmp_path / "site" / "api" / "simulation" / "index.html").is_file()
    pages = {p.name for p in (ROOT / "docs").glob("*.md")}
    nav = (ROOT / "mkdocs.yml").read_text()
    assert not [p for p in pages if p not in nav], "pages missing from the nav of mkdocs.yml"
