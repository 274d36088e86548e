"""Every reference to a file of the repository resolves inside it: the relative links of every tracked markdown
page, and the repository paths (``common/...``, ``papers/...``, ``verify/...``) that pages, docstrings and comments
cite."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
CITED = re.compile(r"(?<![\w./-])((?:common|papers|verify|requirements|docker)/[\w./-]*\w\.(?:py|md|csv|toml|xml|json|png|"
                   r"gif|mp4|txt|sh|cff))\b")
BARE_MD = re.compile(r"(?<![\w./-])([A-Za-z][\w-]*\.md)\b")
# Paths that name what a command writes, or a pattern, not a committed file.
WRITTEN = re.compile(r"(runs|runs-docker)/|<|\*|\{|RUN_DIR|FILE|my_dir")


def _tracked(*patterns: str) -> list[Path]:
    out = subprocess.run(["git", "ls-files", *patterns], cwd=ROOT, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    return [ROOT / p for p in out.stdout.split() if (ROOT / p).exists()]


def broken_links(page: Path) -> list[str]:
    """The relative links of a markdown page whose target does not exist."""
    bad = []
    for m in LINK.finditer(page.read_text(encoding="utf-8")):
        target = m.group(1).split("#", 1)[0]
        if not target or re.match(r"^[a-z]+:", target):
            continue
        if not (page.parent / target).exists():
            bad.append(m.group(1))
    return bad


def missing_citations(path: Path, pages: set[str] | None = None) -> list[str]:
    """The repository paths a file cites (relative to the repository root, or to the file's folder) that do not
    exist, and the markdown pages it names bare (``REFERENCE.md``) that no folder of the repository holds
    (``pages``: the names of the tracked pages). A result file that a not-run claim names as not committed is
    what its command would write, and counts as cited."""
    text = path.read_text(encoding="utf-8", errors="replace")
    bad = []
    for m in CITED.finditer(text):
        p = m.group(1)
        if WRITTEN.search(p) or "no committed" in text[max(0, m.start() - 300):m.start()]:
            continue
        if not ((ROOT / p).exists() or (path.parent / p).exists()):
            bad.append(p)
    if pages is not None:
        bad += [m.group(1) for m in BARE_MD.finditer(text) if m.group(1) not in pages]
    return sorted(set(bad))


def test_every_relative_link_of_every_page_resolves():
    bad = {str(p.relative_to(ROOT)): b for p in _tracked("*.md") if (b := broken_links(p))}
    assert not bad, bad


def test_every_cited_repository_path_exists():
    files = _tracked("*.md", "*.py", "*.toml", "Makefile", "Dockerfile")
    names = {p.name for p in _tracked("*.md")}
    # (a test module's bare page names are the pages it writes in a temporary folder)
    bad = {str(p.relative_to(ROOT)): b for p in files
           if (b := missing_citations(p, None if p.name.startswith("test_") else names))}
    assert not bad, bad


def test_the_checks_find_a_broken_link_and_a_missing_file(tmp_path):
    page = tmp_path / "p.md"
    gone = "common/" + "no_such_module.py"  # (split, so that this file itself cites no missing path)
    page.write_text("[ok](p.md) [gone](nothere.md#x) ![img](img.png) [web](https://example.org) [a](#anchor)\n"
                    f"see `{gone}` and `common/loop.py`\n")
    assert broken_links(page) == ["nothere.md#x", "img.png"]
    assert missing_citations(page) == [gone]
    page.write_text("as the team's REFERENCE.md says; see README.md\n")
    assert missing_citations(page, {"README.md"}) == ["REFERENCE.md"]
