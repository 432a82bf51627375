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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cvarl.offboard.experiments.fleet_models import FleetModels, identify_fleet
from cvarl.offboard.experiments.protocol import SPLITS, Split
from cvarl.offboard.experiments.runs import parallel_map, prepare_run_folder, write_json
from cvarl.offboard.learning.student import (
    DaggerPlayer,
    FittedStudent,
    StudentFrames,
    StudentPlayer,
    fit_student,
    student_bundle,
)
from cvarl.offboard.learning.student_views import (
    VIEWS,
    BeliefView,
    CameraView,
    StudentView,
    TrueStateView,
    belief_model,
    robot_kinematics,
)
from cvarl.offboard.plotting import plot_rates
from cvarl.offboard.trainer.commands import format_table
from cvarl.shared.bundle import ModelBundle, write_bundle
from cvarl.shared.cli_args import int_at_least
from cvarl.shared.ego_motion import Kinematics
from cvarl.shared.errors import UsageError
from cvarl.shared.policy import EVERY_FRAME
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import Rate, make_player, play_trials
from cvarl.sim.fleet_game import OTHER_ROLE, ROLES, Partner, PolicyPartner

__all__ = ["DEPLOYED_RULE", "add_arguments", "run"]

#: The action rule the student runs: re-decide every frame, the rule that keeps all of the
#: teacher's skill in ``cvarl experiment action-rules`` (fixed 2 frames keeps >= 90% too).
DEPLOYED_RULE = EVERY_FRAME
#: The trial flag that is each role's success.
_FIGURE = {"passer": "passed", "shooter": "goal"}


def _view(name: str, models: FleetModels) -> StudentView:
    """The student's view by name, over the robot's models."""
    if name == "truth":
        return TrueStateView([est.object for est in models.estimators])
    width_px = SimConfig().camera.width_px
    if name == "belief":
        return BeliefView(
            models.estimators, models.dims, width_px=width_px, model=belief_model(SimConfig())
        )
    return CameraView(
        models.estimators,
        models.dims,
        width_px=width_px,
        memory=_memory(name),
    )


def _memory(view: str) -> Kinematics | None:
    """The kinematics a camera view reads the robot's motion with (``memory``), or none."""
    return robot_kinematics(SimConfig()) if view == "memory" else None


@dataclass(frozen=True)
class _TrueStateStudent:
    """A true-state student: its network and the objects its view reads."""

    network: FittedStudent
    objects: tuple[str, ...]


@dataclass(frozen=True)
class _Chunk:
    """Some trials of one DAgger round, played in a worker."""

    role: str
    teacher: str
    view: str
    models: FleetModels
    student: FittedStudent | None
    seeds: tuple[int, ...]
    trial_steps: int


def _play_chunk(chunk: _Chunk) -> tuple[StudentFrames, int, int, int, int]:
    """Play a chunk; return its frames, successes, trials, decisions and agreements."""
    config = SimConfig()
    teacher = make_player(chunk.teacher, chunk.role, config, trial_steps=chunk.trial_steps)
    view = _view(chunk.view, chunk.models)
    player = DaggerPlayer(teacher, view, hold=DEPLOYED_RULE, student=chunk.student)
    partner = make_player("hand-coded", OTHER_ROLE[chunk.role], config)
    pair = (player, partner) if chunk.role == "passer" else (partner, player)
    results = play_trials(*pair, chunk.seeds, config=config, trial_steps=chunk.trial_steps)
    wins = sum(bool(getattr(r, _FIGURE[chunk.role])) for r in results)
    return player.frames, wins, len(results), player.decisions, player.agreed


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


