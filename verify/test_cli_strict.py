"""The four entry points refuse what a run would silently drop or break on.

Every CLI is called in-process (``main(argv)`` returns the exit code). An autouse fixture replaces the
point where a run would start (``open_run``, the sweep) by an exception, so a check that is missing
fails the test at once instead of training.
"""

from __future__ import annotations

import pytest

import common.lifecycle
import common.loop
import common.sweep
import common.train
import papers.naf_icml16.mb_loop
import papers.naf_icml16.train
import papers.qprop_ipg.loop
import papers.qprop_ipg.train
import papers.tdm_iclr18.train
from common import runs
from common.config import ConfigError, check_flag_groups, given_flags
from papers.tdm_iclr18 import experiments as tdm_experiments

CLIS = {"ddpg": common.train, "naf": papers.naf_icml16.train, "tdm": papers.tdm_iclr18.train,
        "qprop": papers.qprop_ipg.train}


class Started(Exception):
    """A run (or a sweep) would have started: the CLI accepted the command line."""


@pytest.fixture(autouse=True)
def no_training(monkeypatch):
    def started(*args, **kwargs):
        raise Started

    monkeypatch.setattr(common.lifecycle, "open_run", started)  # where every loop opens its run folder
    monkeypatch.setattr(common.sweep, "main", started)


