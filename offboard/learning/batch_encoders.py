"""Table 2's state representations for N envs at once, built from the single-env ones.

:func:`batch_representation` takes an encoder and feature map of
:mod:`~cvarl.offboard.learning.encoders` (what a learner sees in the pymunk world) and
returns the same representation over a batch: per frame and env the continuous z, the
visibility codes, the key (the hold's discrete state, the tabular learner's state) and the
active feature rows, equal to what the single encoder and feature map give for that
env's frames (``tests/offboard/test_batch_encoders.py``). Q-weights learned on the batch
are then played unchanged by the single-env learner in pymunk.

- :class:`~cvarl.offboard.learning.encoders.CvaEncoder` with the current frame:
  :class:`~cvarl.sim.batch_canonical.BatchCanonicalState`.
- :class:`~cvarl.offboard.learning.encoders.CvaEncoder` keyed by the robot's state index
  (the paper's row): :class:`~cvarl.sim.batch_states.BatchStates`.
- :class:`~cvarl.offboard.learning.encoders.RawEncoder` of one frame (the current
  observation): :class:`BatchCurrentObservation`.

Feature maps: :class:`~cvarl.offboard.learning.encoders.TileFeatures` through
:meth:`~cvarl.shared.tiles.TileCoder.active_many` (compiled:
:func:`~cvarl.sim.batch_tiles.tile_rows`),
:class:`~cvarl.offboard.learning.encoders.TabularFeatures` by the same hash of the key.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cvarl.offboard.learning.encoders import CvaEncoder, RawEncoder, TabularFeatures, TileFeatures
from cvarl.offboard.learning.episodes import FeatureMap
from cvarl.shared.errors import ConfigError
from cvarl.shared.tiles import TileCoder
from cvarl.shared.visibility import (
    LOST_CENTRE,
    LOST_LEFT,
    LOST_RIGHT,
    NEVER_SEEN,
    VISIBLE,
    WARMING_UP,
)
from cvarl.sim.batch_canonical import BatchCanonicalState
from cvarl.sim.batch_states import BatchStates
from cvarl.sim.batch_tiles import tile_rows

__all__ = ["BatchCurrentObservation", "BatchRepresentation", "batch_representation"]

Frames = Mapping[str, NDArray[np.float64]]
#: Python's hash of a non-negative int is the int modulo this prime (TabularFeatures).
_HASH_MODULUS = (1 << 61) - 1


class _BatchEncoder(Protocol):
    def reset(self, index: ArrayLike) -> None: ...

    def observe(
        self, ys: Frames, index: NDArray[np.int64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]: ...

    def push(self, actions: ArrayLike, ys: Frames) -> None: ...


class BatchCurrentObservation:
    """:class:`~cvarl.offboard.learning.encoders.RawEncoder` with ``window`` 1, for N envs.

    Args:
        encoder: The single-env encoder (its objects, means and deviations).
        width_px: Image width (for the lost-side codes).
        n_envs: N.

    Raises:
        ConfigError: If the encoder's window is longer than one frame.
    """

    def __init__(self, encoder: RawEncoder, *, width_px: int, n_envs: int) -> None:
        if encoder.window != 1:
            raise ConfigError(
                f"BatchCurrentObservation: encodes the current frame only, got a window of "
                f"{encoder.window} frames"
            )
        self.objects = encoder.objects
        self.dims = encoder.dims
        self.mean = [encoder.mean[name] for name in self.objects]
        self.inv_std = [encoder.inv_std[name] for name in self.objects]
        self._third_px = width_px / 3.0
        self._starts = np.concatenate([[0], np.cumsum(self.dims)]).astype(int)
        self.z = np.zeros((n_envs, sum(self.dims)))
        self._last_side = np.full((n_envs, len(self.objects)), NEVER_SEEN, dtype=np.int64)
        self._all = np.arange(n_envs)

    def reset(self, index: ArrayLike) -> None:
        """Forget the envs' last frames and where their objects were seen."""
        self.z[index] = 0.0
        self._last_side[index] = NEVER_SEEN

    def observe(
        self, ys: Frames, index: NDArray[np.int64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
        """Return z, the codes and the keys of the envs ``index`` (default all) this frame."""
        rows = self._all if index is None else np.asarray(index, dtype=np.int64)
        codes = np.empty((len(rows), len(self.objects)), dtype=np.int64)
        key = np.zeros(len(rows), dtype=np.int64)
        for i, name in enumerate(self.objects):
            y = ys[name][rows]
            # Seen by its x (where it was seen is remembered); visible when whole.
            seen = ~np.isnan(y[:, 0])
            whole = seen & ~np.isnan(y).any(axis=1)
            third = np.floor(y[:, 0] / self._third_px)
            side = np.where(third <= 0, LOST_LEFT, np.where(third >= 2, LOST_RIGHT, LOST_CENTRE))
            self._last_side[rows[seen], i] = side[seen]
            codes[:, i] = np.where(
                whole, VISIBLE, np.where(seen, WARMING_UP, self._last_side[rows, i])
            )
            start, stop = self._starts[i], self._starts[i + 1]
            self.z[rows[whole], start:stop] = (y[whole] - self.mean[i]) * self.inv_std[i]
            dim = stop - start
            bins = np.zeros(len(rows), dtype=np.int64)
            for column in self.z[rows, start:stop].T:
                bins = 3 * bins + (column >= -1.0) + (column >= 1.0)
            # A "not visible" and a "warming up" value after the 3**dim bins, as RawEncoder's.
            hidden = 3**dim + (codes[:, i] == WARMING_UP)
            key = key * (3**dim + 2) + np.where(whole, bins, hidden)
        return self.z[rows], codes, key

    def push(self, actions: ArrayLike, ys: Frames) -> None:
        """Nothing to remember: the current frame is all it encodes."""


class _PaperStates:
    """The robot's state index as key (the paper's tabular row), for N envs."""

    def __init__(self, encoder: CvaEncoder, n_envs: int) -> None:
        self._states = BatchStates(encoder.estimators, n_envs)
        self._empty = np.zeros((n_envs, 0))
        self._codes = np.zeros((n_envs, 0), dtype=np.int64)

    def reset(self, index: ArrayLike) -> None:
        self._states.reset(index)

    def observe(
        self, ys: Frames, index: NDArray[np.int64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
        key = self._states.state(ys)
        rows = slice(None) if index is None else index
        return self._empty[rows], self._codes[rows], key[rows]

    def push(self, actions: ArrayLike, ys: Frames) -> None:
        self._states.push(actions, ys)


class BatchRepresentation:
    """A representation's state and features for N envs (see the module docstring).

    Use :func:`batch_representation` to build one.

    Args:
        encoder: The batched encoder.
        coder: The tile coder, or ``None`` for the tabular hash of the key.
        table_size: Rows of the tabular table (with ``coder`` ``None``).
    """

    def __init__(self, encoder: _BatchEncoder, coder: TileCoder | None, table_size: int) -> None:
        self.encoder = encoder
        self.coder = coder
        self.table_size = table_size

    def reset(self, index: ArrayLike) -> None:
        """Forget the envs' histories (their episodes start)."""
        self.encoder.reset(index)

    def observe(
        self, ys: Frames, index: NDArray[np.int64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
        """Update from this frame; return z, codes and keys of the envs ``index``.

        Call it once per frame and env: it remembers where lost objects were seen.
        """
        return self.encoder.observe(ys, index)

    def rows(
        self, z: NDArray[np.float64], codes: NDArray[np.int64], key: NDArray[np.int64]
    ) -> NDArray[np.intp]:
        """Return the active feature rows of states, shape (k, active)."""
        if self.coder is not None:
            return tile_rows(self.coder, z, codes)
        return ((key % _HASH_MODULUS) % self.table_size).astype(np.intp)[:, None]

    def push(self, actions: ArrayLike, ys: Frames) -> None:
        """Append every env's action and frame to its history."""
        self.encoder.push(actions, ys)


def batch_representation(
    encoder: object, features: FeatureMap, *, width_px: int, n_envs: int
) -> BatchRepresentation:
    """Return the batched form of a single-env encoder and feature map.

    Args:
        encoder: A :class:`CvaEncoder` (with the current frame, or keyed by the robot's
            state index) or a one-frame :class:`RawEncoder`.
        features: Its :class:`TileFeatures` or :class:`TabularFeatures`.
        width_px: Image width.
        n_envs: N.

    Raises:
        ConfigError: If there is no batched form of the encoder or the feature map.
    """
    batched: _BatchEncoder
    if isinstance(encoder, CvaEncoder) and encoder.current_frame:
        batched = BatchCanonicalState(
            encoder.estimators, encoder.dims, width_px=width_px, n_envs=n_envs
        )
    elif isinstance(encoder, CvaEncoder) and encoder.keys_are_states:
        batched = _PaperStates(encoder, n_envs)
    elif isinstance(encoder, RawEncoder):
        batched = BatchCurrentObservation(encoder, width_px=width_px, n_envs=n_envs)
    else:
        raise ConfigError(
            f"batch_representation: no batched form of {type(encoder).__name__}; expected a "
            "CvaEncoder (current frame or state index) or a one-frame RawEncoder"
        )
    if isinstance(features, TileFeatures):
        return BatchRepresentation(batched, TileCoder(features.spec), features.size)
    if isinstance(features, TabularFeatures):
        return BatchRepresentation(batched, None, features.size)
    raise ConfigError(
        f"batch_representation: no batched form of {type(features).__name__}; expected "
        "TileFeatures or TabularFeatures"
    )
