"""common.cli: the ``thesis-repro`` console script runs the very ``main`` of each command it names."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import common.claims
import common.report
import common.sweep
import common.train
import papers.naf_icml16.train
import papers.qprop_ipg.train
import papers.tdm_iclr18.train
from common import cli


def test_every_chapter_cli_is_registered_and_resolves_to_its_main():
    want = {"ddpg": common.train.main, "naf": papers.naf_icml16.train.main, "qprop": papers.qprop_ipg.train.main,
            "tdm": papers.tdm_iclr18.train.main}
    got = {k: cli._load(v) for k, v in cli.trainers().items()}
    assert got == want
    assert cli._load(cli.SHARED["sweep"]) is common.sweep.main and cli._load(cli.SHARED["report"]) is common.report.main
    assert cli._load(cli.SHARED["claims"]) is common.claims.main
    assert callable(cli._load(cli.SHARED["evaluate"])) and callable(cli._load(cli.SHARED["show"]))


def test_a_subcommand_prints_what_the_module_prints(capsys):
    assert cli.main(["sweep", "--list"]) == 0
    via_cli = capsys.readouterr().out
    assert common.sweep.main(["--list"]) == 0
    assert capsys.readouterr().out == via_cli and "fig_5_2" in via_cli and "table_4_2" in via_cli


def test_unknown_commands_and_chapters_are_one_line_errors(capsys):
    assert cli.main(["trian"]) == 2
    assert capsys.readouterr().err.strip() == ("error: unknown command 'trian'; known: train, sweep, report, claims, "
                                               "evaluate, show")
    assert cli.main(["train", "ch6"]) == 2
    assert "one of ['ddpg', 'naf', 'qprop', 'tdm']; got 'ch6'" in capsys.readouterr().err
    assert cli.main([]) == 2 and "thesis-repro train CHAPTER" in capsys.readouterr().out


def test_the_installed_console_script_runs():
    """The script pyproject.toml installs (``pip install -e .``) reaches a chapter's CLI: its --help exits 0."""
    exe = shutil.which("thesis-repro", path=str(Path(sys.executable).parent))
    assert exe, "thesis-repro is not installed beside this Python (pip install --no-deps -e .)"
    r = subprocess.run([exe, "train", "qprop", "--help"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "--method" in r.stdout, r.stderr
