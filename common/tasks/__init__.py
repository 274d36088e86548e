"""MuJoCo task suite of all three chapters.

Public API::

    from common import tasks
    env = tasks.make("reacher7dof", seed=0)   # seed is required
    tasks.names()                             # every registered name
    tasks.spec("reacher7dof")                 # TaskSpec (horizon, sizes, goal layout)

Conventions every task follows (gymnasium API, terminated vs truncated,
float32 observations, all randomness from ``env.np_random``, GoalEnv dicts,
true-dynamics access) are documented in ``common/tasks/base.py``; the tasks
themselves in ``common/tasks/README.md``. Chapter 3 tasks live in ``ch3.py``
(NAF, Table 3.1), chapter 4 in ``ch4.py`` (IPG, 4.4), chapter 5 in ``ch5.py``
(TDM, 5.5 and B.1.6).

Every task is also a gymnasium environment, registered at import as
``thesis_repro/<name>-v0`` (``gym_registration.py``)::

    import gymnasium
    env = gymnasium.make("thesis_repro/reacher7dof-v0")
    obs, info = env.reset(seed=0)             # the first obs of tasks.make("reacher7dof", 0).reset()
"""

from .base import (
    GoalTask,
    MujocoTask,
    TaskSpec,
    TrueDynamics,
    compile_model,
    dm_control_model,
)
from .registry import (
    UnknownTaskError,
    bench_steps,
    make,
    names,
    random_score,
    register,
    spec,
    task,
)

# Chapter modules register their tasks on import, in chapter order.
from . import ch3, ch4, ch5  # noqa: E402,F401  isort: skip
from .gym_registration import gym_id, register_gymnasium  # noqa: E402  isort: skip

register_gymnasium()  # after the chapters: every name above becomes thesis_repro/<name>-v0

__all__ = [
    "GoalTask",
    "MujocoTask",
    "TaskSpec",
    "TrueDynamics",
    "UnknownTaskError",
    "bench_steps",
    "compile_model",
    "dm_control_model",
    "gym_id",
    "make",
    "names",
    "random_score",
    "register",
    "register_gymnasium",
    "spec",
    "task",
]
