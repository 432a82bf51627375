"""Table 2's reward-only learner: training speed in the batched world against pymunk.

The ``cva/alone`` row (tile-coded Q over CVA states from reward alone, actions held, LEM,
its tuned settings) of each task is trained through
:func:`cvarl.offboard.experiments.table2_work.run_job` once in the pymunk world (one
episode at a time, Watkins's Q(lambda)) and once in the batched world (``--envs``
episodes stepped together, n-step returns), on the same identification. Figures per
task and world, the median of ``--repeats`` runs: training episodes and environment steps
per second of training wall time (one process, one kernel thread; the checkpoint is one
small evaluation), and ``ratio`` and ``steps_ratio``: batched / pymunk episodes and steps
per second. Steps are the fairer figure: LEM's early starts are short episodes, and the
two worlds' learners reach different difficulties. A full Table 2
run is budgeted from these: its reward-only learners train ``batched_episodes`` each.

Example:
    .venv/bin/python bench/table2_learner_speed.py --json
    .venv/bin/python bench/table2_learner_speed.py --quick   # under a minute
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections.abc import Sequence
from typing import Any

from cvarl.offboard.experiments.table2 import BUDGETS, jobs_of, run_streams
from cvarl.offboard.experiments.table2_rows import load_tuned
from cvarl.offboard.experiments.table2_setup import identify_task
from cvarl.offboard.experiments.table2_work import run_job
from cvarl.offboard.trainer.commands import format_table

ROW = "cva/alone"


def speed(task: str, models: Any, world: str, episodes: int, envs: int) -> tuple[float, float]:
    """Return (episodes, steps) per second of training wall time of one run in ``world``."""
    budget = {
        **BUDGETS["full"],
        "identifications": 1,
        "seeds": 1,
        "world": world,
        "train_episodes": episodes,
        "batched_episodes": episodes,
        "batch_envs": envs,
        "eval_episodes": 1,
        "eps_episodes": 1,
        "curve_points": 1,
        "curve_episodes": 5,
        "batched_checkpoints": 1,
        "batched_checkpoint_starts": 5,
        "train_time_s": 3600.0,
    }
    streams = run_streams("validation", 0, budget)
    (job,) = jobs_of(task, [ROW], [models], streams, budget, load_tuned())
    result = run_job(job)
    return result["train_episodes"] / result["train_s"], result["train_steps"] / result["train_s"]


def main(argv: Sequence[str] | None = None) -> int:
    """Measure and print the figures (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small budgets: under a minute")
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure (median)")
    parser.add_argument("--envs", type=int, default=64, help="episodes stepped together")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    budgets = {"pymunk": 15 if args.quick else 100, "batched": 640 if args.quick else 5000}
    figures: dict[str, float] = {}
    rows = []
    for task in ("shoot", "pass"):
        receiver = BUDGETS["full"]["receiver"]
        models = identify_task(
            task, n_samples=3000 if args.quick else 20_000, seed=0, receiver=receiver
        )
        per_world: dict[str, tuple[float, float]] = {}
        for world, episodes in budgets.items():
            runs = [speed(task, models, world, episodes, args.envs) for _ in range(repeats)]
            eps, steps = (statistics.median(r[i] for r in runs) for i in (0, 1))
            per_world[world] = (eps, steps)
            figures[f"{task}_{world}_episodes_per_s"] = eps
            figures[f"{task}_{world}_steps_per_s"] = steps
            rows.append([task, world, str(episodes), f"{eps:.1f}", f"{steps:,.0f}"])
        for i, key in enumerate(("ratio", "steps_ratio")):
            figures[f"{task}_{key}"] = per_world["batched"][i] / per_world["pymunk"][i]
        ratios = [f"{figures[f'{task}_{key}']:.1f}x" for key in ("ratio", "steps_ratio")]
        rows.append([task, "batched / pymunk", "", *ratios])
    print(format_table(["task", "world", "episodes", "episodes/s", "steps/s"], rows))
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
