"""A student that copies a teacher from what it sees, under the robot's action rule.

DAgger (Ross, Gordon and Bagnell 2011): round 0 lets the teacher drive, held by the
robot's action rule; every later round lets the student's network drive, under the same
rule, while the teacher labels every decision frame with what it would do there. Every
round's frames are aggregated and the network refitted on all of them, so the student
learns what to do in the states its own mistakes lead to. Each round is scored on the
student's own rollouts: their goals or passes, and the share of its decisions that agree
with the teacher's labels there (not only on the teacher's frames).

What the student sees is its view (:mod:`~cvarl.offboard.learning.student_views`): the
robot's camera view (:func:`~cvarl.shared.mlp.student_input`), whose student deploys as
an ``mlp`` bundle that the robot evaluates with numpy alone
(:class:`~cvarl.shared.mlp.MlpSpec`; the robot's decisions match the network's, tested on
recorded frames), or the true state, a diagnostic of what the camera view lacks. The
network is a scikit-learn multilayer perceptron whose weights are exported.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.learning.student_views import StudentView
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.belief import BeliefModel
from cvarl.shared.bundle import Estimator, ModelBundle, make_bundle
from cvarl.shared.ego_motion import Kinematics
from cvarl.shared.mlp import MlpSpec
from cvarl.shared.policy import HeldChoice, HoldConfig
from cvarl.sim.fleet_game import Partner
from cvarl.sim.world import World

__all__ = [
    "DaggerPlayer",
    "FittedStudent",
    "StudentFrames",
    "StudentPlayer",
    "fit_student",
    "student_bundle",
]

#: A class the network never saw scores this far below every other.
_ABSENT_BIAS = -1e6


@dataclass
class StudentFrames:
    """Decision frames: the student's inputs and the teacher's labels, aggregated.

    Attributes:
        x: One input row per decision frame.
        labels: The teacher's action at each.
    """

    x: list[NDArray[np.float64]] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)

    def extend(self, other: StudentFrames) -> None:
        """Append another set of frames."""
        self.x += other.x
        self.labels += other.labels


@dataclass(frozen=True, eq=False)
class FittedStudent:
    """A fitted network over a view's inputs.

    Attributes:
        mean: Input centring.
        scale: Input scaling (> 0).
        hidden: (W, b) per ReLU hidden layer.
        out_weights: The output layer's weights, last hidden width x actions (the bundle's
            ``q_table``).
        out_bias: The output layer's bias, one per action (an action never seen in the
            labels scores far below every other).
        held_out_accuracy: Agreement with the labels on the tenth of the frames held out
            for early stopping (NaN when too few frames to hold any out).
    """

    mean: NDArray[np.float64]
    scale: NDArray[np.float64]
    hidden: tuple[tuple[NDArray[np.float64], NDArray[np.float64]], ...]
    out_weights: NDArray[np.float64]
    out_bias: NDArray[np.float64]
    held_out_accuracy: float

    def values(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return each action's score at inputs ``x`` (shape (..., n_in))."""
        h = (x - self.mean) / self.scale
        for W, b in self.hidden:
            h = np.maximum(h @ W + b, 0.0)
        return h @ self.out_weights + self.out_bias

    def act(self, x: NDArray[np.float64]) -> int:
        """Return the highest-scoring action at input ``x``."""
        return int(np.argmax(self.values(x)))

    def spec(
        self,
        dims: Sequence[int],
        features: Sequence[int],
        memory: Kinematics | None = None,
        belief: BeliefModel | None = None,
    ) -> MlpSpec:
        """Return the network as an ``mlp`` bundle carries it, for a camera view's layout.

        Args:
            dims: Leading canonical states per object.
            features: Current features per object.
            memory: The view's kinematics, if it reads the robot's motion.
            belief: What the view's belief is computed with, if it is a belief view.

        Raises:
            BundleError: If the network's input does not fit that layout.
        """
        return MlpSpec(
            tuple(dims),
            tuple(features),
            self.mean,
            self.scale,
            self.hidden,
            self.out_bias,
            memory=memory,
            belief=belief,
        )


