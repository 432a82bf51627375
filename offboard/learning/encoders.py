"""State representations for learning: what the learner sees of the world at each step.

Every encoder gives, per control step, a discrete ``key`` (the state of a tabular learner
and the event that ends a held action) and a continuous vector ``z`` (the input of a
tile-coded learner), with a visibility code per object. Encoders:

- :class:`CvaEncoder`: the paper's. z is the canonical state mu(t) of each object from its
  CVA estimator (unit variance by construction), or mu(t+1) with the current frame in it;
  key is the state index of the robot's :class:`~cvarl.shared.policy.StatePipeline` (3
  bins per element in the paper), so a tabular Q-table learned on it deploys unchanged in
  a model bundle.
- :class:`RawEncoder`: the last ``window`` observations, each feature normalised by its
  own mean and deviation; key quantizes every normalised feature into 3 bins
  (< -1, [-1, 1), >= 1). window = 1 is "current observation", the paper's baseline.
- :class:`OracleEncoder`: true world state from ``info`` (ball and goal or receiver in the
  robot's frame, the ball's velocity and the receiver's), an upper bound no camera-based
  learner has.

:class:`TabularFeatures` and :class:`TileFeatures` turn (key, z, visibility) into the active
feature indices of :class:`~cvarl.offboard.learning.qlearning.SparseQ`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import Estimator
from cvarl.shared.canonical_state import (
    VISIBLE,
    WARMING_UP,
    CanonicalState,
    LostSide,
    three_bin_key,
)
from cvarl.shared.policy import StatePipeline
from cvarl.shared.tiles import TileCoder, TileSpec

__all__ = [
    "NO_ACTION",
    "CvaEncoder",
    "Encoder",
    "Observation",
    "OracleEncoder",
    "RawEncoder",
    "TabularFeatures",
    "TileFeatures",
]

Features = Mapping[str, NDArray[np.float64]]

#: An observation's ``last_action`` before the first action of an episode.
NO_ACTION = -1


class Observation:
    """What an encoder gives per step: discrete key, continuous z, visibility per object.

    ``last_action`` is the action applied at the step before (``NO_ACTION`` at the first
    step of an episode): the robot's own command, which it knows whatever it sees.
    ``frames_unseen`` counts, per object, the frames since it was last seen (0 while it is
    seen; empty by default).
    """

    __slots__ = ("frames_unseen", "key", "last_action", "visibility", "z")

    def __init__(
        self,
        key: int,
        z: NDArray[np.float64],
        visibility: tuple[int, ...],
        last_action: int = NO_ACTION,
        frames_unseen: tuple[int, ...] = (),
    ) -> None:
        self.key = key
        self.z = z
        self.visibility = visibility
        self.last_action = last_action
        self.frames_unseen = frames_unseen


class Encoder(Protocol):
    """A state representation (see the module docstring)."""

    #: Dimension of z per object, in object order.
    dims: tuple[int, ...]

    def reset(self) -> None:
        """Forget the history (start of an episode)."""

    def observe(self, ys: Features, info: Mapping[str, Any]) -> Observation:
        """Return the representation of the current step."""

    def push(self, action: int, ys: Features) -> None:
        """Record the action applied at this step with this step's features."""


class CvaEncoder:
    """Canonical states of each object from its CVA estimator (see the module docstring).

    Args:
        estimators: One per object, in state-layout order.
        width_px: Image width (for the lost-side codes).
        leading: Per object, how many leading canonical states go into z (the paper: "first
            a few vectors might be sufficient to predict"); ``None`` keeps all n. With it,
            the key is the 3-bin quantization of those states (with visibility codes), so a
            held action ends when they change, not when a state the learner ignores does;
            without it, the key is the pipeline's state index (a bundle's Q-table row).
        current_frame: z is :meth:`~cvarl.shared.policy.ObjectState.mu_next`, the state
            with the current frame in it, instead of the paper's mu(t), which sees the
            frames up to t-1 only; needs ``leading`` (a bundle's state index is mu(t)'s).

    Raises:
        ValueError: If ``current_frame`` is set without ``leading``.
    """

    def __init__(
        self,
        estimators: Sequence[Estimator],
        *,
        width_px: int,
        leading: Sequence[int] | None = None,
        current_frame: bool = False,
    ) -> None:
        self.state = CanonicalState(
            estimators, width_px=width_px, leading=leading, current_frame=current_frame
        )
        self.estimators = tuple(estimators)
        self.width_px = width_px
        self._actions = np.asarray(ACTION_TABLE, dtype=np.float64)
        self._last_action = NO_ACTION

    @property
    def current_frame(self) -> bool:
        """Whether z holds mu_next (the current frame in)."""
        return self.state.current_frame

    @property
    def pipeline(self) -> StatePipeline:
        """The objects' state pipeline."""
        return self.state.pipeline

    @property
    def names(self) -> tuple[str, ...]:
        """The objects, in layout order."""
        return self.state.names

    @property
    def keys_are_states(self) -> bool:
        """Whether the key is the pipeline's state index (a bundle's Q-table row)."""
        return self.state.keys_are_states

    @property
    def dims(self) -> tuple[int, ...]:
        """Dimension of z per object."""
        return self.state.dims

    def reset(self) -> None:
        """Forget every object's history, the canonical states last seen and the action."""
        self.state.reset()
        self._last_action = NO_ACTION

    def observe(self, ys: Features, info: Mapping[str, Any]) -> Observation:
        """Return the key, the objects' canonical states and their visibility codes."""
        key, visibility = self.state.observe(ys)
        return Observation(
            key, self.state.z, visibility, self._last_action, self.state.lost.frames_unseen()
        )

    def push(self, action: int, ys: Features) -> None:
        """Append (u(t), y(t)) to every object's history."""
        self.state.push(self._actions[action], ys)
        self._last_action = action


