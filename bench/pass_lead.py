"""Does a pass need the receiver's velocity? The hand-coded passer with and without it.

The hand-coded true-state passer (:class:`cvarl.sim.behaviors.Passer`) plays each start
once, as itself (``passer``: the receiver's velocity averaged over its last poses, its
path folded back where it turns at a wall) and assuming the receiver stands still
(``passer_still``: it aims at where the receiver is and judges a rolling ball's hit
there). Tasks:

- ``PassMoving-v0``: the receiver crosses the field side-on at 0.3-0.6 m/s, turning back
  at the walls (:class:`cvarl.sim.behaviors.Crossing`): a pass must lead it.
- ``Pass-v0``: the patrolling receiver (legs of 0.5-1 s to and fro), for comparison.

Both worlds play the same starts: the pymunk world (the reference) and the batched world
(:mod:`cvarl.sim.batch_env`), so their success rates compare as well. Figures: success
(a ``pass`` event) with its Wilson 95% interval, the gap with minus without velocity in
points, and how the episodes ended.

Starts come from the protocol's evaluation range of ``--split`` (start i is seed
``first + i``): the task's settings were chosen on the validation split; the figures on
docs/results/README.md are the test split's (the default).

Example:
    .venv/bin/python bench/pass_lead.py --json
    .venv/bin/python bench/pass_lead.py --quick   # under a minute
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass

from cvarl.offboard.experiments.protocol import SPLITS
from cvarl.sim.batch_check import play_controller
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import wilson_interval

#: Task name -> the Pass task's receiver behaviour.
TASKS = {"PassMoving-v0": "crossing", "Pass-v0": "patrol"}
#: Passer behaviour -> what it knows of the receiver.
PASSERS = {"passer": "with velocity", "passer_still": "standing still"}
KINDS = ("pymunk", "batched")


@dataclass(frozen=True)
class Row:
    """One passer's figures on one task in one world (rates in 0..1)."""

    task: str
    world: str
    passer: str
    success: float
    low: float
    high: float
    events: dict[str, int]
    seconds: float


def measure(task: str, kind: str, passer: str, n_starts: int, first: int) -> Row:
    """Play ``passer`` once from each start of ``task`` in world ``kind``."""
    config = SimConfig().with_receiver(TASKS[task])
    start = time.perf_counter()
    ends = play_controller(kind, "pass", n_starts, seed=first, config=config, controller=passer)
    passes = ends.count("pass")
    low, high = wilson_interval(passes, n_starts)
    events = dict(Counter(ends).most_common())
    seconds = time.perf_counter() - start
    return Row(task, kind, passer, passes / n_starts, low, high, events, seconds)


def format_table(rows: list[Row]) -> str:
    """Return the rows as a table a person can read."""
    lines = [
        f"{'task':<14} {'world':<8} {'receiver assumed':<17} {'success':>7}  {'95% Wilson':<13}"
        " events"
    ]
    for r in rows:
        events = ", ".join(f"{k} {v}" for k, v in r.events.items())
        lines.append(
            f"{r.task:<14} {r.world:<8} {PASSERS[r.passer]:<17} "
            f"{r.success:>7.1%}  {r.low:.1%}-{r.high:.1%}  {events}"
        )
    return "\n".join(lines)


def gaps(rows: list[Row]) -> dict[str, dict[str, float]]:
    """Return per task and world the success with velocity minus without, in points."""
    rate = {(r.task, r.world, r.passer): r.success for r in rows}
    return {
        task: {
            kind: 100.0 * (rate[(task, kind, "passer")] - rate[(task, kind, "passer_still")])
            for t, kind, passer in rate
            if t == task and passer == "passer"
        }
        for task in dict.fromkeys(r.task for r in rows)
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse the command line."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--starts", type=int, default=1000, help="starts per task and world")
    parser.add_argument("--split", choices=sorted(SPLITS), default="test")
    parser.add_argument("--worlds", nargs="+", choices=KINDS, default=list(KINDS))
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    parser.add_argument("--quick", action="store_true", help="150 starts, the moving task only")
    args = parser.parse_args(argv)
    args.tasks = list(TASKS)
    if args.quick:
        args.starts, args.tasks = 150, ["PassMoving-v0"]
    if args.starts < 1:
        parser.error(f"--starts: expected >= 1, got {args.starts}")
    return args


def main(argv: list[str] | None = None) -> int:
    """Measure every task, world and passer; print the table (and JSON with ``--json``)."""
    args = parse_args(argv)
    first = SPLITS[args.split].evaluation.start
    rows = []
    for task in args.tasks:
        for kind in args.worlds:
            for passer in PASSERS:
                rows.append(measure(task, kind, passer, args.starts, first))
                print(f"{task} {kind} {passer}: done", file=sys.stderr, flush=True)
    print(
        f"The hand-coded passer with and without the receiver's velocity, {args.starts} "
        f"{args.split} starts (seeds {first}..{first + args.starts - 1}) per row"
    )
    print(format_table(rows))
    for task, by_world in gaps(rows).items():
        figures = ", ".join(f"{kind} {gap:+.1f}" for kind, gap in by_world.items())
        print(f"{task}: with minus without velocity, points: {figures}")
    if args.json:
        print(
            json.dumps(
                {
                    "starts": args.starts,
                    "split": args.split,
                    "first_seed": first,
                    "rows": [asdict(r) for r in rows],
                    "gap_points": gaps(rows),
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
