"""The robot's action rule and a ``tiles`` bundle's policy over N envs at once.

- :class:`BatchHold`: the hold rule of :class:`~cvarl.shared.policy.HeldGreedy` per env
  (an action lasts while the key does, at most ``cap_steps``).
- :class:`BatchTilePolicy`: a ``tiles`` bundle's greedy policy for N robots, as
  :class:`~cvarl.shared.policies.TilePolicy` runs it on one (ties broken uniformly at
  random, by this module's draw).
- :func:`tile_rows`: :meth:`TileCoder.active_many <cvarl.shared.tiles.TileCoder.active_many>`
  as one compiled pass over the states (numba; the same cells, hash and rows), and
  :func:`tile_values`: ``W[x].sum(axis=1)``, the rows' values summed in numpy's order.
  ``tests/sim/test_batch_tiles.py`` checks both equal to the numpy forms, bit for bit.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cvarl.shared.bundle import ModelBundle
from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import HoldConfig, bundle_hold
from cvarl.shared.tiles import TileCoder
from cvarl.shared.visibility import VISIBLE
from cvarl.sim.batch_canonical import BatchCanonicalState
from cvarl.sim.batch_states import greedy_rows

__all__ = ["BatchHold", "BatchTilePolicy", "tile_rows", "tile_values"]

# The constants of cvarl.shared.tiles.hash_cells and its lost objects' cells.
_PRIME = np.uint64(0x100000001B3)
_BASIS = np.uint64(0xCBF29CE484222325)
_SHIFT = np.uint64(29)
_CODE_BASE = -1_000_000


@njit(cache=True)
def _active_rows(
    z: NDArray[np.float64],
    codes: NDArray[np.int64],
    inv_width: NDArray[np.float64],
    offsets: NDArray[np.float64],
    mask: NDArray[np.bool_],
    column_object: NDArray[np.int64],
    size: int,
) -> NDArray[np.intp]:
    n, n_active = z.shape[0], offsets.shape[0]
    modulus = np.uint64(size)
    out = np.empty((n, n_active), dtype=np.intp)
    for i in range(n):
        for t in range(n_active):
            h = _BASIS
            h ^= np.uint64(t)
            h *= _PRIME
            h ^= h >> _SHIFT
            for c in range(z.shape[1]):
                code = codes[i, column_object[c]]
                if not mask[t, c]:
                    cell = np.int64(0)
                elif code != VISIBLE:
                    cell = np.int64(_CODE_BASE - code)
                else:
                    cell = np.int64(np.floor(z[i, c] * inv_width[t] + offsets[t, c]))
                h ^= np.uint64(cell)
                h *= _PRIME
                h ^= h >> _SHIFT
            out[i, t] = np.intp(h % modulus)
    return out


def tile_rows(
    coder: TileCoder, z: NDArray[np.float64], codes: NDArray[np.int64]
) -> NDArray[np.intp]:
    """Return ``coder.active_many(z, codes)``, compiled: the rows of N states (N, active).

    Args:
        coder: The tile coder.
        z: The states' canonical states, shape (N, sum(dims)).
        codes: Each state's visibility code per object, shape (N, objects).
    """
    column_object = np.repeat(np.arange(len(coder.spec.dims)), coder.spec.dims)
    return _active_rows(
        np.ascontiguousarray(z, dtype=np.float64),
        np.ascontiguousarray(codes, dtype=np.int64),
        coder.inv_width[:, 0],
        coder.spec.offsets,
        coder.mask,
        column_object,
        coder.size,
    )


@njit(cache=True)
def tile_values(W: NDArray[np.float64], x: NDArray[np.intp]) -> NDArray[np.float64]:
    """Return ``W[x].sum(axis=1)``: each state's value per action, shape (k, actions).

    The rows are added first to last, as numpy sums that axis.

    Args:
        W: The weight table, shape (rows, actions).
        x: Each state's active rows, shape (k, active).
    """
    k, n_active = x.shape
    out = np.empty((k, W.shape[1]))
    for i in range(k):
        for a in range(W.shape[1]):
            out[i, a] = W[x[i, 0], a]
        for r in range(1, n_active):
            for a in range(W.shape[1]):
                out[i, a] += W[x[i, r], a]
    return out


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
            x = tile_rows(self.coder, z[index], codes[index])
            greedy = greedy_rows(tile_values(self.weights, x), self.rng)
            self.hold.decide(index, greedy, key[index])
        actions = self.hold.step()
        self.state.push(actions, ys)
        return actions
