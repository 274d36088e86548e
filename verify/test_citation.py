"""The citation files: ``CITATION.cff`` at the root and in each paper folder, valid Citation File Format 1.2.0
(the keys and types its schema requires, checked here without the network), each naming the thesis."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "CITATION.cff", *sorted((ROOT / "papers").glob("*/CITATION.cff"))]
# CFF 1.2.0 reference types used here (schema.json "definitions.reference.type" has the full list)
TYPES = {"software", "thesis", "conference-paper", "article"}


def _authors_ok(authors) -> bool:
    return isinstance(authors, list) and bool(authors) and all(
        isinstance(a, dict) and (a.get("family-names") or a.get("name")) for a in authors)


def _reference_ok(ref) -> bool:
    return (isinstance(ref, dict) and ref.get("type") in TYPES and isinstance(ref.get("title"), str)
            and _authors_ok(ref.get("authors")) and isinstance(ref.get("year", 0), int))


def test_every_paper_folder_and_the_root_have_one():
    assert {p.parent.name for p in FILES[1:]} == {p.name for p in (ROOT / "papers").iterdir() if p.is_dir()
                                                  and (p / "README.md").exists()}


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_citation_file_is_valid_cff(path):
    cff = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    assert isinstance(cff["message"], str) and isinstance(cff["title"], str) and _authors_ok(cff["authors"])
    assert _reference_ok(cff["preferred-citation"])
    assert all(_reference_ok(r) for r in cff["references"])
    titles = [cff["preferred-citation"]["title"], *(r["title"] for r in cff["references"])]
    assert "Sample-Efficient Deep Reinforcement Learning for Continuous Control" in titles
