"""The tasks robots learn, and the scenarios they learn them in.

A **task** (``shoot``, ``pass``) names the objects a robot's state is built from, the
event that is its success, and the hand-coded controller that plays it on true state (the
teacher while learning, the ceiling in Table 2). A **scenario** is the situation:

- ``fleet``: the fleet's game (:mod:`cvarl.sim.fleet_game`): the fleet's start draw and
  referee, the partner as it plays in the fleet. A shooter receives the passer's kicks;
  a passer passes to the shooter. What the trainer trains robots on.
- ``table2``: the paper's single-task envs, ``cvarl/Shoot-v0`` (a ball rolling across in
  front of the robot) and ``cvarl/Pass-v0`` (a patrolling receiver), Table 2's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import gymnasium as gym

import cvarl.sim  # noqa: F401  (registers the envs)
from cvarl.shared.errors import ConfigError
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_game import LEARNER_SUCCESS, Partner

__all__ = [
    "MAX_STEPS",
    "ROLES",
    "SCENARIOS",
    "SUCCESS_EVENTS",
    "TASKS",
    "TASK_OBJECTS",
    "TEACHERS",
    "make_env",
    "task_config",
]

TASKS = ("shoot", "pass")
SCENARIOS = ("fleet", "table2")
#: The paper's state objects per task (§5.1.1: "the ball and the goal"; §5.1.2).
TASK_OBJECTS = {"shoot": ("ball", "goal"), "pass": ("ball", "robot")}
#: The fleet role that plays each task.
ROLES = {"shoot": "shooter", "pass": "passer"}
#: The hand-coded true-state controller of each task (:func:`cvarl.sim.behaviors.make_behavior`):
#: the behaviour named after the role.
TEACHERS = dict(ROLES)
#: The event that is each task's success (the fleet's referee's, Table 2's envs' alike).
SUCCESS_EVENTS = {task: LEARNER_SUCCESS[role] for task, role in ROLES.items()}
#: Table 2's episode timeout per task, control steps.
MAX_STEPS = {"shoot": 300, "pass": 450}
_TABLE2_ENVS = {"shoot": "cvarl/Shoot-v0", "pass": "cvarl/Pass-v0"}
_FLEET_ENVS = {"shoot": "cvarl/FleetShoot-v0", "pass": "cvarl/FleetPass-v0"}


def task_config(max_steps: int, receiver: str | None = None) -> SimConfig:
    """Return the simulator config with an episode timeout of ``max_steps`` control steps.

    Args:
        max_steps: The timeout.
        receiver: The pass task's receiver behaviour (``env.receiver_behavior``: ``patrol``
            is Pass-v0's, ``crossing`` PassMoving-v0's); ``None`` keeps the default.
    """
    config = SimConfig()
    config = dataclasses.replace(config, env=dataclasses.replace(config.env, max_steps=max_steps))
    return config if receiver is None else config.with_receiver(receiver)


def make_env(
    task: str,
    scenario: str,
    *,
    max_steps: int | None = None,
    objects: Sequence[str] | None = None,
    partner: Partner | None = None,
    receiver: str | None = None,
) -> Any:
    """Return the unwrapped env of a task in a scenario.

    Args:
        task: ``shoot`` or ``pass``.
        scenario: ``fleet`` or ``table2`` (see the module docstring).
        max_steps: Episode timeout; default Table 2's for the task (the fleet's trials are
            450 steps by default, :class:`~cvarl.sim.fleet.FleetConfig`).
        objects: The objects observed; default the env's own (:data:`TASK_OBJECTS` is
            what a robot's state is built from).
        partner: The fleet scenario's other robot; default its hand-coded controller.
        receiver: The table2 pass task's receiver (see :func:`task_config`).

    Raises:
        ConfigError: If the task or scenario is unknown, or a partner is given outside the
            fleet scenario.
    """
    if task not in TASKS:
        raise ConfigError(f"task: expected one of {TASKS}, got {task!r}")
    if scenario not in SCENARIOS:
        raise ConfigError(f"scenario: expected one of {SCENARIOS}, got {scenario!r}")
    config = task_config(MAX_STEPS[task] if max_steps is None else max_steps, receiver)
    if scenario == "table2":
        if partner is not None:
            raise ConfigError("scenario table2: its envs script their other robot; no partner")
        return gym.make(_TABLE2_ENVS[task], config=config, objects=objects).unwrapped
    return gym.make(_FLEET_ENVS[task], config=config, objects=objects, partner=partner).unwrapped
