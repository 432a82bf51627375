"""``cvarl experiment table2``: the paper's Table 2, learning to shoot and to pass.

Per task: collect exploration data and identify the task's objects by CVA (AIC's orders
and the paper's); train every representation of
:mod:`~cvarl.offboard.experiments.table2_setup` for each seed in parallel processes;
evaluate each greedy policy (and with epsilon = 0.05) on seeded default starts, a
timeout counting as failure; distil the hand-coded controller into each representation
(:mod:`~cvarl.offboard.experiments.distill`) for its expressible ceiling; score the
floor (do nothing, random held actions) and the ceiling (the hand-coded controller on
true state) on the same starts.

Example:
    cvarl experiment table2 --out runs/table2 --seed 0 --seeds 3

Writes ``DIR/config.json``, ``DIR/results.json`` (``{task: {row: {"success", "ci95",
"episodes", ...}}}`` with rows cva, cva_paper, current, window, oracle, floor, random,
ceiling and the paper's figures; a learner's row also holds ``expressible``, its
representation's distilled copy, printed as the ``copy`` column), ``DIR/table2.txt``,
``DIR/learning_curves.png`` and ``DIR/bundles/TASK-cva_paper-seedS.bundle``: the faithful
learner's unsigned model bundle per seed, ready to sign and push to a robot.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

from cvarl.offboard.experiments.runs import (
    default_processes,
    parallel_map,
    prepare_run_folder,
    write_json,
)
from cvarl.offboard.experiments.table2_report import format_table, plot_curves, summarise
from cvarl.offboard.experiments.table2_setup import (
    CVA_L_MAX,
    REPRESENTATIONS,
    STATE_MAPS,
    TaskModels,
    identify_task,
)
from cvarl.offboard.experiments.table2_work import (
    EVAL_SEED_BASE,
    REFERENCES,
    Job,
    Reference,
    run_job,
    run_reference,
)
from cvarl.shared.cli_args import (
    SEED,
    float_above,
    float_at_least,
    float_in,
    int_at_least,
    int_in,
)

__all__ = ["add_arguments", "run"]

logger = logging.getLogger(__name__)

#: Argument types: a count of something (>= 1) and a share (0..1).
_COUNT = int_at_least(1)
_SHARE = float_in(0, 1)
_DEFAULT_ROWS = ("cva_paper", "cva", "current", "window", "oracle")
#: Full and quick settings; command-line options override them. Both train by episode
#: count, so a run's figures follow from its seed: every row of a task learns from the same
#: number of episodes (what a real robot pays for). The time limit is a guard that only a
#: loaded machine reaches (a row's ``episodes`` then falls short). Bounded by 40 s
#: of wall time instead, a seed's figure moved by up to 18 points between identical runs.
#: 2,500 episodes is about what the CVA rows saw in those 40 s (2,050-2,650). Each
#: checkpoint is scored on 60 validation episodes: with 30, the best of 5 checkpoints was
#: often a lucky one (shooting on CVA, seed 5: 74.3% evaluated; with 60, 87.0%, and 86.8%
#: against 84.9% over seeds 4-7, seeds 0-3 unchanged; docs/results/table2_lost_memory.md).
_FULL = {
    "seeds": 3,
    "samples": 20_000,
    "train_episodes": 2_500,
    "train_time_s": 150.0,
    "eval_episodes": 334,
    "eps_episodes": 60,
    "curve_points": 5,
    "curve_episodes": 60,
    "distill_rounds": 2,
    "distill_starts": 100,
    "copy_episodes": 150,
    "forest_episodes": 200,
}
_QUICK = {
    "seeds": 1,
    "samples": 6_000,
    "train_episodes": 300,
    "train_time_s": 120.0,
    "eval_episodes": 100,
    "eps_episodes": 20,
    "curve_points": 1,
    "curve_episodes": 10,
    "distill_rounds": 2,
    "distill_starts": 20,
    "copy_episodes": 30,
    "forest_episodes": 50,
}
_MAX_STEPS = {"shoot": 300, "pass": 450}
#: Settings passed to every Job unchanged (the others depend on the task or the row).
_JOB_SETTINGS = (
    "train_episodes",
    "train_time_s",
    "eval_episodes",
    "eps_episodes",
    "curve_points",
    "curve_episodes",
    "lem",
    "distill_rounds",
    "distill_starts",
    "copy_episodes",
    "keep_best",
    "demo_sweeps",
)
#: Rows that keep the paper's learner: tabular Q exploring on its own.
_FAITHFUL_ROWS = ("cva_paper", "current_3bin")
#: Teacher-guided exploration of the other rows (see episodes.Guide).
_GUIDE_RATE = 0.3
#: Backward replays of each lesson (see table2_work.Job).
_DEMO_SWEEPS = 3
#: Polyak averaging of the rows other than the faithful ones (see table2_work.Job): the
#: greedy policy is that of an average over about the last 100 training episodes' weights.
#: Their greedy policy swings between checkpoints (shooting on CVA: 0.77 to 0.40 of the
#: validation starts between the last two); with the average, shooting on CVA scored 80.5%
#: against 79.3% (4 seeds), and with actions held at most 3 steps 85.8% against 82.0%
#: (every seed higher; docs/results/table2_current_frame.md).
_AVERAGE_RATE = 0.01
#: Settings that differ by task, chosen on validation starts (docs/results/table2_learner.md):
#: action holding's cap in control steps (every row; see episodes.HoldConfig), the share of
#: training episodes that are lessons and persistent advantage learning's k (the rows other
#: than the faithful ones). A shooter must steer finely: a held action turns the robot by
#: up to 57 degrees in 15 steps, and the hand-coded controller itself, held like the
#: learner, shot 58-66% at a cap of 15 and 80-88% at 5 (on the first shooting task; on
#: today's rolling ball, 95% at 5). With the forest, shooting on CVA states at a cap of 3
#: scored 82.0% against 79.3% at 5 and 79.4% at 2; with Polyak averaging too, 85.8%
#: against 80.5% at 5, every one of 4 seeds higher (docs/results/table2_current_frame.md).
#: Passing did better at 15, without lessons or the action gap. The imitation margin
#: (DQfD's large-margin loss on the teacher's label at every guided decision): with tiles,
#: 0.1 was the best of 0.03, 0.1 and 0.3 on both tasks; with the forest, shooting on CVA
#: states gained at 1.0 on 4 of 4 seeds (74.8% mean against 64.6% at 0.1; 3.0: 71.7% on 2
#: of them) and passing did not (83.2% against 84.9%, 2 seeds;
#: docs/results/table2_forest.md). The lost memory (the frames since the ball was seen and
#: the last action in the forest's input while it is unseen): shooting on CVA states over
#: identification seeds 0, 10 and 20 scored 90.8, 89.1 and 85.8% with it, 85.8, 82.3 and
#: 78.6% without (seeds 0-3); passing on CVA states 76.9% against 89.0% (seeds 0-2;
#: docs/results/table2_lost_memory.md).
_PER_TASK = {
    "shoot": {
        "hold_cap_steps": 3,
        "demo_rate": 0.2,
        "action_gap": 0.5,
        "imitation_margin": 1.0,
        "lost_memory": 1,
    },
    "pass": {
        "hold_cap_steps": 15,
        "demo_rate": 0.0,
        "action_gap": 0.0,
        "imitation_margin": 0.1,
        "lost_memory": 0,
    },
}
#: The command-line option of each per-task setting: its type and its help.
_PER_TASK_OPTIONS = {
    "hold_cap_steps": (_COUNT, "most control steps an action is held, every row"),
    "demo_rate": (
        _SHARE,
        "share of training episodes the teacher drives (lessons), rows other than "
        f"{', '.join(_FAITHFUL_ROWS)}; 0: none",
    ),
    "action_gap": (float_at_least(0), "persistent advantage learning's k, guided rows; 0: plain Q"),
    "imitation_margin": (
        float_at_least(0),
        "margin of the large-margin loss on the teacher's labels, guided rows; 0: off",
    ),
    "lost_memory": (
        int_in(0, 1),
        "1: while the ball is unseen, the forest's input holds the frames since it was "
        "seen and the last action, forest rows; 0: off",
    ),
}
#: Learner settings of the rows other than the faithful ones. Their features are the leaves
#: of a forest fitted to the teacher's actions (cvarl.offboard.segmentation): 30 trees,
#: leaves of at least 5 recorded steps, fitted to the teacher episodes of the run settings
#: (docs/results/table2_forest.md has the probes); the ball's z also enters along 16 random
#: directions, for oblique splits (shooting on CVA states over identification seeds 0, 10
#: and 20: 86.4, 83.9 and 81.6% with them drawn from one fixed seed, 85.8, 82.3 and 78.6%
#: drawn from each training seed as here, 86.3, 73.7 and 76.9% without; seeds 0-3,
#: docs/results/table2_plateau.md). ``--state-map tiles`` gives the tile
#: coding of the earlier runs instead: coarse tiles (2 deviations of z, 12 tilings), as in
#: 40 s a learner sees about 1,300 episodes and at width 1 it was still learning to reach
#: the default starts (docs/results/table2_tiles.md).
_LEARNER = {
    "gamma": 0.99,
    "alpha": 0.3,
    "trace_lambda": 0.8,
    "epsilon": 0.1,
    "state_map": "forest",
    "forest_trees": 30,
    "forest_min_leaf": 5,
    "forest_directions": 16,
    "tile_width": 2.0,
    "n_tilings": 12,
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add table2's options to ``parser``."""
    parser.add_argument("--out", type=Path, default=Path("runs/table2"), help="run folder")
    parser.add_argument("--seed", type=SEED, default=0, help="base seed of every stream")
    parser.add_argument("--quick", action="store_true", help="reduced run for CI (< 2 min)")
    parser.add_argument("--seeds", type=_COUNT, help="training runs per row (default 3)")
    parser.add_argument("--tasks", nargs="+", choices=("shoot", "pass"), default=["shoot", "pass"])
    parser.add_argument(
        "--rows",
        nargs="+",
        choices=REPRESENTATIONS,
        default=list(_DEFAULT_ROWS),
        help="representations to learn with",
    )
    parser.add_argument("--samples", type=_COUNT, help="identification rows per task (20000)")
    parser.add_argument(
        "--train-episodes",
        type=_COUNT,
        help=f"training episodes per run ({_FULL['train_episodes']}, "
        f"quick {_QUICK['train_episodes']})",
    )
    parser.add_argument(
        "--train-time-s",
        type=float_above(0),
        help=f"training seconds per run at most, a guard ({_FULL['train_time_s']:.0f})",
    )
    parser.add_argument("--eval-episodes", type=_COUNT, help="greedy evaluation episodes per seed")
    parser.add_argument(
        "--guide-rate",
        type=_SHARE,
        help=f"teacher-guided share of training decisions, rows other than "
        f"{', '.join(_FAITHFUL_ROWS)} ({_GUIDE_RATE}; 0: explore alone)",
    )
    parser.add_argument(
        "--demo-sweeps",
        type=int_at_least(0),
        help=f"backward replays of each lesson ({_DEMO_SWEEPS})",
    )
    parser.add_argument(
        "--average-rate",
        type=_SHARE,
        help=f"Polyak averaging's share per training episode, rows other than "
        f"{', '.join(_FAITHFUL_ROWS)} ({_AVERAGE_RATE}; 0: the last weights)",
    )
    parser.add_argument(
        "--state-map",
        choices=STATE_MAPS,
        help=f"features of the rows other than {', '.join(_FAITHFUL_ROWS)}: the leaves of a "
        f"forest fitted to the teacher's actions, or tile coding ({_LEARNER['state_map']})",
    )
    parser.add_argument(
        "--tile-width",
        type=float_above(0),
        nargs="+",
        help=f"tile width in units of z, tile-coded rows; several give each its own tilings "
        f"({_LEARNER['tile_width']})",
    )
    parser.add_argument(
        "--tilings", type=_COUNT, help=f"tilings, tile-coded rows ({_LEARNER['n_tilings']})"
    )
    for key, (kind, text) in _PER_TASK_OPTIONS.items():
        defaults = ", ".join(f"{task} {values[key]}" for task, values in _PER_TASK.items())
        parser.add_argument(
            f"--{key.replace('_', '-')}",
            type=kind,
            help=f"{text} ({defaults}; one value sets every task)",
        )
    parser.add_argument("--processes", type=_COUNT, default=None, help="workers (every core)")


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    settings = dict(_QUICK if args.quick else _FULL)
    for key in ("seeds", "samples", "train_episodes", "train_time_s", "eval_episodes"):
        value = getattr(args, key)
        if value is not None:
            settings[key] = value
    settings.update(
        {
            "seed": args.seed,
            "quick": args.quick,
            "tasks": list(args.tasks),
            "rows": list(args.rows),
            "max_steps": {t: _MAX_STEPS[t] for t in args.tasks},
            "learner": _learner(args, settings.pop("forest_episodes")),
            "per_task": _per_task(args),
            "lem": True,
            "guide_rate": _GUIDE_RATE if args.guide_rate is None else args.guide_rate,
            "keep_best": True,
            "demo_sweeps": _DEMO_SWEEPS if args.demo_sweeps is None else args.demo_sweeps,
            "average_rate": _AVERAGE_RATE if args.average_rate is None else args.average_rate,
            "l_max": CVA_L_MAX,
        }
    )
    return settings


