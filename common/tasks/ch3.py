"""Chapter 3 (NAF, thesis section 3.3): the ten domains of Table 3.1.

Registered names: ``cartpole``, ``reacher``, ``peg``, ``gripper``,
``gripperM``, ``canada2d``, ``cheetah``, ``swimmer6``, ``ant``, ``walker2d``.

The NAF paper (Gu et al. 2016) took its tasks from Lillicrap et al. (2016,
"DDPG"), whose MuJoCo models and reward code were never published; the
thesis itself gives only the one-line descriptions of Table 3.1 and the
random-agent scores of Table 3.2.  Every task here is therefore our
reconstruction, built from

* the DDPG paper's task notes (its supplementary section 9.2): every task has a small action cost; static-goal
  tasks use a smooth distance-to-goal cost, optionally with a bonus inside a
  small radius; grasping tasks use a "move to payload" plus a "payload to
  target" term; locomotion rewards forward progress, penalises hard impacts
  and gives a negative reward with early termination on falls;
* dm_control suite models where one fits (``ch3_models.py``);
* a reward scale and episode length per task chosen so that a uniform random
  agent scores within a factor of 2 of Table 3.2's "-" column (the
  calibration, ``python -m common.tasks.ch3_tools calibrate``; the table is in
  ``common/tasks/README_ch3.md``).

The modules: ``ch3_base`` (the constants table ``SPECS``, the base class
``Ch3Task`` and the shared reward pieces), ``ch3_manipulation`` (cartpole,
the planar arms, the grippers), ``ch3_locomotion`` (cheetah, walker, swimmer,
ant) and this one, which re-exports every task class and registers the tasks
in the order of ``TASKS``.
"""

from __future__ import annotations

from .base import TaskSpec
from .ch3_base import SPECS, Ch3Spec, Ch3Task, smooth_distance
from .ch3_locomotion import Ant, Cheetah, Swimmer6, Walker2d, _Locomotion, com_velocity
from .ch3_manipulation import (
    Canada2d,
    Cartpole,
    Gripper,
    GripperM,
    Peg,
    Reacher,
    _hand_angle,
    _planar_ik,
    _PlanarArm,
    _segment_distance,
)
from .registry import register

__all__ = [
    "SOURCES", "SPECS", "TABLE_3_2_RANDOM", "TASKS",
    "Ant", "Canada2d", "Cartpole", "Ch3Spec", "Ch3Task", "Cheetah", "Gripper", "GripperM", "Peg", "Reacher",
    "Swimmer6", "Walker2d", "com_velocity", "smooth_distance",
    # private helpers, re-exported for the tests
    "_Locomotion", "_PlanarArm", "_hand_angle", "_planar_ik", "_segment_distance",
]

TASKS: dict[str, type[Ch3Task]] = {
    "cartpole": Cartpole,
    "reacher": Reacher,
    "peg": Peg,
    "gripper": Gripper,
    "gripperM": GripperM,
    "canada2d": Canada2d,
    "cheetah": Cheetah,
    "swimmer6": Swimmer6,
    "ant": Ant,
    "walker2d": Walker2d,
}

SOURCES = {name: row.source for name, row in SPECS.items()}

TABLE_3_2_RANDOM = {name: row.table_3_2_random for name, row in SPECS.items()}
"""Table 3.2, column "-": scores of a random agent (our reading: episode return)."""


def _register_all() -> None:
    if list(TASKS) != list(SPECS) or any(cls.SPEC is not SPECS[name] for name, cls in TASKS.items()):
        raise RuntimeError("ch3: TASKS and SPECS must list the same tasks, each class with its own row")
    for name, cls in TASKS.items():
        lo, hi = cls.reward_range_bound()
        spec = TaskSpec(
            name=name,
            chapter=3,
            horizon=cls.horizon_default,
            obs_dim=cls.OBS_DIM,
            act_dim=cls.ACT_DIM,
            reward_bounds=(float(lo), float(hi)),
            frame_skip=cls.frame_skip_default,
            dt=cls.DT,
            source=SOURCES[name],
            description=(cls.__doc__ or "").strip().splitlines()[0],
        )
        register(spec, cls)


_register_all()