class RawEncoder:
    """The last ``window`` raw observations, normalised per feature.

    Args:
        objects: Object names, in order.
        mean: Per object, the features' mean, shape (q,).
        std: Per object, the features' standard deviation, shape (q,).
        width_px: Image width (for the lost-side codes).
        window: Number of frames (1: current observation only).
    """

    def __init__(
        self,
        objects: Sequence[str],
        mean: Mapping[str, NDArray[np.float64]],
        std: Mapping[str, NDArray[np.float64]],
        *,
        width_px: int,
        window: int = 1,
    ) -> None:
        if window < 1:
            raise ValueError(f"window: expected >= 1, got {window}")
        self.objects = tuple(objects)
        self.window = window
        #: Per object, the features' mean and the reciprocal of their deviation.
        self.mean = {name: np.asarray(mean[name], dtype=np.float64) for name in self.objects}
        self.inv_std = {name: 1.0 / np.asarray(std[name], dtype=np.float64) for name in objects}
        self.dims = tuple(window * len(self.mean[name]) for name in self.objects)
        self._history: dict[str, deque[NDArray[np.float64]]] = {
            name: deque(maxlen=window - 1) for name in self.objects
        }
        self._z = np.zeros(sum(self.dims))
        self._lost = LostSide(self.objects, width_px)
        self._last_action = NO_ACTION

    def reset(self) -> None:
        """Forget the earlier frames, the window last seen and the action."""
        for frames in self._history.values():
            frames.clear()
        self._lost.reset()
        self._z[:] = 0.0
        self._last_action = NO_ACTION

    def observe(self, ys: Features, info: Mapping[str, Any]) -> Observation:
        """Return the 3-bin key and the normalised window of every object."""
        key = 0
        visibility = []
        start = 0
        for name, dim in zip(self.objects, self.dims, strict=True):
            now = (ys[name] - self.mean[name]) * self.inv_std[name]
            frames = [now, *reversed(self._history[name])]
            code = self._lost.code(name, ys[name])
            if code == VISIBLE and (
                len(frames) < self.window or any(np.isnan(f).any() for f in frames)
            ):
                code = WARMING_UP
            if code == VISIBLE:
                self._z[start : start + dim] = np.concatenate(frames)
                key = key * (3**dim + 2) + three_bin_key(self._z[start : start + dim], ())
            else:  # one "not visible" and one "warming up" value, as the CVA states have
                key = key * (3**dim + 2) + 3**dim + (code == WARMING_UP)
            visibility.append(code)
            start += dim
        return Observation(
            key, self._z, tuple(visibility), self._last_action, self._lost.frames_unseen()
        )

    def push(self, action: int, ys: Features) -> None:
        """Remember this step's normalised features for the window, and the action."""
        if self.window > 1:
            for name in self.objects:
                self._history[name].append((ys[name] - self.mean[name]) * self.inv_std[name])
        self._last_action = action


