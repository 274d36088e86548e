"""The pages' generated blocks (``common.pages``) agree with the committed data; a hand edit inside one fails."""

from __future__ import annotations

import shutil

import pytest

from common import pages


def test_every_committed_page_agrees_with_its_data():
    stale = [p for p in pages.pages() if pages.render(p) != p.read_text(encoding="utf-8")]
    assert not stale, f"out of date (run python -m common.pages): {stale}"


def _page(tmp_path, body: str):
    paper = tmp_path / "papers" / "qprop_ipg"
    (paper / "results").mkdir(parents=True)
    src = pages.ROOT / "papers" / "qprop_ipg" / "results"
    for f in ("table_4_2.csv", "table_4_2_seeds.csv", "table_4_2.md"):
        shutil.copy(src / f, paper / "results" / f)
    page = paper / "RESULTS.md"
    page.write_text(body, encoding="utf-8")
    return page


def test_a_hand_edit_inside_a_block_is_undone_and_a_check_fails(tmp_path, capsys):
    block = (pages.begin_line("table", "table_4_2 tasks=Ant-v5") + "\n" + pages.end_line("table") + "\n"
             + pages.begin_line("provenance", "table_4_2") + "\n" + pages.end_line("provenance") + "\n")
    page = _page(tmp_path, "# Ant\n\n" + block + "prose after\n")
    fresh = pages.render(page, tmp_path)
    assert "| Ant-v5 | qprop-pi | 5 |" in fresh and "HalfCheetah" not in fresh.split("report:table end")[0]
    assert "| full report |" in fresh and fresh.endswith("prose after\n")
    page.write_text(fresh.replace("| Ant-v5 | qprop-pi | 5 | 901", "| Ant-v5 | qprop-pi | 5 | 755"), encoding="utf-8")
    assert pages.render(page, tmp_path) == fresh  # the typed number is replaced by the data's
    assert pages.main([str(page), "--check"]) == 1 and "out of date" in capsys.readouterr().out


@pytest.mark.parametrize("args, says", [("table_4_2 task=Ant-v5", "is not one of tasks=A,B"),
                                        ("no_such_experiment", "is not committed"),
                                        ("table_4_2 tasks=Mars-v0", "has no row")])
def test_a_bad_block_is_one_line_naming_what_is_wrong(tmp_path, capsys, args, says):
    page = _page(tmp_path, pages.begin_line("table", args) + "\n" + pages.end_line("table") + "\n")
    assert pages.main([str(page)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
