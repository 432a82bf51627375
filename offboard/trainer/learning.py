"""One robot's refit and training job: identify its objects, learn, evaluate, bundle.

A :class:`RefitJob` carries one robot's logged data (inputs u, per-object features y,
episode ids) and settings; :func:`run_refit` runs in a worker process (local or Ray) and
returns a :class:`RefitResult`:

1. **Identify** each object the task uses from that robot's data alone (models of one ball
   are not swapped between robots, Uchibe et al. 1998 §4): the paper's lag/order search
   (:func:`~cvarl.offboard.cva.identify`, l <= ``l_max``) gives (l, n) by AIC; the deployed
   estimator keeps the leading ``min(n, state_dims_max[object])`` canonical states (the
   states are nested, so that is the fit with the smaller n) quantized into the paper's
   3 bins, since a Q-table over 3**n states must fit on the robot.
2. **Learn**: with ``mode = "sim"``, tabular Q-learning (the paper's eq. 8) in the
   simulator on the robot's own estimators (the sim renders features, the robot's models
   turn them into states), with action holding, Learning from Easy Missions and a share of
   decisions from the hand-coded controller (off-policy; the learner's input stays its
   own state). The simulator plays the robot's ``scenario``
   (:mod:`cvarl.offboard.learning.tasks`): by default the fleet's game, with the fleet's
   starts and referee and the partner robot's active bundle (its hand-coded controller
   while it has none). With ``mode = "offline"``, the same update swept over the robot's logged
   transitions and rewards (:func:`~cvarl.offboard.learning.qlearning.learn_offline`), no
   simulator. With ``learner = "student"``, no Q-learning: a network copies a teacher by
   DAgger in the pymunk fleet game (:func:`~cvarl.offboard.learning.dagger.run_dagger`;
   the shipped configs give both roles one), and the last round's network deploys as an
   ``mlp`` bundle.
3. **Evaluate** the new bundle and the robot's active one (when it has one) with the
   robot's own code (:class:`~cvarl.shared.policy.Policy`) on the same simulator starts,
   so the push gate compares like with like.

The bundle comes back unsigned: the private key stays with the daemon.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

import cvarl.sim  # noqa: F401  (registers the envs)
from cvarl.offboard.cva import DegenerateDataError, identify
from cvarl.offboard.identification.export import estimator_from_model
from cvarl.offboard.learning.batch_encoders import batch_representation
from cvarl.offboard.learning.batch_training import BatchTraining
from cvarl.offboard.learning.dagger import DaggerRound, DaggerSetup, run_dagger
from cvarl.offboard.learning.encoders import CvaEncoder, TabularFeatures, TileFeatures
from cvarl.offboard.learning.episodes import Curriculum
from cvarl.offboard.learning.export_policy import bundle_from_learner
from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.offboard.learning.pymunk_training import PymunkTraining
from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ, Transition, learn_offline
from cvarl.offboard.learning.scoring import bundle_success, evaluate_bundle
from cvarl.offboard.learning.settings import LearningSettings
from cvarl.offboard.learning.student import FittedStudent
from cvarl.offboard.learning.tasks import (
    ROLES,
    SCENARIOS,
    SUCCESS_EVENTS,
    TASK_OBJECTS,
    TEACHERS,
    make_env,
    task_config,
)
from cvarl.offboard.learning.training import Schedule, Training, train
from cvarl.offboard.trainer.progress import ProgressFile
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import Estimator, ModelBundle, decode_bundle, encode_bundle
from cvarl.shared.errors import ConfigError, IdentificationError
from cvarl.shared.features import FEATURE_NAMES
from cvarl.shared.policy import EVERY_FRAME, HoldConfig, StatePipeline
from cvarl.sim.batch_behaviors import make_batch_behavior
from cvarl.sim.batch_fleet import BatchFleetEnv, BundlePartners
from cvarl.sim.behaviors import make_behavior
from cvarl.sim.fleet_game import PolicyPartner

logger = logging.getLogger(__name__)

__all__ = [
    "TRAIN_MODES",
    "RefitJob",
    "RefitResult",
    "TrainSettings",
    "identify_objects",
    "job_env",
    "offline_transitions",
    "run_refit",
    "sim_training",
]

TRAIN_MODES = ("sim", "offline")
LEARNERS = ("tabular", "tiles", "student")
#: A student's teachers and views (:mod:`~cvarl.offboard.learning.dagger`); ``sighted``
#: and ``belief`` are the shooter's only.
STUDENT_TEACHERS = ("sighted", "hand-coded", "planner")
STUDENT_VIEWS = ("belief", "camera", "memory")
_SHOOTER_ONLY = {"sighted", "belief"}
#: Evaluation starts: disjoint from the training starts (the two streams' seeds).
EVAL_SEED_BASE = 60_000_000
_TRAIN_SEED_BASE = 70_000_000
#: Training starts per restart (restart k's begin k of these past the base).
_RESTART_SEEDS = 1_000_000
VALIDATION_SEED_BASE = 80_000_000


@dataclass(frozen=True, kw_only=True)
class TrainSettings(LearningSettings):
    """How a robot's models are refitted and its policy learned (trainer.toml's ``[training]``).

    The knobs every learner shares (``seed``, ``episodes``, ``checkpoints``,
    ``validation_episodes``, ``eval_episodes``, ``world``, ``batch_envs``, ``n_step``,
    ``hold_cap_steps``, ``hold_rule``, ``lem``, ``guide_rate``, ``average_rate``) are
    :class:`~cvarl.offboard.learning.settings.LearningSettings`'; the trainer gives them
    its defaults. In ``sim`` mode, ``world = "batched"`` trains the fleet scenario's tiles
    learner in :class:`~cvarl.sim.batch_fleet.BatchFleetEnv`; ``pymunk`` any learner and
    scenario. The checkpoints' best is kept: the greedy policy's success swings by up to
    25 points between checkpoints 150 episodes apart, and in the batched world 200
    starts are scored in about 2 s. ``n_step`` > 1 needs the batched world.

    Attributes:
        mode: ``sim`` (learn in the simulator) or ``offline`` (from logged transitions).
        scenario: What the simulator plays: ``fleet`` (the fleet's game) or ``table2``
            (the paper's single-task envs).
        trial_steps: Episode timeout in control steps in the ``fleet`` scenario: the
            fleet's ``trial_steps`` (Table 2's envs keep their own).
        l_max: Largest lag of the lag search.
        state_dims_max: Per object, the most canonical states in the deployed state.
        restarts: Learners trained, each from its own seed and training starts; the best
            checkpoint of all is kept (``episodes`` each).
        imitation_margin: Margin of the large-margin loss on the controller's label at
            every guided-episode decision (deep Q-learning from demonstrations); 0: off.
        td: Learn from the TD target; ``False`` learns the teacher's labels alone
            (behaviour cloning through the imitation margin, which must then be > 0).
        action_gap: k of persistent advantage learning (``LearnerConfig.action_gap``):
            widens the greedy action's lead so small errors do not flip it; 0: off.
        alpha: Step size of the tabular update.
        gamma: Discount per control step.
        epsilon: Exploration rate.
        offline_sweeps: Passes over the logged transitions in ``offline`` mode.
        learner: ``tabular`` (Q-table over the 3-bin states, the paper's), ``tiles``
            (tile-coded Q over the current-frame canonical states), or ``student`` (DAgger
            in the pymunk fleet game: a network copies ``student_teacher`` through
            ``student_view`` under the every-frame rule, :mod:`~cvarl.offboard.learning.dagger`;
            an ``mlp`` bundle); the bundle carries it.
        student_teacher: Student: who labels, ``sighted`` (the hand-coded shooter told
            only what its camera has shown; the shooter's), ``hand-coded`` or ``planner``
            (on true state).
        student_view: Student: what the network reads, ``belief`` (the robot's belief of
            the ball and the goal; the shooter's), ``camera`` or ``memory``.
        dagger_rounds: Student: DAgger rounds; the last round's fit is deployed (keeping
            the last of 20 scored better on validation than keeping the best checkpoint,
            docs/results ``student_sighted_belief_20_rounds_last.txt``).
        dagger_trials: Student: fleet trials per round.
        tile_width: Tiles: cell width in canonical-state units.
        n_tilings: Tiles: number of tilings.
        tile_rows: Tiles: rows of the hashed weight table (the bundle carries
            tile_rows x 7 float64).
        lem_window: LEM: episodes judged at one difficulty before a promotion.
        shaping: Batched world: scale per metre of the potential-based shaping reward
            during training (:mod:`~cvarl.offboard.learning.shaping`: the robot nearer the
            ball, the ball nearer its target, from the simulator's true state); 0: off.
        by_task: Task (``shoot`` or ``pass``) -> the knobs its robots train with instead
            (trainer.toml's ``[training.by_task.pass]``): the roles learn differently, and
            one setting does not serve both (docs/results, ``fleet_budget.txt``). Read a
            task's settings with :meth:`for_task`.
    """

    KEY_PREFIX: ClassVar[str] = "training."

    # The shared knobs' defaults.
    seed: int = 0
    episodes: int = 1500
    checkpoints: int = 20
    validation_episodes: int = 200
    eval_episodes: int = 200
    world: str = "batched"
    batch_envs: int = 64
    n_step: int = 1
    hold_cap_steps: int = 15
    hold_rule: str = "state"
    lem: bool = False
    guide_rate: float = 0.3
    average_rate: float = 0.0
    # The trainer's own knobs.
    mode: str = "sim"
    scenario: str = "fleet"
    trial_steps: int = 450
    l_max: int = 2
    state_dims_max: Mapping[str, int] = field(
        default_factory=lambda: {"ball": 4, "goal": 2, "robot": 3, "line": 2}
    )
    restarts: int = 1
    imitation_margin: float = 0.5
    td: bool = True
    action_gap: float = 0.0
    alpha: float = 0.5
    gamma: float = 0.99
    epsilon: float = 0.1
    offline_sweeps: int = 20
    learner: str = "tiles"
    tile_width: float = 2.0
    n_tilings: int = 12
    tile_rows: int = 1 << 16
    lem_window: int = 40
    shaping: float = 0.0
    student_teacher: str = "sighted"
    student_view: str = "belief"
    dagger_rounds: int = 20
    dagger_trials: int = 30
    by_task: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mode not in TRAIN_MODES:
            raise self._error("mode", f"one of {TRAIN_MODES}", self.mode)
        if self.learner not in LEARNERS:
            raise self._error("learner", f"one of {LEARNERS}", self.learner)
        if self.student_teacher not in STUDENT_TEACHERS:
            raise self._error("student_teacher", f"one of {STUDENT_TEACHERS}", self.student_teacher)
        if self.student_view not in STUDENT_VIEWS:
            raise self._error("student_view", f"one of {STUDENT_VIEWS}", self.student_view)
        if self.learner == "student" and (self.mode, self.scenario) != ("sim", "fleet"):
            raise ConfigError(
                f"training.learner = 'student' plays DAgger rounds in the simulator's fleet "
                f"game, got mode {self.mode!r}, scenario {self.scenario!r}: set "
                "training.mode = 'sim' and training.scenario = 'fleet'"
            )
        if not self.tile_width > 0:
            raise self._error("tile_width", "> 0", self.tile_width)
        if not self.shaping >= 0:
            raise self._error("shaping", ">= 0", self.shaping)
        if self.shaping > 0 and self.world != "batched":
            raise ConfigError(
                f"training.shaping = {self.shaping} shapes the batched world's rewards only, "
                f"got training.world = {self.world!r}: set training.world = 'batched' or "
                "training.shaping = 0"
            )
        if self.scenario not in SCENARIOS:
            raise self._error("scenario", f"one of {SCENARIOS}", self.scenario)
        if self.world == "batched" and (self.learner, self.scenario) != ("tiles", "fleet"):
            raise ConfigError(
                f"training.world = 'batched' trains the tiles learner on the fleet scenario, "
                f"got learner {self.learner!r}, scenario {self.scenario!r}: set "
                f"training.world = 'pymunk' for those"
            )
        self._check_counts(
            "l_max",
            "offline_sweeps",
            "trial_steps",
            "n_tilings",
            "tile_rows",
            "lem_window",
            "restarts",
            "dagger_rounds",
            "dagger_trials",
        )
        for name, dims in self.state_dims_max.items():
            if name not in FEATURE_NAMES:  # a misspelt object would be left uncapped
                objects = ", ".join(FEATURE_NAMES)
                raise self._error("state_dims_max", f"object names ({objects}) as keys", name)
            if isinstance(dims, bool) or not isinstance(dims, int) or dims < 1:
                raise self._error(f"state_dims_max.{name}", "an int >= 1", dims)
        if not self.td and not self.imitation_margin > 0:
            raise ConfigError(
                "training.td = false learns from the teacher's labels alone: set "
                "training.imitation_margin > 0"
            )
        if not 0.0 <= self.action_gap < 1.0:
            raise self._error("action_gap", "in [0, 1)", self.action_gap)
        if self.n_step != 1 and self.world != "batched":
            raise ConfigError(
                f"training.n_step = {self.n_step}: n-step returns are the batched world's; set "
                "training.world = 'batched' or n_step = 1"
            )
        object.__setattr__(self, "state_dims_max", dict(self.state_dims_max))
        self._check_by_task()

    def _check_by_task(self) -> None:
        """Refuse an unknown task or knob in ``by_task``; check each task's settings."""
        if not isinstance(self.by_task, Mapping):
            raise self._error("by_task", "a table task = {knob = value}", self.by_task)
        knobs = {f.name for f in fields(self)} - {"by_task"}
        for task, overrides in self.by_task.items():
            if task not in TEACHERS:
                raise self._error("by_task", f"tasks among {tuple(TEACHERS)}", task)
            if not isinstance(overrides, Mapping):
                raise self._error(f"by_task.{task}", "a table of knobs", overrides)
            unknown = sorted(set(overrides) - knobs)
            if unknown:
                raise ConfigError(
                    f"{self.KEY_PREFIX}by_task.{task}: unknown knob(s) {unknown}; expected "
                    f"knobs of [training]"
                )
            try:
                self.for_task(task).check_student(task)  # checked as [training]'s are
            except ConfigError as err:
                raise ConfigError(f"{self.KEY_PREFIX}by_task.{task}: {err}") from None
        object.__setattr__(self, "by_task", {t: dict(o) for t, o in self.by_task.items()})

    def check_student(self, task: str) -> None:
        """Refuse a student's teacher or view that ``task``'s role has not got.

        Raises:
            ConfigError: If the learner is ``student`` with the shooter's teacher or view
                (``sighted``, ``belief``) for another task.
        """
        if self.learner != "student" or task == "shoot":
            return
        for knob, kinds in (("student_teacher", STUDENT_TEACHERS), ("student_view", STUDENT_VIEWS)):
            value = getattr(self, knob)
            if value in _SHOOTER_ONLY:
                others = [kind for kind in kinds if kind not in _SHOOTER_ONLY]
                raise ConfigError(
                    f"{self.KEY_PREFIX}{knob} = {value!r} is the shooter's, and task {task!r} "
                    f"has no shooter: set [training.by_task.{task}] learner to 'tiles' or "
                    f"'tabular', or {knob} to one of {others}"
                )

    def for_task(self, task: str) -> TrainSettings:
        """Return the settings the robots of ``task`` train with (``by_task`` applied)."""
        return dataclasses.replace(self, by_task={}, **self.by_task.get(task, {}))


@dataclass(frozen=True, kw_only=True)
class RefitJob:
    """One robot's data and what to do with it (picklable for worker processes).

    Attributes:
        robot: Robot id.
        task: ``shoot`` or ``pass``.
        version: The version the new model gets.
        u: Inputs (v, phi), shape (N, 2).
        y: Per object, features, shape (N, q); NaN rows: not visible.
        episode: Episode ids, shape (N,).
        reward: Logged rewards, shape (N,) (``offline`` mode).
        terminal: Whether each row ends its episode at a terminal event, shape (N,).
        actions: Logged action indices, shape (N,) (``offline`` mode).
        settings: Training settings.
        active_bundle: The robot's active bundle (encoded), evaluated beside the new one.
        partner_bundle: In the ``fleet`` scenario, the active bundle (encoded) of the robot
            it plays with; ``None``: that robot's hand-coded controller stands in.
        progress_path: Where the worker reports its phase and the episodes trained
            (:mod:`cvarl.offboard.trainer.progress`); ``None``: not reported.
    """

    robot: str
    task: str
    version: int
    u: NDArray[np.float64]
    y: Mapping[str, NDArray[np.float64]]
    episode: NDArray[np.int64]
    reward: NDArray[np.float64]
    terminal: NDArray[np.bool_]
    actions: NDArray[np.int64]
    settings: TrainSettings
    active_bundle: bytes | None = None
    partner_bundle: bytes | None = None
    progress_path: str | None = None

    @functools.cached_property
    def partner(self) -> ModelBundle | None:
        """The partner's bundle, decoded once (``None``: its hand-coded controller plays)."""
        return None if self.partner_bundle is None else decode_bundle(self.partner_bundle)


@dataclass(frozen=True, kw_only=True)
class RefitResult:
    """What a refit produced.

    Attributes:
        robot: Robot id.
        version: The new model's version.
        orders: Per object: the search's (l, n), log|R|, AIC and the deployed n.
        bundle: The new bundle, encoded and unsigned.
        training: Training figures (episodes, steps, seconds, mode).
        evaluation: ``success`` of the new model and ``active_success`` of the active one
            (``None`` without one), on the same ``episodes`` starts.
    """

    robot: str
    version: int
    orders: dict[str, dict[str, Any]]
    bundle: bytes
    training: dict[str, Any]
    evaluation: dict[str, Any]


def identify_objects(
    job: RefitJob,
) -> tuple[list[Estimator], dict[str, dict[str, Any]]]:
    """Identify each of the task's objects from the job's data (step 1 of the module doc).

    :func:`~cvarl.offboard.cva.identify` decides everything: it falls back to in-sample
    scoring when a held-out fold is singular (flag ``scoring_fallback``) and refits the
    chosen lag at ``min(n, state_dims_max[object])`` for the deployed estimator. Each
    object's orders carry the identification's flags (``order_at_boundary``: AIC's
    minimum at the largest n searched, ``lag_at_boundary``, ``one_episode``,
    ``scoring_fallback``), its ``at_boundary`` and the flags' messages as ``notes``.

    Raises:
        IdentificationError: If an object the task needs is missing from the data.
        DegenerateDataError: If an object's data is refused (an exact fit, frames
            repeating in a loop, a dependent feature), naming the robot and the object.
    """
    estimators, orders = [], {}
    for name in TASK_OBJECTS[job.task]:
        if name not in job.y:
            raise IdentificationError(
                f"robot {job.robot}: task {job.task} needs object {name!r}, but its stream "
                f"has {sorted(job.y)}; add it to the robot's blobs.objects"
            )
        try:
            result = identify(
                job.u,
                job.y[name],
                l_max=job.settings.l_max,
                episode=job.episode,
                n_deployed_max=job.settings.state_dims_max.get(name),
            )
        except DegenerateDataError as err:  # nothing is trained or pushed from such data
            raise DegenerateDataError(
                f"robot {job.robot}, object {name}: {err}", flags=err.flags, result=err.result
            ) from err
        estimators.append(estimator_from_model(result.deployed, object_name=name))
        chosen = result.model
        orders[name] = {
            "l": chosen.l,
            "n": chosen.n,
            "logdet_R": float(chosen.logdet_R),
            "aic": float(chosen.aic[chosen.n]),
            "n_deployed": result.n_deployed,
            "samples": int(result.n_samples),
            "flags": [flag.kind for flag in result.flags],
            "at_boundary": result.at_boundary,
            "notes": [str(flag) for flag in result.flags],
        }
    return estimators, orders


def job_env(job: RefitJob) -> Any:
    """Return the env a job's robot learns and is evaluated in: its task in its scenario."""
    settings = job.settings
    if settings.scenario == "table2":
        return make_env(job.task, "table2", objects=TASK_OBJECTS[job.task])
    partner = None if job.partner is None else PolicyPartner(job.partner, seed=settings.seed)
    return make_env(
        job.task,
        "fleet",
        max_steps=settings.trial_steps,
        objects=TASK_OBJECTS[job.task],
        partner=partner,
    )


@dataclass
class _Learner:
    """A Q-learner with its state representation, as it trains and as it deploys."""

    agent: SparseQ
    features: TabularFeatures | TileFeatures
    encoder: CvaEncoder
    hold: HoldConfig


def _bundle(job: RefitJob, estimators: list[Estimator], learner: _Learner) -> ModelBundle:
    """The learner's greedy policy as the robot would run it: an unsigned bundle."""
    return bundle_from_learner(
        robot=job.robot,
        task=job.task,
        version=job.version,
        estimators=estimators,
        agent=learner.agent,
        features=learner.features,
        encoder=learner.encoder,
        hold=learner.hold,
    )


def _greedy_success(
    job: RefitJob, estimators: list[Estimator], learner: _Learner, env: Any
) -> float:
    """Score the learner's greedy policy as it would deploy, on the validation starts."""
    bundle = _bundle(job, estimators, learner)
    episodes = job.settings.validation_episodes
    return evaluate_bundle(bundle, env, job.task, episodes=episodes, seed_base=VALIDATION_SEED_BASE)


def _sim_learner(settings: TrainSettings, estimators: list[Estimator], width_px: int) -> _Learner:
    """Build the settings' learner: tabular over the 3-bin states, or tiles (module doc)."""
    if settings.learner == "tabular":
        encoder = CvaEncoder(estimators, width_px=width_px)
        features: TabularFeatures | TileFeatures = TabularFeatures()
        n_active = 1
    else:
        encoder = CvaEncoder(
            estimators,
            width_px=width_px,
            leading=[est.n for est in estimators],
            current_frame=True,
        )
        features = TileFeatures(
            encoder.dims,
            n_tilings=settings.n_tilings,
            width=settings.tile_width,
            size=settings.tile_rows,
            seed=settings.seed,
        )
        n_active = features.n_active
    config = LearnerConfig(
        n_features=features.size,
        n_active=n_active,
        alpha=settings.alpha,
        gamma=settings.gamma,
        epsilon=settings.epsilon,
        imitation_margin=settings.imitation_margin,
        action_gap=settings.action_gap,
        td=settings.td,
    )
    agent = SparseQ(config, np.random.default_rng(settings.seed))
    return _Learner(agent, features, encoder, settings.hold())


def _batch_env_maker(job: RefitJob) -> Callable[[int], BatchFleetEnv]:
    """Return a builder of the job's fleet game in the batched world, N envs at a time."""
    settings = job.settings
    config = task_config(settings.trial_steps)
    partner = job.partner

    def make(n: int) -> BatchFleetEnv:
        partners = None if partner is None else BundlePartners(partner, n, seed=settings.seed)
        return BatchFleetEnv(
            n, config, objects=TASK_OBJECTS[job.task], role=ROLES[job.task], partner=partners
        )

    return make


def _batched_training(
    job: RefitJob,
    estimators: list[Estimator],
    learner: _Learner,
    curriculum: Curriculum,
    first: int,
) -> BatchTraining:
    """The learner's training in the batched world (``training.world = "batched"``)."""
    settings = job.settings
    env = _batch_env_maker(job)(settings.batch_envs)
    teacher = None
    if settings.guide_rate > 0 or settings.imitation_margin > 0:
        teacher = make_batch_behavior(TEACHERS[job.task], env.config, env.num_envs)
    config = learner.agent.config
    rep = batch_representation(
        learner.encoder, learner.features, width_px=env.config.camera.width_px, n_envs=env.num_envs
    )
    q = BatchTileQ(
        learner.agent.W,
        alpha=config.alpha,
        gamma=config.gamma,
        imitation_margin=config.imitation_margin,
        action_gap=config.action_gap,
        rng=learner.agent.rng,
    )
    return BatchTraining(
        env,
        rep,
        q,
        config=config,
        hold=settings.hold(),
        success=SUCCESS_EVENTS[job.task],
        teacher=teacher,
        guide_rate=settings.guide_rate,
        curriculum=curriculum,
        seed=first,
        average_rate=settings.average_rate,
        n_step=settings.n_step,
        shaping=settings.shaping,
    )


def sim_training(
    job: RefitJob, estimators: list[Estimator], env: Any, *, restart: int = 0
) -> tuple[_Learner, Training]:
    """Return the job's fresh learner and its training in ``settings.world``.

    Args:
        job: The robot's job (its settings choose the learner and the world).
        estimators: The robot's identified estimators.
        env: The job's pymunk env (:func:`job_env`): the pymunk world trains in it.
        restart: Which of the job's learners: each has its own seed (``seed + restart``)
            and trains on its own starts (restart k's begin at trial seed
            70,000,000 + k x 1,000,000).

    Raises:
        ValueError: If the settings' learner is ``student``, which has no Q-learner
            (:func:`run_refit` trains it by DAgger).
    """
    if job.settings.learner == "student":
        raise ValueError("sim_training: learner 'student' has no Q-learner; run_refit copies it")
    settings = dataclasses.replace(job.settings, seed=job.settings.seed + restart)
    job = dataclasses.replace(job, settings=settings)
    learner = _sim_learner(settings, estimators, env.config.camera.width_px)
    curriculum = Curriculum(enabled=settings.lem, window=settings.lem_window)
    first = _TRAIN_SEED_BASE + restart * _RESTART_SEEDS
    if settings.world == "batched":
        return learner, _batched_training(job, estimators, learner, curriculum, first)
    teacher = make_behavior(TEACHERS[job.task], env.config)
    training = PymunkTraining(
        env,
        job.task,
        learner.encoder,
        learner.features,
        learner.agent,
        hold=settings.hold(),
        seeds=range(first, first + _RESTART_SEEDS),
        curriculum=curriculum,
        guide=settings.guide(teacher),
        average_rate=settings.average_rate,
    )
    return learner, training


def _train_in_sim(
    job: RefitJob, estimators: list[Estimator], progress: ProgressFile | None = None
) -> tuple[ModelBundle, dict[str, Any]]:
    """Learn in the simulator; keep the checkpoint whose greedy policy validates best.

    The greedy policy under LEM and guidance swings between checkpoints (the guided
    training success says little of it: 60% guided, 1.5% greedy was measured), so
    ``checkpoints`` times the deployable policy is scored on the validation starts
    (disjoint from the training and the evaluation starts) and the best one is kept; with
    ``restarts`` > 1, over that many learners trained from their own seeds and starts
    (:func:`~cvarl.offboard.learning.training.train`). In the batched world, training and
    validation run there, and the kept policy is also scored on the same validation starts
    in the pymunk world (``validation_success_pymunk``: what the batched world's figure is
    worth where the robots are judged).
    """
    settings = job.settings
    env = job_env(job)
    learners: dict[int, _Learner] = {}

    def start(restart: int) -> Training:
        learners[restart], training = sim_training(job, estimators, env, restart=restart)
        return training

    def validate(restart: int, weights: NDArray[np.float64]) -> float:
        learner = _with_weights(learners[restart], weights)
        if settings.world == "pymunk":
            return _greedy_success(job, estimators, learner, env)
        return bundle_success(
            _batch_env_maker(job),
            _bundle(job, estimators, learner),
            episodes=settings.validation_episodes,
            seed=VALIDATION_SEED_BASE,
        )

    def report(done: int, planned: int) -> None:
        if progress is not None:
            progress.report("train", done, planned)

    schedule = Schedule(
        episodes=settings.episodes, checkpoints=settings.checkpoints, restarts=settings.restarts
    )
    trained = train(start, validate, schedule, on_progress=report)
    learner = learners[trained.restart]
    learner.agent.W = trained.weights
    figures = {
        "mode": "sim",
        "world": settings.world,
        "scenario": settings.scenario,
        "learner": settings.learner,
        "episodes": trained.progress.episodes,
        "restarts": settings.restarts,
        "chosen_restart": trained.restart,
        "chosen_episodes": trained.chosen_episodes,
        "validation_success": trained.score,
        "validation_episodes": settings.validation_episodes,
        "steps": trained.progress.steps,
        "train_s": trained.train_s,
        "episodes_per_s": trained.progress.episodes / trained.train_s,
        "difficulty": trained.difficulty,
        "curve": trained.curve,
    }
    if settings.world == "batched":
        figures["validation_success_pymunk"] = _greedy_success(job, estimators, learner, env)
    return _bundle(job, estimators, learner), figures


def _with_weights(learner: _Learner, weights: NDArray[np.float64]) -> _Learner:
    """The learner's policy with other weights (its live table left as it is)."""
    agent = SparseQ(learner.agent.config, learner.agent.rng)
    agent.W = weights
    return dataclasses.replace(learner, agent=agent)


def offline_transitions(
    job: RefitJob, estimators: list[Estimator], features: TabularFeatures
) -> list[Transition]:
    """Turn a robot's logged rows into one-step transitions over its discrete states.

    A row's reward and event are the referee's verdict on the step that led to its frame
    (docs/WIRE.md, ObsAction): the outcome of the action of the row before. So row t of an
    episode gives (x_t, a_t, r_{t+1}, 1, x_{t+1}, done_{t+1}), x the state the robot's
    pipeline assigns after the pairs before; the last row of an episode gives none (its
    action led nowhere logged), and a terminal event ends the episode at its row.
    """
    pipeline = StatePipeline(estimators)
    names = [est.object for est in estimators]
    actions = np.asarray(ACTION_TABLE, dtype=np.float64)
    out: list[Transition] = []
    prev: tuple[NDArray[np.intp], int] | None = None
    for t in range(len(job.u)):
        if t == 0 or job.episode[t] != job.episode[t - 1]:
            pipeline.reset()
            prev = None
        ys = {name: job.y[name][t] for name in names}
        x = np.array([features.index(pipeline.state(ys))], dtype=np.intp)
        if prev is not None:
            done = bool(job.terminal[t])
            out.append(Transition(prev[0], prev[1], float(job.reward[t]), 1, x, done))
        a = int(job.actions[t])
        prev = (x, a)
        pipeline.push(actions[a], ys)
    return out


def _train_offline(
    job: RefitJob, estimators: list[Estimator], progress: ProgressFile | None = None
) -> tuple[ModelBundle, dict[str, Any]]:
    """Learn from the logged one-step transitions (the robot re-decided every frame)."""
    settings = job.settings
    features = TabularFeatures()
    config = LearnerConfig(n_features=features.size, alpha=settings.alpha, gamma=settings.gamma)
    agent = SparseQ(config, np.random.default_rng(settings.seed))
    started = time.perf_counter()
    transitions = offline_transitions(job, estimators, features)
    td = learn_offline(agent, transitions, sweeps=settings.offline_sweeps)
    figures = {
        "mode": "offline",
        "transitions": len(transitions),
        "sweeps": settings.offline_sweeps,
        "mean_abs_td": td,
        "train_s": time.perf_counter() - started,
    }
    encoder = CvaEncoder(estimators, width_px=1)  # a tabular learner reads no image width
    return _bundle(job, estimators, _Learner(agent, features, encoder, EVERY_FRAME)), figures


def _train_student(
    job: RefitJob, estimators: list[Estimator], progress: ProgressFile | None = None
) -> tuple[ModelBundle, dict[str, Any]]:
    """Copy the teacher by DAgger in the pymunk fleet game; deploy the last round's fit.

    Round k plays the fleet's trials from training seed 70,000,000 + k x ``dagger_trials``
    with the partner robot's active bundle (its hand-coded controller while it has none).
    The learning curve is each round's success on its own rollouts (round 0: the teacher's
    under the every-frame rule).

    """
    settings = job.settings
    setup = DaggerSetup(
        ROLES[job.task],
        settings.student_teacher,
        settings.student_view,
        tuple(estimators),
        partner=job.partner,
        trial_steps=settings.trial_steps,
        seed=settings.seed,
    )
    n, planned = settings.dagger_trials, settings.dagger_rounds * settings.dagger_trials
    seeds = [
        range(_TRAIN_SEED_BASE + k * n, _TRAIN_SEED_BASE + (k + 1) * n)
        for k in range(settings.dagger_rounds)
    ]
    curve: list[dict[str, Any]] = []

    def report(done: DaggerRound, student: FittedStudent) -> None:
        curve.append(
            {
                "episodes": (done.round + 1) * n,
                "train_success": done.successes / done.trials,
                "agreement": done.agreement,
                "frames": done.frames,
            }
        )
        if progress is not None:
            progress.report("train", (done.round + 1) * n, planned)

    started = time.perf_counter()
    student, rounds = run_dagger(setup, seeds, chunk_size=n, on_round=report)
    train_s = time.perf_counter() - started
    figures = {
        "mode": "sim",
        "world": "pymunk",
        "scenario": "fleet",
        "learner": "student",
        "teacher": settings.student_teacher,
        "view": settings.student_view,
        "rounds": len(rounds),
        "episodes": planned,
        "chosen_restart": 0,
        "chosen_episodes": planned,
        "frames": rounds[-1].frames,
        "held_out_accuracy": rounds[-1].held_out_accuracy,
        "train_s": train_s,
        "episodes_per_s": planned / train_s,
        "curve": curve,
    }
    bundle = setup.bundle(student, robot=job.robot, task=job.task, version=job.version)
    return bundle, figures


def _trainer(
    settings: TrainSettings,
) -> Callable[[RefitJob, list[Estimator], ProgressFile | None], tuple[ModelBundle, dict[str, Any]]]:
    """The settings' way of learning: offline, a student, or a Q-learner in the simulator."""
    if settings.mode == "offline":
        return _train_offline
    return _train_student if settings.learner == "student" else _train_in_sim


def run_refit(job: RefitJob) -> RefitResult:
    """Identify, learn and evaluate one robot's model (see the module docstring).

    Raises:
        ConfigError: If the settings' student has the shooter's teacher or view and the
            task is not the shooter's (before anything is identified).
    """
    job.settings.check_student(job.task)
    progress = None if job.progress_path is None else ProgressFile(job.progress_path)
    with threadpool_limits(limits=1):
        if progress is not None:
            progress.report("identify")
        estimators, orders = identify_objects(job)
        if progress is not None:
            progress.report("train")
        bundle, training = _trainer(job.settings)(job, estimators, progress)
        if progress is not None:
            progress.report("evaluate")
        episodes = job.settings.eval_episodes
        env = job_env(job)
        success = evaluate_bundle(
            bundle, env, job.task, episodes=episodes, seed_base=EVAL_SEED_BASE
        )
        active = (
            None
            if job.active_bundle is None
            else evaluate_bundle(
                decode_bundle(job.active_bundle),
                env,
                job.task,
                episodes=episodes,
                seed_base=EVAL_SEED_BASE,
            )
        )
        metrics = {"success": success, "samples": len(job.u), "mode": job.settings.mode}
        bundle = dataclasses.replace(bundle, metrics=metrics)
    return RefitResult(
        robot=job.robot,
        version=job.version,
        orders=orders,
        bundle=encode_bundle(bundle),
        training=training,
        evaluation={"episodes": episodes, "success": success, "active_success": active},
    )