def fit_student(
    frames: StudentFrames,
    *,
    hidden: Sequence[int] = (64, 64),
    seed: int = 0,
    max_iter: int = 100,
) -> FittedStudent:
    """Fit the network to the frames.

    Args:
        frames: The decision frames.
        hidden: Hidden layer widths.
        seed: Seeds the network's initial weights and its batches.
        max_iter: Training epochs at most; it stops earlier once the score on a tenth of
            the frames held out has not improved for 5 epochs.

    Raises:
        ValueError: If there are no frames.
    """
    if not frames.labels:
        raise ValueError("fit_student: no decision frames to fit")
    x = np.asarray(frames.x, dtype=np.float64)
    labels = np.asarray(frames.labels, dtype=np.int64)
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale[scale < 1e-9] = 1.0
    n_actions = len(ACTION_TABLE)
    classes = np.unique(labels)
    bias = np.full(n_actions, _ABSENT_BIAS)
    if len(classes) == 1:  # one action only: a network that always picks it
        layers = tuple(
            (np.zeros((fan_in, out)), np.zeros(out))
            for fan_in, out in zip([x.shape[1], *hidden[:-1]], hidden, strict=True)
        )
        bias[classes[0]] = 0.0
        return FittedStudent(mean, scale, layers, np.zeros((hidden[-1], n_actions)), bias, 1.0)
    # Imported here: every cvarl process builds the whole command parser, and scikit-learn
    # pulls in scipy.stats (a second of start-up), which only a fit needs.
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPClassifier

    net = MLPClassifier(
        hidden_layer_sizes=tuple(hidden),
        max_iter=max_iter,
        random_state=seed,
        early_stopping=len(labels) >= 200,
        n_iter_no_change=5,
    )
    with warnings.catch_warnings():  # max_iter is the budget: stopping there is no error
        warnings.simplefilter("ignore", ConvergenceWarning)
        net.fit((x - mean) / scale, labels)
    layers = tuple(
        (np.asarray(W), np.asarray(b))
        for W, b in zip(net.coefs_[:-1], net.intercepts_[:-1], strict=True)
    )
    out_w = np.zeros((net.coefs_[-1].shape[0], n_actions))
    if len(classes) == 2:  # one logistic unit: the second class's logit, the first's 0
        out_w[:, classes[1]] = net.coefs_[-1][:, 0]
        bias[classes[1]] = net.intercepts_[-1][0]
        bias[classes[0]] = 0.0
    else:
        out_w[:, classes] = net.coefs_[-1]
        bias[classes] = net.intercepts_[-1]
    held_out = float(net.best_validation_score_) if net.early_stopping else float("nan")
    return FittedStudent(mean, scale, layers, out_w, bias, held_out)


def student_bundle(
    *,
    robot: str,
    task: str,
    version: int,
    estimators: Sequence[Estimator],
    dims: Sequence[int],
    student: FittedStudent,
    hold: HoldConfig,
    width_px: int,
    memory: Kinematics | None = None,
    belief: BeliefModel | None = None,
    metrics: dict[str, float | int | str] | None = None,
) -> ModelBundle:
    """Return a camera view's student as an unsigned ``mlp`` bundle, holding as it was trained.

    ``memory`` is the view's kinematics when its input has the robot's motion, ``belief``
    what a belief view's belief is computed with.

    Raises:
        BundleError: If the network's input does not fit the estimators' and ``dims``'
            layout.
    """
    return make_bundle(
        version=version,
        robot=robot,
        task=task,
        objects=estimators,
        q_table=student.out_weights,
        metrics=metrics,
        policy="mlp",
        **hold.bundle_fields(),
        width_px=width_px,
        mlp=student.spec(dims, [est.q for est in estimators], memory, belief),
    )


class StudentPlayer:
    """The student driving through its view under the action rule, no teacher.

    How a student is scored where no bundle can carry it (a true-state view's); a camera
    view's student is scored as the robot runs it, from its bundle.

    Args:
        view: The student's view.
        student: The network.
        hold: The action rule.
    """

    def __init__(self, view: StudentView, student: FittedStudent, *, hold: HoldConfig) -> None:
        self.view, self.student = view, student
        self._choice = HeldChoice(hold)

    def reset(self, seed: int) -> None:
        """Start a trial."""
        self.view.reset()
        self._choice.reset()

    def act(self, world: World, robot: int) -> int:
        """Return the student's action (held, or its network's best)."""
        key, x = self.view.observe(world, robot)
        action = self._choice.act(key, lambda: self.student.act(x))
        self.view.executed(action)
        return action


class DaggerPlayer:
    """One robot in a DAgger round: the teacher or the student drives, the teacher labels.

    At every frame the teacher (a true-state player) gives its action, the label, and the
    view gives the student's input. Round 0 (no student) plays the teacher's labels, later
    rounds the student's network on its input; either is held by ``hold``, the rule the
    student's bundle runs on the robot. Frames where the driver decides are recorded, with
    whether the student's choice there agreed with the label.

    Args:
        teacher: The labelling player (it sees the world every frame).
        view: The student's view.
        hold: The action rule.
        student: The student's network; ``None``: the teacher drives.
    """

    def __init__(
        self,
        teacher: Partner,
        view: StudentView,
        *,
        hold: HoldConfig,
        student: FittedStudent | None = None,
    ) -> None:
        self.teacher, self.view, self.student = teacher, view, student
        self._choice = HeldChoice(hold)
        self.frames = StudentFrames()
        #: Decisions recorded, and how many of them the driver's choice matched the label.
        self.decisions = 0
        self.agreed = 0

    def reset(self, seed: int) -> None:
        """Start a trial."""
        self.teacher.reset(seed)
        self.view.reset()
        self._choice.reset()

    def act(self, world: World, robot: int) -> int:
        """Return the driver's action; record the frame if the driver decided."""
        key, x = self.view.observe(world, robot)
        label = self.teacher.act(world, robot)
        student = self.student
        choose = (lambda: label) if student is None else (lambda: student.act(x))
        action = self._choice.act(key, choose)
        if self._choice.decided:
            self.frames.x.append(x)
            self.frames.labels.append(label)
            self.decisions += 1
            self.agreed += int(action == label)
        self.view.executed(action)
        return action
