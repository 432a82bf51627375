"""``cvarl experiment table2``: the paper's Table 2, learning to shoot and to pass.

A run follows the protocol of :mod:`~cvarl.offboard.experiments.protocol`: on the ``test``
split (the default) it identifies each task's objects by CVA from fresh exploration data
per identification, trains every row of :mod:`~cvarl.offboard.experiments.table2_rows`
for each training seed of each identification in parallel processes, with the settings
the tuning chose on the ``validation`` split (``table2_tuned.json``), keeps each
learner's checkpoint that scored best on validation starts, and scores it greedily (and
with epsilon = 0.05) on the run's test starts, a timeout counting as failure. It distils
the hand-coded controller into the main rows' representations
(:mod:`~cvarl.offboard.experiments.distill`) for their expressible ceiling, and scores the
floor (do nothing, random held actions) and the ceiling (the hand-coded controller on true
state) on the union of the same starts.

Example:
    cvarl experiment table2 --out runs/table2

Writes ``DIR/config.json``, ``DIR/results.json`` (``{task: {row: {"success", "ci95",
"ci95_runs", "episodes", "teacher_episodes", "teacher_decisions", ...}}}``, with floor,
random, ceiling, the paper's figures and the comparison of cva with current),
``DIR/table2.txt``, ``DIR/learning_curves.png`` and, where ``cva_paper`` is among the rows,
``DIR/bundles/TASK-cva_paper-runK.bundle``: the faithful learner's unsigned model bundle
per run, ready to sign and push to a robot (``TASK-cva_paper-fitted-runK.bundle`` for
the ``cva_paper/fitted`` row).
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

from cvarl.offboard.experiments.protocol import SPLITS, RunStreams
from cvarl.offboard.experiments.runs import (
    default_processes,
    parallel_map,
    prepare_run_folder,
    write_json,
)
from cvarl.offboard.experiments.table2_report import (
    COMPARED,
    compare,
    format_table,
    plot_curves,
    summarise,
)
from cvarl.offboard.experiments.table2_rows import (
    ROWS,
    TUNED_FILE,
    effective,
    job_fields,
    load_tuned,
    row_settings,
)
from cvarl.offboard.experiments.table2_setup import TaskModels, identify_task
from cvarl.offboard.experiments.table2_work import (
    REFERENCES,
    Job,
    Reference,
    run_job,
    run_reference,
)
from cvarl.offboard.learning.settings import WORLDS
from cvarl.offboard.learning.tasks import MAX_STEPS
from cvarl.shared.cli_args import float_above, int_at_least, int_in

__all__ = [
    "BUDGETS",
    "TASKS",
    "add_arguments",
    "budget_of",
    "identical_rows",
    "identify_runs",
    "jobs_of",
    "references_of",
    "run",
    "run_streams",
    "work",
]

logger = logging.getLogger(__name__)

_COUNT = int_at_least(1)
TASKS = ("shoot", "pass")
#: The rows of a default run: the reward-only learners first (the paper's claim), then the
#: guided learner and behaviour cloning as ablations (the other ablations by ``--rows``).
DEFAULT_ROWS = (
    "cva/alone",
    "current/alone",
    "cva_paper",
    "current_3bin",
    "cva",
    "current",
    "cva/bc",
    "current/bc",
)
#: Rows whose representation's distilled copy is scored (the ``copy`` column).
_COPY_ROWS = ("cva", "current")
#: Full and quick budgets (the tuning uses the full one on validation seeds); command-line
#: options override them. Every learner trains by episode count, so a run's figures follow
#: from its seeds, and every row of a task trained in one world learns from the same
#: number of environment episodes (what a real robot pays for). The time limit is a guard
#: only a loaded machine reaches (a row's ``episodes`` then falls short). ``world``: where
#: the reward-only rows (recipes ``alone`` and ``paper``) train, ``batched_episodes`` each,
#: ``batch_envs`` at a time, keeping the best of ``batched_checkpoints`` scored there on
#: ``batched_checkpoint_starts`` validation starts (the guided rows always train in pymunk,
#: ``train_episodes`` each); ``receiver``: the pass task's (``crossing``: PassMoving-v0;
#: ``patrol``: Pass-v0).
BUDGETS: dict[str, dict[str, Any]] = {
    "full": {
        "identifications": 2,
        "seeds": 5,
        "samples": 20_000,
        "train_episodes": 400,
        "train_time_s": 300.0,
        "eval_episodes": 100,
        "eps_episodes": 20,
        "curve_points": 3,
        "curve_episodes": 30,
        "distill_rounds": 2,
        "distill_starts": 50,
        "copy_episodes": 50,
        "forest_episodes": 100,
        "demo_sweeps": 3,
        "world": "batched",
        "batched_episodes": 10_000,
        "batched_checkpoints": 10,
        "batched_checkpoint_starts": 200,
        "batch_envs": 64,
        "receiver": "crossing",
    },
    "quick": {
        "identifications": 1,
        "seeds": 1,
        "samples": 6_000,
        "train_episodes": 80,
        "train_time_s": 60.0,
        "eval_episodes": 30,
        "eps_episodes": 5,
        "curve_points": 1,
        "curve_episodes": 10,
        "distill_rounds": 1,
        "distill_starts": 10,
        "copy_episodes": 10,
        "forest_episodes": 20,
        "demo_sweeps": 3,
        "world": "batched",
        "batched_episodes": 400,
        "batched_checkpoints": 2,
        "batched_checkpoint_starts": 30,
        "batch_envs": 16,
        "receiver": "crossing",
    },
}
#: Recipes that learn from reward alone: the ones the batched world trains.
_REWARD_ONLY = ("alone", "paper")
#: Budget entries passed to every Job unchanged.
_JOB_BUDGET = (
    "train_time_s",
    "eval_episodes",
    "eps_episodes",
    "distill_starts",
    "copy_episodes",
    "demo_sweeps",
)
#: Per world a job trains in, the budget entries its schedule's knobs come from.
_SCHEDULE_BUDGET = {
    "pymunk": {
        "episodes": "train_episodes",
        "checkpoints": "curve_points",
        "validation_episodes": "curve_episodes",
    },
    "batched": {
        "episodes": "batched_episodes",
        "checkpoints": "batched_checkpoints",
        "validation_episodes": "batched_checkpoint_starts",
    },
}


def add_arguments(parser: argparse.ArgumentParser, *, rows: tuple[str, ...] = DEFAULT_ROWS) -> None:
    """Add table2's options to ``parser`` (``rows``: the default rows)."""
    parser.add_argument("--out", type=Path, default=Path("runs/table2"), help="run folder")
    parser.add_argument(
        "--split",
        choices=tuple(SPLITS),
        default="test",
        help="the protocol's seeds to run on: test (the figures) or validation (tuning)",
    )
    parser.add_argument(
        "--offset",
        type=int_in(0, 9),
        default=0,
        help="identifications of the split to skip: 2 runs fresh ones after a default run",
    )
    parser.add_argument("--quick", action="store_true", help="reduced run for CI (< 2 min)")
    parser.add_argument(
        "--identifications", type=_COUNT, help="identifications per task (full 2, quick 1)"
    )
    parser.add_argument(
        "--seeds", type=int_in(1, 10), help="training seeds per identification (full 5)"
    )
    parser.add_argument(
        "--tasks", nargs="+", choices=TASKS, default=list(TASKS), help="tasks to run (default: all)"
    )
    parser.add_argument(
        "--rows", nargs="+", choices=tuple(ROWS), default=list(rows), help="rows to learn"
    )
    parser.add_argument("--samples", type=_COUNT, help="identification rows per task (20000)")
    parser.add_argument(
        "--train-episodes",
        type=_COUNT,
        help="training episodes per learner trained in pymunk "
        f"({BUDGETS['full']['train_episodes']}, quick {BUDGETS['quick']['train_episodes']})",
    )
    parser.add_argument(
        "--train-time-s",
        type=float_above(0),
        help=f"training seconds per learner at most, a guard "
        f"({BUDGETS['full']['train_time_s']:.0f})",
    )
    parser.add_argument(
        "--eval-episodes", type=_COUNT, help="greedy evaluation episodes per learner (100)"
    )
    parser.add_argument(
        "--world",
        choices=WORLDS,
        help="where the reward-only rows train (batched; the guided rows train in pymunk, "
        "every row is scored in pymunk)",
    )
    parser.add_argument(
        "--batched-episodes",
        type=_COUNT,
        help=f"training episodes per reward-only learner in the batched world "
        f"({BUDGETS['full']['batched_episodes']}, quick {BUDGETS['quick']['batched_episodes']})",
    )
    parser.add_argument(
        "--receiver",
        choices=("crossing", "patrol"),
        help="the pass task's receiver: crossing (PassMoving-v0, the default) or patrol (Pass-v0)",
    )
    parser.add_argument(
        "--tuned",
        type=Path,
        default=TUNED_FILE,
        help="the chosen settings of every tuned row (written by `cvarl experiment "
        "table2-tune`; default: the settings shipped beside the code)",
    )
    parser.add_argument("--processes", type=_COUNT, default=None, help="workers (every core)")


