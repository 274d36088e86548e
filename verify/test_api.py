"""common.api: a short run of each training loop trained through the experiment registry; its policy,
loaded back from the run folder and evaluated with the loop's test seeds, gives the last logged
``eval_return`` (and final distance) bitwise, and the policy of an earlier checkpoint does not."""

import dataclasses
import json
from typing import NamedTuple

import numpy as np
import pytest

from common import api, runs, sweep
from papers.naf_icml16.mb_loop import MBNAFConfig

SEED = 1


class Case(NamedTuple):
    """A cell of a smoke grid (of ``experiment``; None: the one api.find_cell finds), made shorter by ``overrides``
    (a few hundred env steps or updates) with checkpoints often enough to keep two."""

    method: str
    task: str
    overrides: dict
    experiment: str | None = None


_LOOP = {"loop.total_steps": 300, "loop.learning_starts": 100, "loop.eval_every": 300, "loop.checkpoint_every": 100}
CASES = {
    "common_ddpg": Case("ddpg", "Reacher-v5", {**_LOOP, "loop.eval_episodes": 2}, "ddpg_invpendulum"),  # common's loader
    "ch3_naf": Case("naf", "cartpole", _LOOP),  # common.loop
    "ch3_algorithm2": Case("naf", "reacher_single", _LOOP, "fig_3_4"),  # papers/naf_icml16/mb_loop.py (diag_bn too)
    "ch3_async": Case("w1", "reacher7dof", {"async.total_updates": 200, "async.learning_starts": 100,
                                            "async.eval_every_updates": 100, "async.checkpoint_every_updates": 100}),
    "ch4_trpo": Case("trpo-pi", "HalfCheetah-v5", {"loop.total_steps": 2000, "loop.checkpoint_every_iterations": 1}),  # qprop_ipg/loop.py
    "ch5_tdm": Case("tdm", "reacher7dof", {**_LOOP, "loop.total_steps": 200, "loop.eval_every": 200}),  # Eq. 5.8
    "ch5_her": Case("her", "pusher2d", _LOOP),
    "ch5_model_based": Case("model_based", "pusher2d", _LOOP),  # its updates start after 200 random steps
}


def _logged_eval(res: api.Result, config: dict) -> tuple[int, int]:
    """``(episodes, reset seed of episode 0)`` of the run's last evaluation row (common.api's docstring)."""
    k = res.final["iterations"] if "ipg" in config else len(res.metrics)  # chapter 4: the row's iterations
    return (config.get("loop") or config["async"])["eval_episodes"], config["seed"] + 7919 * k


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``trained(case)``: the :class:`api.Result` of the case's run, trained once per module."""
    done = {}

    def get(case: str) -> api.Result:
        if case not in done:
            c = CASES[case]
            done[case] = api.train(c.method, c.task, seed=SEED, budget="smoke", overrides=c.overrides,
                                   run_dir=tmp_path_factory.mktemp(case) / "run", experiment=c.experiment)
        return done[case]

    return get


@pytest.mark.parametrize("case", list(CASES))
def test_load_policy_reproduces_last_eval(case, trained):
    res = trained(case)
    config = runs.read_json(res.run_dir / "config.json")
    assert config["seed"] == SEED and res.final == res.metrics[-1]
    episodes, seed0 = _logged_eval(res, config)

    returns, dists = api.evaluate(api.load_policy(res.run_dir), None, episodes, seed=seed0)
    assert float(np.mean(returns)) == res.final["eval_return"]
    if res.final.get("eval_final_distance") is not None:
        assert float(np.mean(dists)) == res.final["eval_final_distance"]
    assert float(np.mean(api.evaluate(res.policy, None, episodes, seed=seed0)[0])) == res.final["eval_return"]

    # Power: the policy of the older checkpoint kept, on the same episodes, scores differently.
    steps = [int(m.stem.removeprefix("ckpt_")) for m in runs.list_checkpoints(res.run_dir / "checkpoints")]
    assert len(steps) == 2
    early, _ = api.evaluate(api.load_policy(res.run_dir, step=steps[0]), None, episodes, seed=seed0)
    assert float(np.mean(early)) != res.final["eval_return"]


def test_policy_maps_env_observations_to_env_actions(trained):
    """A goal task's policy takes the env's dict observation and returns an action inside the env's box."""
    res = trained("ch5_tdm")
    env = res.policy.make_env(3)
    obs, _ = env.reset(seed=3)
    a = res.policy(obs)
    assert isinstance(obs, dict) and a.shape == env.action_space.shape and env.action_space.contains(a)
    with pytest.raises(ValueError, match="trained on"):
        api.evaluate(res.policy, "pusher2d", 1)
    for bad in (0, -1, 2.5, True):  # used to return an empty result (0, -1) or fail deep in the loop (2.5)
        with pytest.raises(ValueError, match="must be a whole number >= 1"):
            api.evaluate(res.policy, None, bad)


def test_find_cell():
    exp, cell = api.find_cell("ddpg", "cartpole", "smoke")  # a cell of table_3_2's smoke grid
    assert (exp.name, cell.task, cell.method) == ("table_3_2", "cartpole", "ddpg")
    exp, cell = api.find_cell("tdm", "ant_pos", "smoke")  # fig_5_2's smoke settings hold for every task
    assert exp.paper == "tdm_iclr18" and cell.task == "ant_pos" and dict(cell.overrides)["tdm.goal_candidates"] == 64
    assert api.find_cell("naf", "reacher_single", "smoke")[0].name == "fig_3_4"
    assert api.find_cell("naf-bneval", "reacher_single", "smoke")[0].name == "diag_bn"  # the batch-norm readings
    with pytest.raises(sweep.SweepError, match="different settings"):  # common's cleanrl DDPG vs chapter 5's
        api.find_cell("ddpg", "Hopper-v5", "smoke")
    assert api.find_cell("ddpg", "Hopper-v5", "smoke", experiment="ddpg_invpendulum")[0].name == "ddpg_invpendulum"
    with pytest.raises(sweep.SweepError, match="no grid has the method"):
        api.find_cell("no_such_method", "cartpole", "smoke")


def test_config_from_round_trips_nested_configs():
    cfg = MBNAFConfig(model="true", nn_hidden=(7, 5))
    assert api.config_from(MBNAFConfig, json.loads(runs.json_text(dataclasses.asdict(cfg)))) == cfg


def test_the_evaluate_command_loads_a_run_in_a_fresh_process(trained, tmp_path):
    """``python -m common.api --run`` (``thesis-repro evaluate``) in its own process: the chapters' loaders build
    common.api's Policy even when common.api runs as __main__; a folder without a run is a one-line error."""
    import subprocess
    import sys

    res = trained("ch4_trpo")
    r = subprocess.run([sys.executable, "-m", "common.api", "--run", str(res.run_dir), "--episodes", "1"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stdout.startswith("HalfCheetah-v5: return "), r.stderr
    r = subprocess.run([sys.executable, "-m", "common.api", "--run", str(tmp_path / "none")], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("error: cannot load a policy from"), r.stderr
