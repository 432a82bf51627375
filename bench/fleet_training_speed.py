"""The trainer's training speed: its learner on the fleet's game, batched world against pymunk.

The trainer's default learner (tile-coded Q over the robot's canonical states, action
holding, 30% of decisions from the hand-coded teacher, its labels' large-margin step) is
trained on the fleet scenario of each task (the passer against the hand-coded shooter, the
shooter against the hand-coded passer) through :func:`cvarl.offboard.trainer.learning.
sim_training`, once with ``training.world = "pymunk"`` (one episode at a time) and once
with ``"batched"`` (``--envs`` episodes stepped together), on the same estimators and
settings. Figures per task, the median of ``--repeats`` runs: episodes and environment
steps per core-second (this process's CPU time; the kernels run on one thread), and
``ratio`` = batched / pymunk episodes per core-second.

Example:
    .venv/bin/python bench/fleet_training_speed.py --json
    .venv/bin/python bench/fleet_training_speed.py --quick   # under a minute
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence
from dataclasses import replace

from threadpoolctl import threadpool_limits

from cvarl.offboard.experiments.fleet_learning import record_exploration
from cvarl.offboard.trainer.commands import format_table
from cvarl.offboard.trainer.learning import (
    RefitJob,
    TrainSettings,
    identify_objects,
    job_env,
    sim_training,
)
from cvarl.shared.bundle import Estimator

ROBOTS = (("r1", "pass"), ("r2", "shoot"))
IDENTIFICATION_SEEDS = range(900_000, 900_100)


def speed(
    job: RefitJob, estimators: list[Estimator], world: str, episodes: int
) -> tuple[float, float]:
    """Return (episodes, steps) per core-second of one training run in ``world``."""
    job = replace(job, settings=replace(job.settings, world=world))
    _, training = sim_training(job, estimators, job_env(job))
    started = time.process_time()
    progress = training.run(episodes)
    spent = time.process_time() - started
    return progress.episodes / spent, progress.steps / spent


def main(argv: Sequence[str] | None = None) -> int:
    """Measure and print the figures (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small budgets: under a minute")
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure (median)")
    parser.add_argument("--envs", type=int, default=64, help="batched world: envs together")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    budget = {"pymunk": 8 if args.quick else 60, "batched": 64 if args.quick else 640}
    data = record_exploration(1500 if args.quick else 4000, IDENTIFICATION_SEEDS, trial_steps=450)
    settings = TrainSettings(batch_envs=args.envs)
    figures: dict[str, float] = {}
    rows = []
    with threadpool_limits(limits=1):
        for robot, task in ROBOTS:
            job = data[robot].job(robot, task, settings, version=1)
            estimators, _ = identify_objects(job)
            for world in ("pymunk", "batched"):
                runs = [speed(job, estimators, world, budget[world]) for _ in range(repeats)]
                figures[f"{task}_{world}_episodes_per_core_s"] = statistics.median(
                    r[0] for r in runs
                )
                figures[f"{task}_{world}_steps_per_core_s"] = statistics.median(r[1] for r in runs)
            ratio = (
                figures[f"{task}_batched_episodes_per_core_s"]
                / figures[f"{task}_pymunk_episodes_per_core_s"]
            )
            figures[f"{task}_ratio"] = ratio
            rows.append(
                [
                    task,
                    f"{figures[f'{task}_pymunk_episodes_per_core_s']:.1f}",
                    f"{figures[f'{task}_batched_episodes_per_core_s']:.1f}",
                    f"{figures[f'{task}_pymunk_steps_per_core_s']:,.0f}",
                    f"{figures[f'{task}_batched_steps_per_core_s']:,.0f}",
                    f"{ratio:.1f}x",
                ]
            )
    print(
        f"the trainer's tiles learner on the fleet's game; batched: {args.envs} envs; "
        f"median of {repeats}"
    )
    headers = ["task", "pymunk ep/core-s", "batched ep/core-s", "pymunk steps/core-s"]
    print(format_table([*headers, "batched steps/core-s", "ratio"], rows))
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