def _learner(args: argparse.Namespace, forest_episodes: int) -> dict[str, Any]:
    learner = {**_LEARNER, "forest_episodes": forest_episodes}
    if args.state_map is not None:
        learner["state_map"] = args.state_map
    if args.tile_width is not None:
        widths = args.tile_width
        learner["tile_width"] = widths[0] if len(widths) == 1 else list(widths)
    if args.tilings is not None:
        learner["n_tilings"] = args.tilings
    return learner


def _per_task(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """Return each task's settings of ``_PER_TASK``, a command-line value overriding all."""
    per_task = {}
    for task in args.tasks:
        chosen = dict(_PER_TASK[task])
        for key in chosen:
            value = getattr(args, key)
            if value is not None:
                chosen[key] = value
        per_task[task] = chosen
    return per_task


def _jobs(task: str, models: TaskModels, settings: dict[str, Any]) -> list[Job]:
    """Return the task's learners: every row for every seed."""
    per_task = settings["per_task"][task]
    jobs = []
    for seed in range(settings["seeds"]):
        for rep in settings["rows"]:
            faithful = rep in _FAITHFUL_ROWS
            jobs.append(
                Job(
                    task=task,
                    rep=rep,
                    seed=settings["seed"] + seed,
                    models=models,
                    max_steps=settings["max_steps"][task],
                    learner={
                        **settings["learner"],
                        "action_gap": per_task["action_gap"],
                        "imitation_margin": per_task["imitation_margin"],
                        "forest_lost_memory": bool(per_task["lost_memory"]),
                    },
                    hold_cap_steps=per_task["hold_cap_steps"],
                    guide_rate=0.0 if faithful else settings["guide_rate"],
                    average_rate=0.0 if faithful else settings["average_rate"],
                    demo_rate=0.0 if faithful else per_task["demo_rate"],
                    **{key: settings[key] for key in _JOB_SETTINGS},
                )
            )
    return jobs


def _identify(args: tuple[str, int, int, int]) -> TaskModels:
    task, samples, seed, l_max = args
    return identify_task(task, n_samples=samples, seed=seed, l_max=l_max)


def _work(item: Job | Reference) -> dict[str, Any]:
    return run_job(item) if isinstance(item, Job) else run_reference(item)


def _write_bundles(folder: Path, jobs: list[dict[str, Any]]) -> None:
    """Write each deployable learner's unsigned bundle (pop it from the job's output)."""
    for job in jobs:
        data = job.pop("bundle", None)
        if data is not None:
            folder.mkdir(exist_ok=True)
            (folder / f"{job['task']}-{job['rep']}-seed{job['seed']}.bundle").write_bytes(data)


def run(args: argparse.Namespace) -> int:
    """Run the experiment and write the run folder; returns the exit status."""
    settings = _settings(args)
    processes = args.processes or default_processes()
    out = prepare_run_folder(args.out, "table2", settings)
    started = time.perf_counter()
    logger.info(
        "table2: %s run into %s; identifying %s by CVA from %d exploration samples each",
        "quick" if args.quick else "full",
        out,
        " and ".join(args.tasks),
        settings["samples"],
    )
    models = parallel_map(
        _identify,
        [
            (t, settings["samples"], args.seed + i, settings["l_max"])
            for i, t in enumerate(args.tasks)
        ],
        processes=processes,
        desc="identify",
    )
    by_task = {m.task: m for m in models}
    work: list[Job | Reference] = []
    for task in args.tasks:
        work.extend(_jobs(task, by_task[task], settings))
        first = EVAL_SEED_BASE + args.seed * settings["eval_episodes"]
        seeds = tuple(range(first, first + settings["seeds"] * settings["eval_episodes"]))
        work.extend(
            Reference(task, name, seeds, settings["max_steps"][task]) for name in REFERENCES[task]
        )
    logger.info(
        "table2: training %d learner(s) (%s; %d seed(s), %d episodes each) and scoring %d "
        "reference(s)",
        sum(isinstance(w, Job) for w in work),
        ", ".join(args.rows),
        settings["seeds"],
        settings["train_episodes"],
        sum(isinstance(w, Reference) for w in work),
    )
    outputs = parallel_map(_work, work, processes=processes, desc="learn and evaluate")
    logger.info("table2: writing the table, bundles and learning curves")
    jobs = [o for o in outputs if "rep" in o]
    _write_bundles(out / "bundles", jobs)
    references = [o for o in outputs if "name" in o]
    results = summarise(jobs, references)
    for task, task_models in by_task.items():
        results[task]["orders"] = {
            name: {"aic": list(o["aic"]), "paper": list(o["paper"])}
            for name, o in task_models.orders.items()
        }
        results[task]["identification_samples"] = task_models.n_samples
    write_json(out / "results.json", results)
    rows = {
        task: {k: v for k, v in entries.items() if isinstance(v, dict) and "success" in v}
        for task, entries in results.items()
    }
    orders = "; ".join(
        f"{task} {name} AIC {o['aic']} paper {o['paper']}"
        for task, entries in results.items()
        for name, o in entries["orders"].items()
    )
    elapsed = time.perf_counter() - started
    text = (
        f"{format_table(rows)}\n\norders (l, n): {orders}\n"
        f"wall time {elapsed:.0f} s on {processes} processes\n"
    )
    (out / "table2.txt").write_text(text, encoding="utf-8")
    plot_curves(rows, out / "learning_curves.png")
    print(text)
    print(f"run folder: {out}")
    return 0
