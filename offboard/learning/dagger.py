"""DAgger on the fleet's trials: one loop for the student experiment and the trainer.

:func:`run_dagger` plays a student's rounds (:mod:`~cvarl.offboard.learning.student`):
round 0 lets the teacher drive under the deployed action rule, every later round the
network fitted on all the frames so far, while the teacher labels each decision. The
trials of a round are cut into chunks that a ``mapper`` plays, in this process (the
trainer's refit worker) or in worker processes (``cvarl experiment student``). Each round
is reported on the student's own rollouts; the caller sees every round's fit
(``on_round``) and keeps the one it wants.

A :class:`DaggerSetup` names everything a round needs and pickles: who teaches (a player
kind of :func:`~cvarl.sim.fleet_eval.make_player`), what the student sees (a view of
:data:`~cvarl.offboard.learning.student_views.VIEWS`), the robot's identified models, and
who plays the other role (a bundle, as the robot runs it, or the hand-coded controller).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from cvarl.offboard.learning.student import (
    DaggerPlayer,
    FittedStudent,
    StudentFrames,
    fit_student,
    student_bundle,
)
from cvarl.offboard.learning.student_views import (
    BeliefView,
    CameraView,
    StudentView,
    TrueStateView,
    belief_model,
    robot_kinematics,
)
from cvarl.shared.belief import BeliefModel
from cvarl.shared.bundle import Estimator, ModelBundle
from cvarl.shared.ego_motion import Kinematics
from cvarl.shared.policy import EVERY_FRAME
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import make_player, play_trials
from cvarl.sim.fleet_game import OTHER_ROLE, Partner, PolicyPartner

__all__ = [
    "DEPLOYED_RULE",
    "TRIAL_SUCCESS",
    "DaggerRound",
    "DaggerSetup",
    "Mapper",
    "chunked",
    "in_process",
    "run_dagger",
]

#: The action rule the student runs: re-decide every frame, the rule that keeps all of the
#: teacher's skill in ``cvarl experiment action-rules`` (fixed 2 frames keeps >= 90% too).
DEPLOYED_RULE = EVERY_FRAME
#: The trial flag that is each role's success.
TRIAL_SUCCESS = {"passer": "passed", "shooter": "goal"}

T = TypeVar("T")
R = TypeVar("R")
#: Plays ``fn`` over tasks and returns the results in order; its third argument labels
#: the work (a progress bar's).
Mapper = Callable[[Callable[[T], R], Sequence[T], str], list[R]]


def in_process(fn: Callable[[T], R], tasks: Sequence[T], desc: str) -> list[R]:
    """A :data:`Mapper` that plays the tasks one after another in this process."""
    return [fn(task) for task in tasks]


@dataclass(frozen=True)
class DaggerSetup:
    """What a DAgger run copies, through what and with whom (picklable, for workers).

    Attributes:
        role: The student's role, ``passer`` or ``shooter``.
        teacher: The labelling player's kind (``hand-coded``, ``planner``, ``sighted``).
        view: What the student sees (``camera``, ``memory``, ``belief`` or ``truth``).
        estimators: The robot's identified models, one per object it observes.
        partner: The other role's bundle, as the robot runs it; ``None``: its hand-coded
            controller.
        trial_steps: Steps before a trial times out.
        hidden: The network's hidden widths.
        seed: Seeds the partner's tie-breaking.
    """

    role: str
    teacher: str
    view: str
    estimators: tuple[Estimator, ...]
    partner: ModelBundle | None = None
    trial_steps: int = 450
    hidden: tuple[int, ...] = (64, 64)
    seed: int = 0

    @property
    def dims(self) -> tuple[int, ...]:
        """Leading canonical states per object: every deployed one."""
        return tuple(est.n for est in self.estimators)

    def _memory(self) -> Kinematics | None:
        """The kinematics a ``memory`` view reads the robot's motion with, else none."""
        return robot_kinematics(SimConfig()) if self.view == "memory" else None

    def _belief(self) -> BeliefModel | None:
        """What a ``belief`` view computes its belief with, else none."""
        return belief_model(SimConfig()) if self.view == "belief" else None

    def make_view(self) -> StudentView:
        """Return a fresh view of this setup's kind over the robot's models."""
        if self.view == "truth":
            return TrueStateView([est.object for est in self.estimators])
        width_px = SimConfig().camera.width_px
        belief = self._belief()
        if belief is not None:
            return BeliefView(self.estimators, self.dims, width_px=width_px, model=belief)
        return CameraView(self.estimators, self.dims, width_px=width_px, memory=self._memory())

    def make_partner(self) -> Partner:
        """Return the player of the other role."""
        if self.partner is not None:
            return PolicyPartner(self.partner, seed=self.seed)
        return make_player("hand-coded", OTHER_ROLE[self.role], SimConfig())

    def bundle(
        self,
        student: FittedStudent,
        *,
        robot: str,
        task: str,
        version: int,
        metrics: Mapping[str, float | int | str] | None = None,
    ) -> ModelBundle:
        """Return the student as the robot runs it: an unsigned ``mlp`` bundle.

        Raises:
            ValueError: If the view is the true state's, which no robot can run.
        """
        if self.view == "truth":
            raise ValueError("DaggerSetup.bundle: a true-state student has no bundle")
        return student_bundle(
            robot=robot,
            task=task,
            version=version,
            estimators=self.estimators,
            dims=self.dims,
            student=student,
            hold=DEPLOYED_RULE,
            width_px=SimConfig().camera.width_px,
            memory=self._memory(),
            belief=self._belief(),
            metrics=dict(metrics or {}),
        )

    def play(self, pair: tuple[Partner, Partner], seeds: Sequence[int]) -> list[bool]:
        """Play ``pair`` (this role's player first) on the seeds; each trial's success."""
        mine, other = pair
        ordered = (mine, other) if self.role == "passer" else (other, mine)
        results = play_trials(*ordered, seeds, config=SimConfig(), trial_steps=self.trial_steps)
        return [bool(getattr(r, TRIAL_SUCCESS[self.role])) for r in results]