def _chunks(seeds: range, size: int) -> list[tuple[int, ...]]:
    return [tuple(seeds[i : i + size]) for i in range(0, len(seeds), size)]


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
    frames, rounds = StudentFrames(), []
    student: FittedStudent | None = None
    kept: tuple[float, int, ModelBundle | _TrueStateStudent] | None = None
    per_worker = max(1, -(-args.round_trials // args.processes))
    for k in range(args.rounds):
        seeds = split.teacher[k * args.round_trials : (k + 1) * args.round_trials]
        chunks = [
            _Chunk(args.role, args.teacher, args.view, models, student, c, args.trial_steps)
            for c in _chunks(seeds, per_worker)
        ]
        played = parallel_map(_play_chunk, chunks, processes=args.processes, desc=f"round {k}")
        for chunk_frames, *_ in played:
            frames.extend(chunk_frames)
        wins, trials, decisions, agreed = (sum(p[i] for p in played) for i in range(1, 5))
        student = fit_student(frames, hidden=args.hidden, seed=k)
        playing = _as_played(args.view, models, student, version=k + 1, frames=len(frames.labels))
        checkpoint = None
        if args.checkpoint_trials:
            starts = split.training[: args.checkpoint_trials]
            checkpoint = _score(args, playing, starts, ["student"])["student"]
            if kept is None or checkpoint.rate >= kept[0]:  # a tie: the later, on more frames
                kept = (checkpoint.rate, k, playing)
        rounds.append(
            {
                "round": k,
                "driver": "teacher" if k == 0 else "student",
                "own_rollouts": {"successes": wins, "trials": trials},
                "agreement": agreed / max(1, decisions),
                "held_out_accuracy": student.held_out_accuracy,
                "frames": len(frames.labels),
                "checkpoint": None
                if checkpoint is None
                else {"successes": checkpoint.successes, "trials": checkpoint.trials},
            }
        )
    if kept is None:  # no checkpoints: the last round's student (rounds >= 1)
        kept = (float("nan"), args.rounds - 1, playing)
    _, kept_round, chosen = kept
    if isinstance(chosen, ModelBundle):
        write_bundle(out / "student.bundle", chosen)
    players = ["student", args.teacher] + (["hand-coded"] if args.teacher != "hand-coded" else [])
    scores = _score(args, chosen, split.evaluation[: args.trials], players)
    wall_s = time.monotonic() - started
    text = _report(args, rounds, kept_round, scores, wall_s)
    (out / "student.txt").write_text(text + "\n", encoding="utf-8")
    figures = {name: {"successes": r.successes, "trials": r.trials} for name, r in scores.items()}
    write_json(
        out / "results.json",
        {"rounds": rounds, "kept_round": kept_round, "scores": figures, "wall_s": wall_s},
    )
    plot_rates(scores, out / "student.png", xlabel=f"{_FIGURE[args.role]} (Wilson 95%)")
    print(text)
    bundled = isinstance(chosen, ModelBundle)
    written = "results.json, student.txt, student.png" + (" and student.bundle" if bundled else "")
    print(f"\nwrote {out}/{written}")
    return 0


@dataclass(frozen=True)
class _Scoring:
    """Some evaluation trials of one player of the final table, played in a worker."""

    role: str
    player: str
    student: ModelBundle | _TrueStateStudent
    seeds: tuple[int, ...]
    trial_steps: int


def _score_chunk(task: _Scoring) -> list[bool]:
    """Play the chunk's trials; return each one's success."""
    config = SimConfig()
    player: Partner
    if task.player == "student" and isinstance(task.student, ModelBundle):
        player = PolicyPartner(task.student)  # as the robot runs it
    elif task.player == "student":  # a true-state student: no robot can run it
        view = TrueStateView(task.student.objects)
        player = StudentPlayer(view, task.student.network, hold=DEPLOYED_RULE)
    else:  # the deployed rule re-decides every frame: the teacher under it plays free
        player = make_player(task.player, task.role, config, trial_steps=task.trial_steps)
    partner = make_player("hand-coded", OTHER_ROLE[task.role], config)
    pair = (player, partner) if task.role == "passer" else (partner, player)
    results = play_trials(*pair, task.seeds, config=config, trial_steps=task.trial_steps)
    return [bool(getattr(r, _FIGURE[task.role])) for r in results]


def _as_played(
    view: str, models: FleetModels, student: FittedStudent, *, version: int, frames: int
) -> ModelBundle | _TrueStateStudent:
    """What plays the student: a camera view's bundle, as the robot runs it, or the network."""
    if view == "truth":
        return _TrueStateStudent(student, tuple(est.object for est in models.estimators))
    return student_bundle(
        robot=models.robot,
        task=models.task,
        version=version,
        estimators=models.estimators,
        dims=models.dims,
        student=student,
        hold=DEPLOYED_RULE,
        width_px=SimConfig().camera.width_px,
        memory=_memory(view),
        belief=belief_model(SimConfig()) if view == "belief" else None,
        metrics={"dagger_round": version - 1, "frames": frames},
    )


def _score(
    args: argparse.Namespace,
    student: ModelBundle | _TrueStateStudent,
    seeds: range,
    players: list[str],
) -> dict[str, Rate]:
    """Score the players (``student``, the teacher, ``hand-coded``) on the same trials."""
    per_worker = max(1, -(-len(seeds) // args.processes))
    tasks = [
        _Scoring(args.role, player, student, chunk, args.trial_steps)
        for player in players
        for chunk in _chunks(seeds, per_worker)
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
    figure = _FIGURE[args.role]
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
