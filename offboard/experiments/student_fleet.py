"""A student copies the planning teacher from the robot's own view, round after round.

``cvarl experiment student`` identifies both robots as the trainer does
(:mod:`~cvarl.offboard.experiments.fleet_models`), then runs DAgger
(:mod:`~cvarl.offboard.learning.student`) for one role on the fleet's trials, the other
role's hand-coded controller as its partner: round 0 lets the teacher (``planner`` or
``hand-coded`` on true state, or ``sighted``, the hand-coded shooter told only what its
camera has shown, :mod:`~cvarl.sim.sighted`) drive, held by the deployed action rule;
every later round lets the student's network drive under the same rule while the teacher
labels each decision. Each round is reported on the student's own rollouts (successes,
agreement with the teacher). Each round's fit is scored on ``--checkpoint-trials`` trials of its own
(training starts, apart from the teacher's and the evaluation's) and the best is kept: the
students of successive rounds differ by more than their intervals. The kept student, the
teacher under the same rule and the hand-coded controller are scored on ``--trials``
evaluation trials, with Wilson 95% intervals.

``--view camera`` (the default) copies from what the robot sees: the student is scored as
the robot runs it, from its ``mlp`` bundle (unsigned, written to the run folder).
``--view memory`` adds the robot's own motion since each object was last in view, from its
commands (:mod:`~cvarl.shared.ego_motion`; the bundle carries the kinematics). ``--view
belief`` gives the network the robot's belief of the ball and the goal in its own frame
(:mod:`~cvarl.shared.belief`: ground positions from the camera's geometry, dead
reckoning; the bundle carries the camera, the motion and the ball).
``--view truth`` copies from the true state
(:class:`~cvarl.offboard.learning.student_views.TrueStateView`), which no robot can run:
the gap between the two students is what the camera view lacks.
"""

from __future__ import annotations

import argparse
import functools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cvarl.offboard.experiments.fleet_models import identify_fleet
from cvarl.offboard.experiments.protocol import SPLITS, Split
from cvarl.offboard.experiments.runs import parallel_map, prepare_run_folder, write_json
from cvarl.offboard.learning.dagger import (
    DEPLOYED_RULE,
    TRIAL_SUCCESS,
    DaggerRound,
    DaggerSetup,
    chunked,
    run_dagger,
)
from cvarl.offboard.learning.student import FittedStudent, StudentPlayer
from cvarl.offboard.learning.student_views import VIEWS, TrueStateView
from cvarl.offboard.plotting import plot_rates
from cvarl.offboard.trainer.commands import format_table
from cvarl.shared.bundle import ModelBundle, write_bundle
from cvarl.shared.cli_args import int_at_least
from cvarl.shared.errors import UsageError
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import Rate, make_player
from cvarl.sim.fleet_game import OTHER_ROLE, ROLES, Partner, PolicyPartner

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the experiment's options to ``parser``."""
    parser.add_argument("--out", type=Path, default=Path("runs/student"), help="run folder")
    parser.add_argument("--role", choices=ROLES, default="shooter", help="the student's role")
    parser.add_argument(
        "--teacher",
        choices=("planner", "hand-coded", "sighted"),
        default="planner",
        help="who labels: the planning teacher or the hand-coded controller on true state, or "
        "the hand-coded shooter told only what its camera has shown (sighted)",
    )
    parser.add_argument(
        "--view",
        choices=VIEWS,
        default="camera",
        help="what the student sees: the robot's camera view, the camera view with the "
        "robot's own motion since each object was last in view (memory), the robot's belief "
        "of the ball and the goal from its camera's geometry and its motion (belief; these "
        "deploy), or the true state (a diagnostic of what the camera view lacks)",
    )
    parser.add_argument(
        "--split", choices=sorted(SPLITS), default="validation", help="the starts scored"
    )
    parser.add_argument(
        "--samples", type=int_at_least(500), default=6000, help="exploring rows per robot"
    )
    parser.add_argument("--rounds", type=int_at_least(1), default=10, help="DAgger rounds")
    parser.add_argument(
        "--round-trials", type=int_at_least(1), default=30, help="trials per DAgger round"
    )
    parser.add_argument("--trials", type=int_at_least(1), default=200, help="scored trials")
    parser.add_argument(
        "--checkpoint-trials",
        type=int_at_least(0),
        default=100,
        help="each round's fit is scored on this many trials (training starts, apart from "
        "the scored ones) and the best kept; 0: the last round's",
    )
    parser.add_argument(
        "--hidden", type=int_at_least(1), nargs="+", default=[64, 64], help="hidden widths"
    )
    parser.add_argument("--trial-steps", type=int_at_least(1), default=450, help="trial length")
    parser.add_argument("--processes", type=int_at_least(1), default=2, help="worker processes")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="hand-coded teacher, 1500 rows, 2 rounds of 3 trials, hidden 16, 6 scored and 4 "
        "checkpoint trials",
    )


