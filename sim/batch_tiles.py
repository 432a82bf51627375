"""The robot's action rule and a ``tiles`` bundle's policy over N envs at once.

- :class:`BatchHold`: the hold rule of :class:`~cvarl.shared.policy.HeldGreedy` per env
  (an action lasts while the key does, at most ``cap_steps``).
- :class:`BatchTilePolicy`: a ``tiles`` bundle's greedy policy for N robots, as
  :class:`~cvarl.shared.policies.TilePolicy` runs it on one (ties broken uniformly at
  random, by this module's draw).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.bundle import ModelBundle
from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import HoldConfig, bundle_hold
from cvarl.shared.tiles import TileCoder
from cvarl.sim.batch_canonical import BatchCanonicalState
from cvarl.sim.batch_states import greedy_rows

__all__ = ["BatchHold", "BatchTilePolicy"]


class BatchHold:
    """Per env, the action held and for how long (the rule of ``HeldGreedy``).

    Args:
        hold: The hold settings.
        n_envs: N.
    """

    def __init__(self, hold: HoldConfig, n_envs: int) -> None:
        self.hold = hold
        self.held = np.zeros(n_envs, dtype=np.int64)
        self.key = np.full(n_envs, -1, dtype=np.int64)
        self.action = np.zeros(n_envs, dtype=np.int64)

    def reset(self, index: NDArray[np.int64]) -> None:
        """The envs' next frame decides (their episode starts)."""
        self.held[index] = 0

    def deciding(self, key: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Return which envs choose an action at this frame of discrete states ``key``."""
        keeps = self.hold.keeps(self.held, same_state=key == self.key)
        return (self.held == 0) | ~keeps

    def decide(self, index: NDArray[np.int64], actions: NDArray[np.int64], key: NDArray) -> None:
        """Record the actions chosen by the envs ``index`` in their states ``key``."""
        self.action[index] = actions
        self.key[index] = key
        self.held[index] = 0

    def step(self) -> NDArray[np.int64]:
        """Return every env's action for this frame and count it held one more step."""
        self.held += 1
        return self.action.copy()


class BatchTilePolicy:
    """A ``tiles`` bundle's greedy policy on N robots' features (``TilePolicy``, batched).

    Args:
        bundle: A verified ``tiles`` bundle.
        n_envs: N.
        rng: Generator for tie-breaking.

    Raises:
        ConfigError: If the bundle is not of kind ``tiles``.
    """

    def __init__(self, bundle: ModelBundle, n_envs: int, rng: np.random.Generator) -> None:
        if bundle.policy != "tiles" or bundle.tiles is None:
            raise ConfigError(f"BatchTilePolicy: runs tiles bundles, got kind {bundle.policy!r}")
        self.objects = tuple(est.object for est in bundle.objects)
        self.state = BatchCanonicalState(
            bundle.objects, bundle.tiles.dims, width_px=bundle.width_px, n_envs=n_envs
        )
        self.coder = TileCoder(bundle.tiles)
        self.weights = np.asarray(bundle.q_table, dtype=np.float64)
        self.hold = BatchHold(bundle_hold(bundle), n_envs)
        self.rng = rng

    def reset(self, index: NDArray[np.int64]) -> None:
        """Forget the envs' histories (their episodes start)."""
        self.state.reset(index)
        self.hold.reset(index)

    def act(self, ys: Mapping[str, NDArray[np.float64]]) -> NDArray[np.int64]:
        """Return every env's action on this frame and push (action, frame) at once."""
        z, codes, key = self.state.observe(ys)
        deciding = self.hold.deciding(key)
        index = np.flatnonzero(deciding)
        if len(index):
            x = self.coder.active_many(z[index], codes[index])
            greedy = greedy_rows(self.weights[x].sum(axis=1), self.rng)
            self.hold.decide(index, greedy, key[index])
        actions = self.hold.step()
        self.state.push(actions, ys)
        return actions
