"""The policy a model bundle names: built by kind, run alike on the robot and in training.

:func:`make_policy` returns the bundle's policy: :class:`~cvarl.shared.policy.Policy` for a
``tabular`` bundle (a Q-table row per discrete state), :class:`TilePolicy` for ``tiles``
(tile-coded Q over each object's leading canonical states, current frame in),
:class:`MlpPolicy` for ``mlp`` (a network over the same states and the visibility codes,
:mod:`cvarl.shared.mlp`). All hold and break ties with
:class:`~cvarl.shared.policy.HeldGreedy`, and all are used as::

    action = policy.act(ys)     # ys: this frame's features by object name
    ... apply the action ...
    policy.push(action, ys)
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.belief import Belief, ball_and_goal
from cvarl.shared.bundle import ModelBundle
from cvarl.shared.canonical_state import VISIBLE, CanonicalState
from cvarl.shared.ego_motion import EgoMotion
from cvarl.shared.errors import BundleError
from cvarl.shared.mlp import student_input
from cvarl.shared.policy import BundlePolicy, Insight, Policy
from cvarl.shared.tiles import TileCoder

__all__ = ["MlpPolicy", "TilePolicy", "make_policy"]


class _CanonicalPolicy(BundlePolicy, ABC):
    """A policy over each object's leading canonical states (current frame in) and codes.

    Args:
        bundle: A verified bundle.
        dims: Leading canonical states per object (its tiles' or network's).
        rng: Random generator for tie-breaking; a fresh unseeded one when ``None``.
    """

    def __init__(
        self, bundle: ModelBundle, dims: tuple[int, ...], rng: np.random.Generator | None
    ) -> None:
        if bundle.q_table.shape != bundle.q_shape:
            raise ValueError(
                f"{type(self).__name__}: q_table is {bundle.q_table.shape}, expected "
                f"{bundle.q_shape}"
            )
        self.state = CanonicalState(
            bundle.objects, width_px=bundle.width_px, leading=dims, current_frame=True
        )
        super().__init__(bundle, self.state, rng)
        self._weights = bundle.q_table
        self._codes: tuple[int, ...] | None = None

    @abstractmethod
    def values(self, codes: tuple[int, ...]) -> NDArray[np.float64]:
        """Return every action's value at the state last observed (its visibility ``codes``)."""

    def act(self, ys: Mapping[str, NDArray[np.float64]]) -> int:
        """Return this frame's action (held, or the greedy one); does not push."""
        key, codes = self.state.observe(ys)
        self.last_state, self._codes = key, codes
        self._observed(ys)
        return self._rule.act_greedy(key, lambda: self.values(codes))

    def _observed(self, ys: Mapping[str, NDArray[np.float64]]) -> None:
        """Take note of the frame just observed, beyond its canonical state (every frame)."""

    def insight(self) -> Insight:
        """Return the values and each object's leading canonical states last acted on.

        Raises:
            ValueError: If no frame was acted on since the last reset.
        """
        if self.last_state is None or self._codes is None:
            name = type(self).__name__
            raise ValueError(f"{name}.insight: no frame acted on since the last reset")
        mu: dict[str, NDArray[np.float64] | None] = {}
        start = 0
        for name, dim, code in zip(self.state.names, self.state.dims, self._codes, strict=True):
            mu[name] = self.state.z[start : start + dim].copy() if code == VISIBLE else None
            start += dim
        return Insight(q=self.values(self._codes), mu=mu)


class TilePolicy(_CanonicalPolicy):
    """The greedy policy of a ``tiles`` bundle (see the module docstring).

    Args:
        bundle: A verified bundle of kind ``tiles``.
        rng: Random generator for tie-breaking; a fresh unseeded one when ``None``.

    Raises:
        ValueError: If the bundle is not of kind ``tiles`` or its table's shape is wrong.
    """

    def __init__(self, bundle: ModelBundle, rng: np.random.Generator | None = None) -> None:
        if bundle.policy != "tiles" or bundle.tiles is None:
            raise ValueError(f"TilePolicy: runs tiles bundles, got kind {bundle.policy!r}")
        super().__init__(bundle, bundle.tiles.dims, rng)
        self._coder = TileCoder(bundle.tiles)

    def values(self, codes: tuple[int, ...]) -> NDArray[np.float64]:
        """Return Q of every action at the state last observed (its visibility ``codes``)."""
        return self._weights[self._coder.active(self.state.z, codes)].sum(axis=0)