def run(args: argparse.Namespace) -> int:
    """Identify, run the DAgger rounds, score (see the module docstring); print the tables.

    Raises:
        UsageError: If the teacher or the view does not exist for the role.
    """
    if args.teacher == "sighted" and args.role != "shooter":
        raise UsageError("--teacher sighted: only the shooter has a sighted teacher")
    if args.view == "belief" and args.role != "shooter":
        raise UsageError("--view belief: the belief is of the ball and the goal, the shooter's")
    if args.quick:
        args.teacher, args.samples, args.rounds, args.round_trials = "hand-coded", 1500, 2, 3
        args.trials, args.hidden = min(args.trials, 6), [16]
        args.checkpoint_trials = min(args.checkpoint_trials, 4)
    split: Split = SPLITS[args.split]
    keys = (
        "role",
        "teacher",
        "view",
        "split",
        "samples",
        "rounds",
        "round_trials",
        "trials",
        "checkpoint_trials",
        "hidden",
    )
    out = prepare_run_folder(args.out, "student", {k: getattr(args, k) for k in keys})
    started = time.monotonic()
    models = identify_fleet(args.samples, split, args.trial_steps)[args.role]
    setup = DaggerSetup(
        args.role,
        args.teacher,
        args.view,
        models.estimators,
        trial_steps=args.trial_steps,
        hidden=tuple(args.hidden),
    )
    mapper = functools.partial(_in_workers, processes=args.processes)
    checkpoints: list[Rate | None] = []
    kept: tuple[float, int, ModelBundle | _TrueStateStudent] | None = None

    def checkpoint(report: DaggerRound, student: FittedStudent) -> None:
        nonlocal kept
        playing = _as_played(setup, models.robot, models.task, student, report)
        if not args.checkpoint_trials:
            checkpoints.append(None)
            kept = (float("nan"), report.round, playing)  # the last round's
            return
        starts = split.training[: args.checkpoint_trials]
        rate = _score(args, setup, playing, starts, ["student"])["student"]
        checkpoints.append(rate)
        if kept is None or rate.rate >= kept[0]:  # a tie: the later, on more frames
            kept = (rate.rate, report.round, playing)

    r = args.round_trials
    round_seeds = [split.teacher[k * r : (k + 1) * r] for k in range(args.rounds)]
    _, reports = run_dagger(
        setup,
        round_seeds,
        chunk_size=max(1, -(-r // args.processes)),
        mapper=mapper,
        on_round=checkpoint,
    )
    assert kept is not None  # every round reported
    _, kept_round, chosen = kept
    rounds = [
        {
            **report.as_dict(),
            "checkpoint": None
            if rate is None
            else {"successes": rate.successes, "trials": rate.trials},
        }
        for report, rate in zip(reports, checkpoints, strict=True)
    ]
    if isinstance(chosen, ModelBundle):
        write_bundle(out / "student.bundle", chosen)
    players = ["student", args.teacher] + (["hand-coded"] if args.teacher != "hand-coded" else [])
    scores = _score(args, setup, chosen, split.evaluation[: args.trials], players)
    wall_s = time.monotonic() - started
    text = _report(args, rounds, kept_round, scores, wall_s)
    (out / "student.txt").write_text(text + "\n", encoding="utf-8")
    figures = {name: {"successes": r.successes, "trials": r.trials} for name, r in scores.items()}
    write_json(
        out / "results.json",
        {"rounds": rounds, "kept_round": kept_round, "scores": figures, "wall_s": wall_s},
    )
    plot_rates(scores, out / "student.png", xlabel=f"{TRIAL_SUCCESS[args.role]} (Wilson 95%)")
    print(text)
    bundled = isinstance(chosen, ModelBundle)
    written = "results.json, student.txt, student.png" + (" and student.bundle" if bundled else "")
    print(f"\nwrote {out}/{written}")
    return 0


def _in_workers(fn: Any, tasks: Any, desc: str, *, processes: int) -> list[Any]:
    """The experiment's mapper: the tasks over ``processes`` workers, with a progress bar."""
    return parallel_map(fn, tasks, processes=processes, desc=desc)


@dataclass(frozen=True)
class _TrueStateStudent:
    """A true-state student: its network and the objects its view reads."""

    network: FittedStudent
    objects: tuple[str, ...]


@dataclass(frozen=True)
class _Scoring:
    """Some evaluation trials of one player of the final table, played in a worker."""

    setup: DaggerSetup
    player: str
    student: ModelBundle | _TrueStateStudent
    seeds: tuple[int, ...]


def _score_chunk(task: _Scoring) -> list[bool]:
    """Play the chunk's trials (the hand-coded partner); return each one's success."""
    setup = task.setup
    player: Partner
    if task.player == "student" and isinstance(task.student, ModelBundle):
        player = PolicyPartner(task.student)  # as the robot runs it
    elif task.player == "student":  # a true-state student: no robot can run it
        view = TrueStateView(task.student.objects)
        player = StudentPlayer(view, task.student.network, hold=DEPLOYED_RULE)
    else:  # the deployed rule re-decides every frame: the teacher under it plays free
        player = make_player(task.player, setup.role, SimConfig(), trial_steps=setup.trial_steps)
    return setup.play((player, setup.make_partner()), task.seeds)


def _as_played(
    setup: DaggerSetup, robot: str, task: str, student: FittedStudent, report: DaggerRound
) -> ModelBundle | _TrueStateStudent:
    """What plays the student: a camera view's bundle, as the robot runs it, or the network."""
    if setup.view == "truth":
        return _TrueStateStudent(student, tuple(est.object for est in setup.estimators))
    metrics = {"dagger_round": report.round, "frames": report.frames}
    return setup.bundle(student, robot=robot, task=task, version=report.round + 1, metrics=metrics)


def _score(
    args: argparse.Namespace,
    setup: DaggerSetup,
    student: ModelBundle | _TrueStateStudent,
    seeds: range,
    players: list[str],
) -> dict[str, Rate]:
    """Score the players (``student``, the teacher, ``hand-coded``) on the same trials."""
    per_worker = max(1, -(-len(seeds) // args.processes))
    tasks = [
        _Scoring(setup, player, student, chunk)
        for player in players
        for chunk in chunked(seeds, per_worker)
    ]
    played = parallel_map(_score_chunk, tasks, processes=args.processes, desc="scoring")
    outcomes: dict[str, list[bool]] = {player: [] for player in players}
    for task, chunk in zip(tasks, played, strict=True):
        outcomes[task.player] += chunk
    return {player: Rate(sum(flags), len(flags)) for player, flags in outcomes.items()}


def _report(
    args: argparse.Namespace,
    rounds: list[dict[str, Any]],
    kept_round: int,
    scores: dict[str, Rate],
    wall_s: float,
) -> str:
    """The rounds' table and the final scores' table, with a header."""
    figure = TRIAL_SUCCESS[args.role]
    header = (
        f"student ({args.role}, teacher {args.teacher}, {args.view} view, network "
        f"{args.hidden}), {args.split} "
        f"split: {args.rounds} DAgger rounds of {args.round_trials} trials, the deployed rule "
        f"re-deciding every frame; {wall_s:.0f} s"
    )
    round_rows = [
        (
            str(r["round"]),
            r["driver"],
            str(Rate(r["own_rollouts"]["successes"], r["own_rollouts"]["trials"])),
            f"{r['agreement']:.2f}",
            f"{r['held_out_accuracy']:.2f}",
            str(r["frames"]),
            str(Rate(**r["checkpoint"])) if r["checkpoint"] else "-",
            "kept" if r["round"] == kept_round else "",
        )
        for r in rounds
    ]
    columns = (
        "round",
        "driver",
        f"{figure} (own rollouts)",
        "agrees (own rollouts)",
        "fit: agrees (held out)",
        "frames",
        f"fit: {figure} (checkpoint trials)",
        "",
    )
    score_rows = [(name, str(rate)) for name, rate in scores.items()]
    return "\n".join(
        [
            header,
            format_table(columns, round_rows),
            "",
            f"the kept student (round {kept_round}'s fit) and the teacher, scored on "
            f"{args.trials} evaluation trials with the hand-coded {OTHER_ROLE[args.role]}, "
            "Wilson 95%:",
            format_table(("player", figure), score_rows),
        ]
    )