def _error(cli: str, argv: list[str], tmp_path, capsys) -> str:
    """The stderr of a CLI that must refuse ``argv``: exit 2, one line starting ``error:``."""
    rc = CLIS[cli].main(["--runs-root", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def _no_run_folder(tmp_path):
    assert not [p for p in tmp_path.rglob("seed*")], sorted(tmp_path.rglob("*"))


def test_given_flags_reads_every_spelling():
    argv = ["--tdm.max-tau", "3", "--tdm.max_tau=4", "--tdm.no-vectorized", "--seed", "-1", "--", "--ddpg.lr"]
    assert given_flags(argv) == ["tdm.max-tau", "tdm.max-tau", "tdm.no-vectorized", "seed"]
    with pytest.raises(ConfigError, match=r"^--tdm\.no-vectorized does not apply to method 'ddpg'; "
                                          r"its settings are --ddpg\.\*, --loop\.\*$"):
        check_flag_groups(["--tdm.no_vectorized"], ("ddpg", "loop"), ("tdm", "ddpg", "loop"), "ddpg")
    check_flag_groups(["--ddpg.actor-lr=1e-3", "--loop.total-steps", "9"], ("ddpg", "loop"), ("tdm", "ddpg"), "ddpg")


# common/train.py has no foreign group: DDPG reads both of its groups (--agent.*, --loop.*).
@pytest.mark.parametrize("cli", CLIS)
def test_resume_of_a_run_that_is_not_there_is_an_error(cli, tmp_path, capsys):
    """A mistyped --runs-root with --resume used to train from scratch and exit 0."""
    line = _error(cli, ["--budget", "smoke", "--resume"], tmp_path / "no_such_root", capsys)
    assert line.startswith("error: ") and line.endswith("holds no run to resume (no config.json there): check "
                                                        "--runs-root, or leave out --resume to start one")
    assert not (tmp_path / "no_such_root").exists() or not any((tmp_path / "no_such_root").rglob("config.json"))


@pytest.mark.parametrize("cli, argv, message", [
    ("tdm", ["--method", "ddpg", "--tdm.max-tau", "3"],
     "--tdm.max-tau does not apply to method 'ddpg'; its settings are --ddpg.*, --loop.*"),
    ("tdm", ["--method", "model_based", "--ddpg.actor-lr=1e-4"],
     "--ddpg.actor-lr does not apply to method 'model_based'; its settings are --mb.*, --loop.*"),
    ("tdm", ["--method", "her", "--tdm.no-vectorized"],
     "--tdm.no-vectorized does not apply to method 'her'; its settings are --her.*, --ddpg.*, --loop.*"),
    ("tdm", ["--method", "tdm", "--her.action_l2", "0"],
     "--her.action-l2 does not apply to method 'tdm'; its settings are --tdm.*, --ddpg.*, --loop.*"),
    ("naf", ["--method", "naf", "--ddpg.actor-lr", "0.5"],
     "--ddpg.actor-lr does not apply to method 'naf'; its settings are --naf.*, --loop.*"),
    ("naf", ["--method", "ddpg", "--naf.lr=1e-2"],
     "--naf.lr does not apply to method 'ddpg'; its settings are --ddpg.*, --loop.*"),
    ("naf", ["--method", "naf_p", "--mb.rollout-length", "5"],
     "--mb.rollout-length does not apply to method 'naf_p'; its settings are --naf.*, --loop.*"),
    ("naf", ["--task", "reacher_single", "--method", "imr-tvlg", "--mb.model", "nn"],
     "--mb.model does not apply to method 'imr-tvlg': an Algorithm 2 method names its model"),
    ("qprop", ["--method", "trpo-pi", "--ipg.critic-lr", "1e-3"],
     "--ipg.critic-lr does not apply to method 'trpo-pi': it fits no critic Q_w (nu = 0.0, cv = 'none')"),
    ("qprop", ["--method", "trpo-pi", "--ipg.cv-before-fit"],
     "--ipg.cv-before-fit does not apply to method 'trpo-pi'"),
])
def test_a_flag_the_method_does_not_read_is_an_error(cli, argv, message, tmp_path, capsys):
    assert message in _error(cli, argv, tmp_path, capsys)
    _no_run_folder(tmp_path)


@pytest.mark.parametrize("cli, method, own, other", [
    ("naf", "imr-tvlg", ("naf", "mb", "loop"), "ddpg"), ("naf", "ddpg", ("ddpg", "loop"), "naf"),
    ("qprop", "ddpg", ("ddpg", "loop"), "ipg"), ("tdm", "model_based", ("mb", "loop"), "tdm"),
])
def test_the_method_comes_first_as_a_subcommand_and_shows_only_its_groups(cli, method, own, other, tmp_path, capsys):
    """``train.py METHOD ...`` is ``--method METHOD``; ``--help`` lists the method's config groups and no other
    (common.train.method_args), and another group's flag is one error line naming the method."""
    with pytest.raises(SystemExit) as e:
        CLIS[cli].main([method, "--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and all(f"{g} options" in out for g in own) and f"{other} options" not in out, out
    rc = CLIS[cli].main([method, "--runs-root", str(tmp_path), f"--{other}.anything", "1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith(f"error: --{other}.anything does not apply to method {method!r}"), err
    with pytest.raises(Started):  # the subcommand form runs the method
        CLIS[cli].main([method, "--runs-root", str(tmp_path), "--budget", "smoke"])


@pytest.mark.parametrize("cli, experiment, argv, flags", [
    ("naf", "table_3_2", ["--naf.lr", "1e-2"], "--naf.lr"),
    ("naf", "table_3_2", ["--seed=3", "--task", "peg", "--method", "ddpg"], "--seed, --task, --method"),
    ("tdm", "fig_5_2", ["--resume", "--tdm.max-tau", "3"], "--resume, --tdm.max-tau"),
    ("qprop", "table_4_2", ["--ipg.step-size", "0.05", "--loop.total-steps", "10"], "--ipg.step-size, --loop.total-steps"),
])
def test_experiment_refuses_the_flags_its_grid_sets(cli, experiment, argv, flags, tmp_path, capsys):
    paper = CLIS[cli].PROG.split("/")[1]
    line = _error(cli, ["--experiment", experiment, "--budget", "smoke", *argv], tmp_path, capsys)
    assert line == (f"error: {flags} cannot be combined with --experiment: the cells of a grid take their settings "
                    f"from the grid (papers/{paper}/experiments.py); --experiment accepts --budget, --workers, "
                    "--runs-root")
    with pytest.raises(Started):  # the flags it accepts reach the sweep
        CLIS[cli].main(["--experiment", experiment, "--budget", "smoke", "--workers", "1", "--runs-root", str(tmp_path)])


@pytest.mark.parametrize("cli", CLIS)
@pytest.mark.parametrize("seed", [["--seed", "-1"], ["--seed=-1"], ["--seed", "4294967295"],
                                  ["--seed", "99999999999999999999"]])
def test_a_seed_outside_32_bits_is_an_error_before_any_folder(cli, seed, tmp_path, capsys):
    """Negative, or past what PRNGKey(seed + 1) keeps (a larger seed would share its keys with a smaller one, or
    overflow in jax after the run folder was made)."""
    value = seed[-1].removeprefix("--seed=")
    line = _error(cli, ["--budget", "smoke", *seed], tmp_path, capsys)
    assert line == (f"error: --seed {value}: a seed must be a whole number from 0 to 4,294,967,294 "
                    "(it seeds 32-bit random keys)")
    _no_run_folder(tmp_path)


@pytest.mark.parametrize("cli, argv, message", [
    ("ddpg", [], "--loop.replay-capacity 10 is below the minibatch size 256 (--agent.batch-size)"),
    ("naf", [], "--loop.replay-capacity 10 is below the minibatch size 64 (--naf.batch-size)"),
    ("naf", ["--method", "ddpg"], "--loop.replay-capacity 10 is below the minibatch size 64 (--ddpg.batch-size)"),
    ("tdm", [], "--loop.replay-capacity 10 is below the minibatch size 64 (--ddpg.batch-size)"),
    ("tdm", ["--method", "her"], "--loop.replay-capacity 10 is below the minibatch size 128 (--ddpg.batch-size)"),
])
def test_a_replay_below_the_batch_size_is_an_error(cli, argv, message, tmp_path, capsys):
    line = _error(cli, [*argv, "--loop.replay-capacity", "10"], tmp_path, capsys)
    assert line == f"error: {message}: the replay must hold at least one minibatch"
    _no_run_folder(tmp_path)


def test_qprop_says_when_it_rounds_total_steps(tmp_path, capsys):
    with pytest.raises(Started):
        papers.qprop_ipg.train.main(["--budget", "smoke", "--loop.total-steps", "2500", "--runs-root", str(tmp_path)])
    assert ("note: --loop.total-steps 2500 rounded up to 3000, a whole number of policy-iteration batches of "
            "1000 steps\n") in capsys.readouterr().err
    with pytest.raises(Started):  # a whole number of batches: no note
        papers.qprop_ipg.train.main(["--budget", "smoke", "--runs-root", str(tmp_path / "b")])
    assert "rounded" not in capsys.readouterr().err


@pytest.mark.parametrize("cli", CLIS)
def test_run_folder_and_os_errors_are_one_line(cli, tmp_path, capsys, monkeypatch):
    root = tmp_path / "a_file"
    root.write_text("")
    line = _error(cli, ["--budget", "smoke", "--runs-root", str(root)], tmp_path, capsys)  # mkdir: OSError or RunError
    assert line.startswith("error: cannot ") and str(root) in line, line

    def unwritable(*args, **kwargs):
        raise PermissionError(13, "Permission denied", "/runs/x/config.json")

    monkeypatch.setattr(common.lifecycle, "open_run", unwritable)
    line = _error(cli, ["--budget", "smoke"], tmp_path, capsys)
    assert line == "error: cannot write /runs/x/config.json: Permission denied"


FIG_5_2 = tdm_experiments.EXPERIMENTS["fig_5_2"]


@pytest.mark.parametrize("budget", list(FIG_5_2.grids))
@pytest.mark.parametrize("method", tdm_experiments.ALGOS)
def test_tdm_single_run_is_the_fig_5_2_cell(budget, method, tmp_path, monkeypatch):
    """config.json of ``train.py --method m --budget b`` equals that of fig_5_2's cell (task, m, seed 0) at b."""
    written = []

    def capture(run_dir, record, resume, meta):
        written.append(runs.read_json_text(runs.json_text(record)))
        raise Started

    monkeypatch.setattr(common.lifecycle, "open_run", capture)
    grid = FIG_5_2.grids[budget]
    assert not grid.task_overrides  # single_run_overrides holds for every task
    cell = next(c for c in grid.cells(FIG_5_2.paper, FIG_5_2.name) if c.method == method and c.seed == 0)
    with pytest.raises(Started):
        tdm_experiments.run_cell(cell, budget, tmp_path / "sweep", False)
    with pytest.raises(Started):
        papers.tdm_iclr18.train.main(["--task", cell.task, "--method", method, "--budget", budget,
                                      "--runs-root", str(tmp_path / "single")])
    sweep_cfg, single_cfg = written
    assert (sweep_cfg.pop("experiment"), single_cfg.pop("experiment")) == ("fig_5_2", "single")
    assert single_cfg == sweep_cfg


@pytest.mark.parametrize("cli", CLIS)
@pytest.mark.parametrize("argv, says", [(["--seed", "abc"], "error: --seed: invalid literal for int()"),
                                        (["--loop.total-steps", "-5"], "error: "),
                                        (["--no-such-flag", "1"], "error: unrecognized arguments: --no-such-flag 1")])
def test_a_rejected_command_line_says_the_one_line_that_matters_first(cli, argv, says, tmp_path, capsys):
    """A value the argument parser rejects: one ``error:`` line first, naming the flag and the allowed values,
    before the parser's box (which repeats it with the flag's help)."""
    with pytest.raises(SystemExit) as exit_:
        CLIS[cli].main(["--runs-root", str(tmp_path), *argv])
    assert exit_.value.code == 2
    first = capsys.readouterr().err.lstrip().splitlines()[0]
    assert first.startswith(says) and first.endswith("(--help lists every flag)"), first
    assert "-5" not in argv or "total_steps = -5 is out of range; allowed [1, inf]" in first
    _no_run_folder(tmp_path)