@dataclass(frozen=True)
class DaggerRound:
    """One round, reported on the driver's own rollouts.

    Attributes:
        round: Its index (0: the teacher drove).
        successes: The role's successes in its trials.
        trials: Its trials.
        decisions: Decision frames recorded.
        agreed: Of those, the driver's choices that matched the teacher's label.
        held_out_accuracy: The round's fit's agreement on its held-out frames.
        frames: Frames aggregated after the round.
    """

    round: int
    successes: int
    trials: int
    decisions: int
    agreed: int
    held_out_accuracy: float
    frames: int

    @property
    def driver(self) -> str:
        """Who drove: the teacher in round 0, the student after."""
        return "teacher" if self.round == 0 else "student"

    @property
    def agreement(self) -> float:
        """The share of the driver's decisions that agreed with the teacher's labels."""
        return self.agreed / max(1, self.decisions)

    def as_dict(self) -> dict[str, Any]:
        """The round as a JSON-ready mapping."""
        return {
            "round": self.round,
            "driver": self.driver,
            "own_rollouts": {"successes": self.successes, "trials": self.trials},
            "agreement": self.agreement,
            "held_out_accuracy": self.held_out_accuracy,
            "frames": self.frames,
        }


@dataclass(frozen=True)
class _Chunk:
    """Some trials of one round, played where the mapper plays them."""

    setup: DaggerSetup
    student: FittedStudent | None
    seeds: tuple[int, ...]


def _play_chunk(chunk: _Chunk) -> tuple[StudentFrames, int, int, int, int]:
    """Play a chunk; return its frames, successes, trials, decisions and agreements."""
    setup = chunk.setup
    teacher = make_player(setup.teacher, setup.role, SimConfig(), trial_steps=setup.trial_steps)
    player = DaggerPlayer(teacher, setup.make_view(), hold=DEPLOYED_RULE, student=chunk.student)
    wins = setup.play((player, setup.make_partner()), chunk.seeds)
    return player.frames, sum(wins), len(wins), player.decisions, player.agreed


def chunked(seeds: Sequence[int], size: int) -> list[tuple[int, ...]]:
    """Cut ``seeds`` into runs of ``size`` (the last may be shorter)."""
    return [tuple(seeds[i : i + size]) for i in range(0, len(seeds), size)]


def run_dagger(
    setup: DaggerSetup,
    round_seeds: Sequence[Sequence[int]],
    *,
    chunk_size: int,
    mapper: Mapper = in_process,
    on_round: Callable[[DaggerRound, FittedStudent], None] | None = None,
) -> tuple[FittedStudent, list[DaggerRound]]:
    """Run one DAgger round per entry of ``round_seeds``; return the last fit and the rounds.

    Args:
        setup: What is copied, through what, with whom.
        round_seeds: Each round's trial seeds (the fleet's starts).
        chunk_size: Trials per task handed to the mapper.
        mapper: Plays the chunks (:func:`in_process`, or worker processes).
        on_round: Called after each round with its report and its fit.

    Raises:
        ValueError: If there is no round.
    """
    if not round_seeds:
        raise ValueError("run_dagger: no rounds to play")
    frames, rounds = StudentFrames(), []
    student: FittedStudent | None = None
    for k, seeds in enumerate(round_seeds):
        chunks = [_Chunk(setup, student, c) for c in chunked(seeds, chunk_size)]
        played = mapper(_play_chunk, chunks, f"round {k}")
        for chunk_frames, *_ in played:
            frames.extend(chunk_frames)
        wins, trials, decisions, agreed = (sum(p[i] for p in played) for i in range(1, 5))
        student = fit_student(frames, hidden=setup.hidden, seed=k)
        report = DaggerRound(
            k, wins, trials, decisions, agreed, student.held_out_accuracy, len(frames.labels)
        )
        rounds.append(report)
        if on_round is not None:
            on_round(report, student)
    assert student is not None  # at least one round ran
    return student, rounds
