"""The policy a model bundle names: built by kind, run alike on the robot and in training.

:func:`make_policy` returns the bundle's policy: :class:`~cvarl.shared.policy.Policy` for a
``tabular`` bundle (a Q-table row per discrete state), :class:`TilePolicy` for ``tiles``
(tile-coded Q over each object's leading canonical states, current frame in). Both hold
and break ties with :class:`~cvarl.shared.policy.HeldGreedy`, and both are used as::

    action = policy.act(ys)     # ys: this frame's features by object name
    ... apply the action ...
    policy.push(action, ys)
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.bundle import ModelBundle
from cvarl.shared.canonical_state import VISIBLE, CanonicalState
from cvarl.shared.errors import BundleError
from cvarl.shared.policy import BundlePolicy, Insight, Policy
from cvarl.shared.tiles import TileCoder

__all__ = ["TilePolicy", "make_policy"]


class TilePolicy(BundlePolicy):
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
        if bundle.q_table.shape != bundle.q_shape:
            raise ValueError(
                f"TilePolicy: q_table is {bundle.q_table.shape}, expected {bundle.q_shape}"
            )
        self.state = CanonicalState(
            bundle.objects,
            width_px=bundle.width_px,
            leading=bundle.tiles.dims,
            current_frame=True,
        )
        super().__init__(bundle, self.state, rng)
        self._coder = TileCoder(bundle.tiles)
        self._weights = bundle.q_table
        self._codes: tuple[int, ...] | None = None

    def values(self, codes: tuple[int, ...]) -> NDArray[np.float64]:
        """Return Q of every action at the state last observed (its visibility ``codes``)."""
        return self._weights[self._coder.active(self.state.z, codes)].sum(axis=0)

    def act(self, ys: Mapping[str, NDArray[np.float64]]) -> int:
        """Return this frame's action (held, or the greedy one); does not push."""
        key, codes = self.state.observe(ys)
        self.last_state, self._codes = key, codes
        return self._rule.act_greedy(key, lambda: self.values(codes))

    def insight(self) -> Insight:
        """Return Q and each object's leading canonical states in the frame last acted on.

        Raises:
            ValueError: If no frame was acted on since the last reset.
        """
        if self.last_state is None or self._codes is None:
            raise ValueError("TilePolicy.insight: no frame acted on since the last reset")
        mu: dict[str, NDArray[np.float64] | None] = {}
        start = 0
        for name, dim, code in zip(self.state.names, self.state.dims, self._codes, strict=True):
            mu[name] = self.state.z[start : start + dim].copy() if code == VISIBLE else None
            start += dim
        return Insight(q=self.values(self._codes), mu=mu)


def make_policy(bundle: ModelBundle, rng: np.random.Generator | None = None) -> Policy | TilePolicy:
    """Return the policy of a bundle's kind.

    Raises:
        BundleError: If the kind is not one this build runs, or the bundle does not run
            (its table's shape, its layout).
    """
    kinds = {"tabular": Policy, "tiles": TilePolicy}
    if bundle.policy not in kinds:
        raise BundleError(f"bundle v{bundle.version}: unknown policy kind {bundle.policy!r}")
    try:
        return kinds[bundle.policy](bundle, rng=rng)
    except ValueError as err:
        raise BundleError(f"bundle v{bundle.version}: does not run: {err}") from err
