"""``cvarl experiment table2-tune``: choose each tuned row's settings on validation seeds.

Every tuned row (cva, current and their learners without a teacher; see
:mod:`~cvarl.offboard.experiments.table2_rows`) gets the same search from its recipe's
start, with the same budget per candidate:

1. Score the start and every single change of one knob of the recipe's
   :data:`~cvarl.offboard.experiments.table2_rows.KNOBS` to each of its other values
   (a knob that does nothing for the row's representation, as the lag cap for the current
   observation, is left out: that row scores one candidate fewer).
2. If two or more changes beat the start, score them all together.
3. Choose the best scored candidate; the start wins ties.

A candidate is trained and scored as a full run's learner (the ``full`` budget of
:data:`~cvarl.offboard.experiments.table2.BUDGETS`, with ``--identifications`` x
``--seeds`` runs, default 1 x 2), on the validation split only: its identifications,
learner seeds, training and teacher starts and evaluation starts are all validation ones.

Example:
    cvarl experiment table2-tune --out runs/table2-tune

Writes ``DIR/tuned.json`` (``{"split", "budget", "tuned_here", "kept_from",
"chosen": {task: {row: settings}}, "probes": {task: {row: [{"change", "success",
"per_run", "round"}]}}}``) and
``DIR/tuning.txt``. Rows not tuned in the run keep their settings from ``--base`` (the
shipped file by default), so a run of some rows still writes every row's settings. Copy
``tuned.json`` to ``offboard/experiments/table2_tuned.json`` to make its choices the
default of ``cvarl experiment table2``.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from cvarl.offboard.experiments.runs import (
    default_processes,
    parallel_map,
    prepare_run_folder,
    write_json,
)
from cvarl.offboard.experiments.table2 import (
    BUDGETS,
    TASKS,
    identify_runs,
    jobs_of,
    work,
)
from cvarl.offboard.experiments.table2_rows import (
    KNOBS,
    ROWS,
    TUNED_FILE,
    applies,
    load_tuned,
    start_settings,
)
from cvarl.offboard.experiments.table2_setup import TaskModels
from cvarl.shared.cli_args import int_in

__all__ = ["DEFAULT_TUNED", "TUNED_ROWS", "add_arguments", "candidates", "run"]

logger = logging.getLogger(__name__)

#: The rows whose settings are chosen here; every other learner row takes one of theirs.
TUNED_ROWS = tuple(name for name, row in ROWS.items() if row.tuned_as == name)
#: The rows tuned by default: those a default ``table2`` run learns with.
DEFAULT_TUNED = ("cva", "current", "cva/alone", "current/alone")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add table2-tune's options to ``parser``."""
    parser.add_argument("--out", type=Path, default=Path("runs/table2-tune"), help="run folder")
    parser.add_argument(
        "--tasks", nargs="+", choices=TASKS, default=list(TASKS), help="tasks to run (default: all)"
    )
    parser.add_argument(
        "--rows", nargs="+", choices=TUNED_ROWS, default=list(DEFAULT_TUNED), help="rows to tune"
    )
    parser.add_argument(
        "--identifications", type=int_in(1, 10), default=1, help="identifications per task (1)"
    )
    parser.add_argument(
        "--seeds", type=int_in(1, 10), default=2, help="training seeds per identification (2)"
    )
    parser.add_argument(
        "--quick", action="store_true", help="the quick budget (checks the search, not settings)"
    )
    parser.add_argument(
        "--base",
        type=Path,
        default=TUNED_FILE,
        help="tuned settings the rows not tuned here keep in tuned.json (default: the shipped "
        "file; a missing file keeps none)",
    )
    parser.add_argument("--processes", type=int_in(1, 256), default=None, help="workers")


def candidates(row: str, task: str) -> list[dict[str, Any]]:
    """Return round 1 of a row's search: the start (no change), then each single change."""
    spec = ROWS[row]
    start = start_settings(spec.recipe, task)
    changes: list[dict[str, Any]] = [{}]
    for knob, values in KNOBS[spec.recipe].items():
        if not applies(knob, spec.rep):
            continue
        changes.extend({knob: value} for value in values if value != start[knob])
    return changes