class MlpPolicy(_CanonicalPolicy):
    """The greedy policy of an ``mlp`` bundle: the network's highest-scoring action.

    Args:
        bundle: A verified bundle of kind ``mlp``.
        rng: Random generator for tie-breaking; a fresh unseeded one when ``None``.

    Raises:
        ValueError: If the bundle is not of kind ``mlp`` or its output's shape is wrong.
    """

    def __init__(self, bundle: ModelBundle, rng: np.random.Generator | None = None) -> None:
        if bundle.policy != "mlp" or bundle.mlp is None:
            raise ValueError(f"MlpPolicy: runs mlp bundles, got kind {bundle.policy!r}")
        super().__init__(bundle, bundle.mlp.dims, rng)
        self._mlp = bundle.mlp
        self._ys: list[NDArray[np.float64]] = []
        memory = bundle.mlp.memory
        self._ego = None if memory is None else EgoMotion(len(self.state.names), memory)
        self._moved: NDArray[np.float64] | None = None
        self._belief = None if bundle.mlp.belief is None else Belief(bundle.mlp.belief)
        self._believed: NDArray[np.float64] | None = None
        if self._belief is not None:
            self._belief_objects = ball_and_goal(bundle.objects)
        self._acted = False

    def _observed(self, ys: Mapping[str, NDArray[np.float64]]) -> None:
        """Keep the frame's features and the robot's motion or belief, as the network reads."""
        self._ys = [ys[name] for name in self.state.names]
        self._acted = True
        if self._ego is not None:
            self._moved = self._ego.features(self.state.lost.frames_unseen())
        if self._belief is not None:
            ball, goal = self._belief_objects
            self._believed = self._belief.observe(ys[ball], ys[goal])

    def values(self, codes: tuple[int, ...]) -> NDArray[np.float64]:
        """Return the network's score of every action at the frame last observed."""
        if self._believed is not None:
            return self._mlp.values(self._believed, self._weights)
        x = student_input(self.state.z, codes, self._ys, self._moved)
        return self._mlp.values(x, self._weights)

    def reset(self) -> None:
        """Forget the history, the robot's motion and its belief (start of an episode)."""
        super().reset()
        self._acted = False
        self._believed = None
        if self._ego is not None:
            self._ego.reset()
        if self._belief is not None:
            self._belief.reset()

    def push(self, action: int, ys: Mapping[str, NDArray[np.float64]]) -> None:
        """Append (u(t), y(t)) after the action of step t was applied.

        The robot's motion and belief count only the frames this policy acted on: the pairs
        replayed into its history when it becomes active (before its first frame) leave
        them as an episode starts in training.
        """
        super().push(action, ys)
        if self._acted:
            u = self.action_vector(action)
            if self._ego is not None:
                self._ego.moved(u)
            if self._belief is not None:
                self._belief.moved(u)
        self._acted = False


def make_policy(
    bundle: ModelBundle, rng: np.random.Generator | None = None
) -> Policy | TilePolicy | MlpPolicy:
    """Return the policy of a bundle's kind.

    Raises:
        BundleError: If the kind is not one this build runs, or the bundle does not run
            (its table's shape, its layout).
    """
    kinds = {"tabular": Policy, "tiles": TilePolicy, "mlp": MlpPolicy}
    if bundle.policy not in kinds:
        raise BundleError(f"bundle v{bundle.version}: unknown policy kind {bundle.policy!r}")
    try:
        return kinds[bundle.policy](bundle, rng=rng)
    except ValueError as err:
        raise BundleError(f"bundle v{bundle.version}: does not run: {err}") from err