def budget_of(args: argparse.Namespace) -> dict[str, Any]:
    """Return the run's budget: full or quick, with the command line's overrides."""
    budget = dict(BUDGETS["quick" if args.quick else "full"])
    for key in (
        "identifications",
        "seeds",
        "samples",
        "train_episodes",
        "train_time_s",
        "eval_episodes",
        "world",
        "batched_episodes",
        "receiver",
    ):
        value = getattr(args, key)
        if value is not None:
            budget[key] = value
    return budget


def run_streams(split: str, offset: int, budget: dict[str, Any]) -> list[RunStreams]:
    """Return the streams of every run: identification-major, then training seed."""
    return [
        RunStreams.of(SPLITS[split], identification=offset + i, seed=s, tasks=TASKS)
        for i in range(budget["identifications"])
        for s in range(budget["seeds"])
    ]


def jobs_of(
    task: str,
    rows: list[str],
    models: list[TaskModels],
    streams: list[RunStreams],
    budget: dict[str, Any],
    tuned: dict[str, Any],
) -> list[Job]:
    """Return the task's learners: every row in every run.

    Args:
        task: ``shoot`` or ``pass``.
        rows: Names of :data:`~.table2_rows.ROWS`.
        models: Per identification, the task's models.
        streams: Per run (identification-major), its streams.
        budget: The run's budget (:data:`BUDGETS`).
        tuned: ``{task: {row: chosen settings}}``.
    """
    per_identification = budget["seeds"]
    same = identical_rows(task, rows, tuned)
    jobs = []
    for k, stream in enumerate(streams):
        for name in rows:
            if name in same:
                continue
            row = ROWS[name]
            fields = job_fields(row_settings(row, task, tuned), budget["forest_episodes"])
            batched = budget["world"] == "batched" and row.recipe in _REWARD_ONLY
            world = "batched" if batched else "pymunk"
            given = {key: budget[key] for key in _JOB_BUDGET}
            given.update({key: budget[entry] for key, entry in _SCHEDULE_BUDGET[world].items()})
            jobs.append(
                Job(
                    task=task,
                    row=name,
                    rep=row.rep,
                    run=k,
                    seed=stream.learner,
                    streams=stream,
                    models=models[k // per_identification],
                    max_steps=MAX_STEPS[task],
                    lem=True,
                    keep_best=True,
                    distill_rounds=budget["distill_rounds"] if name in _COPY_ROWS else 0,
                    receiver=_receiver(task, budget),
                    world=world,
                    batch_envs=budget["batch_envs"],
                    **fields,
                    **given,
                )
            )
    return jobs


def identical_rows(task: str, rows: list[str], tuned: dict[str, Any]) -> dict[str, str]:
    """Return the ablation rows whose change leaves their tuned row as it was: {row: base}.

    Such a row would repeat its base row's runs (``cva/no-lost-memory`` where the tuning
    already turned the lost memory off, or chose tiles, which never read it): it is not
    run, and the table says so.
    """
    same = {}
    for name in rows:
        row = ROWS[name]
        if row.change and row.tuned_as is not None:
            base = effective(row_settings(ROWS[row.tuned_as], task, tuned))
            if effective(row_settings(row, task, tuned)) == base:
                same[name] = row.tuned_as
    return same


def _receiver(task: str, budget: dict[str, Any]) -> str | None:
    return budget["receiver"] if task == "pass" else None


def _identify(args: tuple[str, int, int, str]) -> TaskModels:
    task, samples, seed, receiver = args
    return identify_task(task, n_samples=samples, seed=seed, receiver=receiver)


def identify_runs(
    split: str, offset: int, tasks: list[str], budget: dict[str, Any], processes: int
) -> tuple[list[RunStreams], dict[str, list[TaskModels]]]:
    """Return every run's streams and, per task, its models per identification."""
    streams = run_streams(split, offset, budget)
    firsts = streams[:: budget["seeds"]]
    identified = parallel_map(
        _identify,
        [
            (t, budget["samples"], s.identification[t], budget["receiver"])
            for t in tasks
            for s in firsts
        ],
        processes=processes,
        desc="identify",
    )
    n = len(firsts)
    return streams, {t: identified[i * n : (i + 1) * n] for i, t in enumerate(tasks)}


def references_of(task: str, streams: list[RunStreams], budget: dict[str, Any]) -> list[Reference]:
    """Return the task's reference policies, scored on the union of the runs' starts."""
    starts = tuple(s for stream in streams for s in stream.evaluation[: budget["eval_episodes"]])
    receiver = _receiver(task, budget)
    return [Reference(task, name, starts, MAX_STEPS[task], receiver) for name in REFERENCES[task]]


def work(item: Job | Reference) -> dict[str, Any]:
    """Run a job or score a reference (in a worker process)."""
    return run_job(item) if isinstance(item, Job) else run_reference(item)


def _write_bundles(folder: Path, jobs: list[dict[str, Any]]) -> None:
    """Write each deployable learner's unsigned bundle (pop it from the job's output)."""
    for job in jobs:
        data = job.pop("bundle", None)
        if data is not None:
            folder.mkdir(exist_ok=True)
            row = job["row"].replace("/", "-")  # an ablation's name is no folder
            (folder / f"{job['task']}-{row}-run{job['run']}.bundle").write_bytes(data)


def run(args: argparse.Namespace) -> int:
    """Run the experiment and write the run folder; returns the exit status."""
    budget = budget_of(args)
    tuned = load_tuned(args.tuned)
    processes = args.processes or default_processes()
    config = {
        "split": args.split,
        "offset": args.offset,
        "quick": args.quick,
        "tasks": list(args.tasks),
        "rows": list(args.rows),
        "budget": budget,
        "tuned_file": str(args.tuned),
        "tuned": tuned,
    }
    out = prepare_run_folder(args.out, "table2", config)
    started = time.perf_counter()
    logger.info(
        "table2: %s run into %s; identifying %s by CVA from %d exploration samples each",
        "quick" if args.quick else "full",
        out,
        " and ".join(args.tasks),
        budget["samples"],
    )
    streams, by_task = identify_runs(args.split, args.offset, list(args.tasks), budget, processes)
    todo: list[Job | Reference] = []
    for task in args.tasks:
        todo.extend(jobs_of(task, list(args.rows), by_task[task], streams, budget, tuned))
        todo.extend(references_of(task, streams, budget))
    logger.info(
        "table2: %s split, training %d learner(s) (%s; %d identification(s) x %d seed(s); "
        "%d episodes each in pymunk, %d each in the %s world for the reward-only rows) and "
        "scoring %d reference(s)",
        args.split,
        sum(isinstance(w, Job) for w in todo),
        ", ".join(args.rows),
        budget["identifications"],
        budget["seeds"],
        budget["train_episodes"],
        budget["batched_episodes"] if budget["world"] == "batched" else budget["train_episodes"],
        budget["world"],
        sum(isinstance(w, Reference) for w in todo),
    )
    outputs = parallel_map(work, todo, processes=processes, desc="learn and evaluate")
    jobs = [o for o in outputs if "row" in o]
    references = [o for o in outputs if "name" in o]
    logger.info("table2: writing the table, bundles and learning curves")
    _write_bundles(out / "bundles", jobs)
    results = summarise(jobs, references)
    for task, models in by_task.items():
        results[task]["orders"] = [
            {name: {k: list(v) for k, v in o.items()} for name, o in m.orders.items()}
            for m in models
        ]
        results[task]["identification_samples"] = budget["samples"]
        results[task]["comparisons"] = [
            c for c in (compare(results[task], *pair) for pair in COMPARED) if c
        ]
        results[task]["identical"] = identical_rows(task, list(args.rows), tuned)
    write_json(out / "results.json", results)
    elapsed = time.perf_counter() - started
    text = (
        f"{format_table(results)}\n\n"
        f"{args.split} split, {budget['identifications']} identification(s) x "
        f"{budget['seeds']} training seed(s) per row; wall time {elapsed:.0f} s on "
        f"{processes} processes\n"
    )
    (out / "table2.txt").write_text(text, encoding="utf-8")
    plot_curves(results, out / "learning_curves.png")
    print(text)
    print(f"run folder: {out}")
    return 0