def _candidate_jobs(
    task: str,
    row: str,
    changes: list[dict[str, Any]],
    models: list[TaskModels],
    streams: list[Any],
    budget: dict[str, Any],
) -> list[Any]:
    """Return the jobs of every candidate of one row (candidate-major, then run)."""
    return [
        job
        for change in changes
        for job in jobs_of(task, [row], models, streams, budget, {task: {row: change}})
    ]


def _round(
    plan: list[tuple[str, str, list[dict[str, Any]]]],
    by_task: dict[str, list[TaskModels]],
    streams: list[Any],
    budget: dict[str, Any],
    processes: int,
    desc: str,
) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Score every (task, row, candidates) of ``plan`` in one pool; per row its probes."""
    todo = [
        _candidate_jobs(task, row, changes, by_task[task], streams, budget)
        for task, row, changes in plan
    ]
    outputs = parallel_map(
        work, [job for jobs in todo for job in jobs], processes=processes, desc=desc
    )
    probes: dict[tuple[str, str], list[dict[str, Any]]] = {}
    at = 0
    runs = len(streams)
    for task, row, changes in plan:
        probes[(task, row)] = []
        for change in changes:
            done = outputs[at : at + runs]
            at += runs
            pooled = [s for out in done for s in out["greedy"]]
            probes[(task, row)].append(
                {
                    "change": change,
                    "success": float(np.mean(pooled)),
                    "per_run": [float(np.mean(out["greedy"])) for out in done],
                }
            )
    return probes


def run(args: argparse.Namespace) -> int:
    """Run the search and write the run folder; returns the exit status."""
    budget = {
        **BUDGETS["quick" if args.quick else "full"],
        "identifications": args.identifications,
        "seeds": args.seeds,
        "distill_rounds": 0,
    }
    processes = args.processes or default_processes()
    out = prepare_run_folder(args.out, "table2-tune", {"budget": budget, "rows": args.rows})
    started = time.perf_counter()
    logger.info("table2-tune: validation split into %s; rows %s", out, ", ".join(args.rows))
    streams, by_task = identify_runs("validation", 0, list(args.tasks), budget, processes)
    plan = [(task, row, candidates(row, task)) for task in args.tasks for row in args.rows]
    probes = _round(plan, by_task, streams, budget, processes, "tune, round 1")
    for entries in probes.values():
        for entry in entries:
            entry["round"] = 1
    combined = []
    for (task, row), entries in probes.items():
        start = entries[0]["success"]
        better = [e["change"] for e in entries[1:] if e["success"] > start]
        if len(better) >= 2:
            combined.append((task, row, [{k: v for change in better for k, v in change.items()}]))
    if combined:
        for key, entries in _round(
            combined, by_task, streams, budget, processes, "tune, round 2"
        ).items():
            probes[key].extend({**entry, "round": 2} for entry in entries)
    kept = load_tuned(args.base) if args.base.is_file() else {}
    chosen: dict[str, dict[str, Any]] = {task: dict(rows) for task, rows in kept.items()}
    for task in args.tasks:
        chosen.setdefault(task, {})
    lines = [f"{'task':<6} {'row':<14} {'round':>5} {'success':>8}  change"]
    for (task, row), entries in probes.items():
        best = max(entries, key=lambda e: e["success"])  # the first (the start) on ties
        chosen[task][row] = {**start_settings(ROWS[row].recipe, task), **best["change"]}
        for entry in entries:
            mark = " <- chosen" if entry is best else ""
            lines.append(
                f"{task:<6} {row:<14} {entry['round']:>5} {100 * entry['success']:7.1f}%  "
                f"{entry['change'] or 'start'}{mark}"
            )
    result = {
        "split": "validation",
        "budget": budget,
        "candidates": {f"{t}:{r}": len(e) for (t, r), e in probes.items()},
        "tuned_here": [f"{t}:{r}" for t, r in probes],
        "kept_from": str(args.base) if kept else None,
        "chosen": chosen,
        "probes": {
            task: {row: probes[(task, row)] for (t, row) in probes if t == task}
            for task in args.tasks
        },
    }
    write_json(out / "tuned.json", result)
    text = "\n".join(lines) + f"\n\nwall time {time.perf_counter() - started:.0f} s\n"
    (out / "tuning.txt").write_text(text, encoding="utf-8")
    print(text)
    print(f"run folder: {out}")
    return 0