class OracleEncoder:
    """True world state from ``info``, in the learner's frame (see the module docstring).

    Args:
        task: ``shoot`` (ball and goal) or ``pass`` (ball and receiver).
        control_hz: Control rate, for the receiver's velocity.
    """

    #: Scales that make each true quantity about unit size: metres and metres per second.
    DISTANCE_M = 1.0
    SPEED_MPS = 0.5
    TARGET_M = 3.0
    #: The key's 3 bins are at +-KEY_EDGE of z: 0.33 m, 0.17 m/s and 1 m for the target.
    #: At +-1 of z the key hardly changed (a receiver 1.8-2.8 m away, a pass rolling under
    #: 0.15 m/s), so every action was held to the cap (docs/results/README.md, "The
    #: true-state row").
    KEY_EDGE = 1.0 / 3.0

    def __init__(self, task: str, control_hz: float = 30.0) -> None:
        if task not in ("shoot", "pass"):
            raise ValueError(f"task: expected 'shoot' or 'pass', got {task!r}")
        self.task = task
        self.control_hz = control_hz
        self.dims = (2, 2, 2) if task == "shoot" else (2, 2, 2, 2)
        self._z = np.zeros(sum(self.dims))
        self._visibility = (VISIBLE,) * len(self.dims)
        self._unseen = (0,) * len(self.dims)
        self._last_action = NO_ACTION
        # The receiver's position at the last observation, and at the step before it.
        self._receiver: tuple[float, float] | None = None
        self._last_receiver: tuple[float, float] | None = None

    def reset(self) -> None:
        """Forget the last action and where the receiver was."""
        self._last_action = NO_ACTION
        self._receiver = self._last_receiver = None

    def observe(self, ys: Features, info: Mapping[str, Any]) -> Observation:
        """Return ball position and velocity and the target in the robot frame.

        The target is the goal-mouth centre, or the receiver's position followed by its
        velocity over the last control step (zero at the first step of an episode), as the
        hand-coded passer estimates it: a patrolling receiver's pose does not say which way
        it drives.
        """
        x, y, heading = info["pose"]
        c, s = math.cos(heading), math.sin(heading)
        bx, by, bvx, bvy = info["ball"]
        if self.task == "shoot":
            goal = info["goal"]
            tx, ty = goal["x_m"], 0.5 * (goal["y_left_m"] + goal["y_right_m"])
        else:
            tx, ty = info["other"][0], info["other"][1]
        vectors = [
            (bx - x, by - y, self.DISTANCE_M),
            (bvx, bvy, self.SPEED_MPS),
            (tx - x, ty - y, self.TARGET_M),
        ]
        if self.task == "pass":
            last_x, last_y = self._last_receiver or (tx, ty)
            hz = self.control_hz
            vectors.append(((tx - last_x) * hz, (ty - last_y) * hz, self.SPEED_MPS))
            self._receiver = (tx, ty)
        z = self._z
        for i, (dx, dy, scale) in enumerate(vectors):
            z[2 * i] = (c * dx + s * dy) / scale
            z[2 * i + 1] = (-s * dx + c * dy) / scale
        key = three_bin_key(z, (), self.KEY_EDGE)
        return Observation(key, z, self._visibility, self._last_action, self._unseen)

    def push(self, action: int, ys: Features) -> None:
        """Remember the action, and where the receiver was at this step."""
        self._last_action = action
        self._last_receiver = self._receiver


class TabularFeatures:
    """One active feature per discrete state: the hashed key.

    Args:
        size: Size of the hashed table.
    """

    def __init__(self, size: int = 1 << 20) -> None:
        self.size = size
        self.n_active = 1

    def index(self, key: int) -> int:
        """Return the table row of a discrete state ``key``."""
        return hash(key) % self.size

    def active(self, obs: Observation) -> NDArray[np.intp]:
        """Return the state's single feature index."""
        return np.array([self.index(obs.key)], dtype=np.intp)


class TileFeatures:
    """Tile coding of z into a hashed table (:mod:`cvarl.shared.tiles`, as a robot runs it).

    Args:
        dims: Dimension of z per object.
        n_tilings: Number of tilings per group and width.
        width: Cell width in z units, or one width per resolution.
        size: Size of the hashed table.
        seed: Seeds the offsets.
        groups: Object indices tiled together, one tuple per group; ``None`` is one group
            of every object.

    Raises:
        ValueError: If a group is empty or names an object that is not in ``dims``, or a
            width is not positive.
    """

    def __init__(
        self,
        dims: Sequence[int],
        *,
        n_tilings: int = 8,
        width: float | Sequence[float] = 0.5,
        size: int = 1 << 20,
        seed: int = 0,
        groups: Sequence[Sequence[int]] | None = None,
    ) -> None:
        widths = [float(w) for w in np.atleast_1d(np.asarray(width, dtype=np.float64))]
        self.spec = TileSpec.random(
            dims, n_tilings=n_tilings, widths=widths, size=size, seed=seed, groups=groups
        )
        self._coder = TileCoder(self.spec)
        self.size = size
        self.n_active = self.spec.n_active

    def active(self, obs: Observation) -> NDArray[np.intp]:
        """Return one feature index per tiling of every group."""
        return self._coder.active(obs.z, obs.visibility)
