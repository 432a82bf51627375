"""Each fleet robot's models as the trainer identifies them from its exploring rows.

Both robots explore on the fleet's trials
(:func:`~cvarl.offboard.experiments.fleet_learning.record_exploration`) and each is
identified exactly as the trainer does it
(:func:`~cvarl.offboard.trainer.learning.identify_objects`, the trainer's default settings),
with the tile coding its ``tiles`` bundle would carry. The experiments that study what a
robot can do with its own view (the action rules, the student) start from these.
"""

from __future__ import annotations

from dataclasses import dataclass

from cvarl.offboard.experiments.fleet_learning import record_exploration
from cvarl.offboard.experiments.protocol import Split
from cvarl.offboard.learning.encoders import TileFeatures
from cvarl.offboard.trainer.learning import TrainSettings, identify_objects
from cvarl.shared.bundle import Estimator
from cvarl.shared.tiles import TileSpec

__all__ = ["FLEET_ROBOTS", "FleetModels", "identify_fleet"]

#: The robots: id, role and task (as the fleet experiment records them).
FLEET_ROBOTS = (("r1", "passer", "pass"), ("r2", "shooter", "shoot"))


@dataclass(frozen=True)
class FleetModels:
    """One robot's identified models and the tile coding its ``tiles`` bundle would carry.

    Attributes:
        robot: The robot's id.
        task: Its task.
        estimators: Its deployed estimators, one per object it observes.
        tiles: The trainer's tile coding over them.
    """

    robot: str
    task: str
    estimators: tuple[Estimator, ...]
    tiles: TileSpec

    @property
    def dims(self) -> tuple[int, ...]:
        """Leading canonical states per object: every deployed one."""
        return tuple(est.n for est in self.estimators)

    @property
    def features(self) -> tuple[int, ...]:
        """Current features per object (its kind's count)."""
        return tuple(est.q for est in self.estimators)


def identify_fleet(samples: int, split: Split, trial_steps: int) -> dict[str, FleetModels]:
    """Record both robots exploring and identify each as the trainer does; by role."""
    settings = TrainSettings()
    data = record_exploration(samples, split.identification, trial_steps=trial_steps)
    models = {}
    for robot, role, task in FLEET_ROBOTS:
        estimators, _ = identify_objects(data[robot].job(robot, task, settings, version=1))
        spec = TileFeatures(
            [est.n for est in estimators],
            n_tilings=settings.n_tilings,
            width=settings.tile_width,
            size=settings.tile_rows,
            seed=settings.seed,
        ).spec
        models[role] = FleetModels(robot, task, tuple(estimators), spec)
    return models
