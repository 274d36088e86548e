"""Chapter 5's generated result blocks (RESULTS.md, REPORT.md) against their committed data, and the tools that make them
(``papers/tdm_iclr18/diagnosis_runs.py``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from common import methods
from papers.tdm_iclr18 import diagnosis_runs as dr
from papers.tdm_iclr18.experiments import METHODS, single_run_overrides

ROOT = Path(__file__).resolve().parents[1]
CH5 = ROOT / "papers" / "tdm_iclr18"
RES = CH5 / "results"
# Each generated block of RESULTS.md and the command (less --page / --block) that makes it.
BLOCKS = {
    "diagnosis": ["table", str(RES / "diagnosis" / "iclr_point.csv"), "--at", "1000", "3000", "5000", "10000", "20000"],
    "compute": ["costs", str(RES / "compute.csv")],
    "fig_5_2_vs_authors": ["compare", str(RES / "fig_5_2_curves.csv"), str(RES / "authors" / "fig_5_2_readoff.csv")],
    "fig_5_3b_vs_authors": ["compare", str(RES / "fig_5_3b_curves.csv"), str(RES / "authors" / "fig_5_3b_readoff.csv")],
}


PAGES = ("RESULTS.md", "REPORT.md")
PAGE_BLOCKS = [(page, block) for page in PAGES for block in sorted(BLOCKS)
               if dr.block_markers(block)[0] in (CH5 / page).read_text(encoding="utf-8")]


def test_the_pages_hold_every_block():
    assert {b for _, b in PAGE_BLOCKS} == set(BLOCKS)


@pytest.mark.parametrize("page, block", PAGE_BLOCKS)
def test_every_generated_block_matches_its_data(page, block):
    path = CH5 / page
    assert dr.main([*BLOCKS[block], "--page", str(path), "--block", block, "--check"]) == 0, (
        f"{page} block {block!r} differs from its data: rerun `python -m papers.tdm_iclr18.diagnosis_runs "
        f"{' '.join(BLOCKS[block])} --page papers/tdm_iclr18/{page} --block {block}`")


def _csv(path: Path, rows: list[str]) -> Path:
    path.write_text("\n".join(rows) + "\n")
    return path


def test_compare_means_stds_and_missing_points(tmp_path):
    curves = _csv(tmp_path / "c.csv", ["budget,task,method,seed,env_steps,episodes,value",
                                       "local,r,tdm,0,1000.0,10,0.5", "local,r,tdm,1,1000.0,10,0.7",
                                       "local,r,tdm,0,3000.0,30,0.2"])
    readoff = _csv(tmp_path / "r.csv", ["figure,task,method,env_steps,distance", "x,r,tdm,1000,0.75",
                                        "x,r,tdm,3000,0.2", "x,r,tdm,5000,0.15"])
    md = dr.compare(curves, readoff).splitlines()
    assert md[2] == "| r | tdm | 2 | 0.60 +- 0.14 / ~0.75 | 0.20 / ~0.20 | - / ~0.15 |"
    page = tmp_path / "p.md"
    begin, end = dr.block_markers("b")
    page.write_text(f"# t\n{begin}\nold\n{end}\ntail\n")
    args = ["compare", str(curves), str(readoff), "--page", str(page), "--block", "b"]
    assert dr.main([*args, "--check"]) == 1  # stale
    assert dr.main(args) == 0 and dr.main([*args, "--check"]) == 0
    assert page.read_text().startswith(f"# t\n{begin}\n\n| task |") and page.read_text().endswith(f"{end}\ntail\n")
    page.write_text(page.read_text().replace("0.60 +- 0.14", "0.61 +- 0.14"))  # a hand edit of one number
    assert dr.main([*args, "--check"]) == 1
    assert dr.main(["compare", str(curves), str(readoff), "--page", str(tmp_path / "none.md"), "--block", "b"]) == 2


def test_changes_names_what_a_run_changed_against_the_default():
    d = METHODS["tdm"].resolve("reacher7dof", methods.group_overrides(single_run_overrides("local", "tdm")))
    cfg = {"method": "tdm", "task": "reacher7dof", "budget": "local", "tdm": dataclasses.asdict(d["tdm"]),
           "agent": dataclasses.asdict(d["ddpg"]), "loop": dataclasses.asdict(d["loop"])}
    assert dr.changes(cfg) == "(default)"
    cfg["tdm"]["reward_scale"] = 100.0
    cfg["loop"]["total_steps"] = 5_000  # a budget field: not a change of the configuration
    assert dr.changes(cfg) == "tdm.reward_scale=100.0"
    del cfg["agent"]["critic_activation"]  # a run from before the field: counts at the field's default
    assert dr.changes(cfg) == "tdm.reward_scale=100.0 ddpg.critic_activation=relu"


def test_costs_take_each_runs_last_evaluation(tmp_path):
    head = ",".join(dr.COLUMNS)
    rows = [head] + [f"fig/r/tdm/seed{k},r,tdm,{k},(default),{s},0.5,1,0,{w}"
                     for k, ws in ((0, (60, 600)), (1, (120, 1200)), (2, (90, 900)))
                     for s, w in zip((1000, 2000), ws, strict=True)]
    md = dr.costs(_csv(tmp_path / "c.csv", rows)).splitlines()
    assert md[2] == "| fig | r | tdm | 3 | 2,000 | 15.0 min (20.0) |"


def test_the_readme_demo_numbers_are_the_committed_demo_run():
    """README.md's `make demo` sentence quotes results/demo/ (its metrics.csv and timing.json), not typed numbers."""
    import csv
    import json

    demo = RES / "demo"
    timing = json.loads((demo / "timing.json").read_text())
    with (demo / "metrics.csv").open(newline="") as fh:
        evals = {int(float(r["env_steps"])): float(r["eval_final_distance"])
                 for r in csv.DictReader(fh) if r["eval_final_distance"]}
    m, s = divmod(timing["demo_s"], 60)
    want = (f"Measured on a fresh clone of commit {timing['commit']}", f"**{timing['install_s']} s** of install",
            f"then **{m}:{s:02d}** of `make demo`", f"**{evals[3000]:.3f}**", f"ending at **{evals[10000]:.3f}** after 10,000")
    text = " ".join((ROOT / "README.md").read_text().split())
    for w in want:
        assert w in text, w
