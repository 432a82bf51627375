"""Tile coding of canonical states into hashed table rows (Sutton & Barto 2018, §9.5.4).

Each of ``n_tilings`` grids of cell ``width`` (in z units) is offset by a fraction of a
cell per dimension; an object that is not visible (or warming up) puts its visibility code
in place of its coordinates. Several widths give each width its own ``n_tilings`` grids
(multi-resolution tile coding). Every group of objects gets its own grids over its objects'
coordinates only (a group of all objects tiles the joint state; a group of one lets what
was learned about it carry over whatever the others do).

A tiling's cell is hashed into a row of the table by a fixed 64-bit mix of the tiling's
index and the cell's integer coordinates (:func:`hash_cells`), computed with numpy for all
tilings at once: training and the robot get the same rows on every platform and Python
version (Python's own ``hash`` of a tuple is not a format).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.errors import BundleError
from cvarl.shared.visibility import VISIBLE

__all__ = ["TileCoder", "TileSpec", "hash_cells"]

_PRIME = np.uint64(0x100000001B3)
_BASIS = np.uint64(0xCBF29CE484222325)
_SHIFT = np.uint64(29)
#: A not-visible object's cell coordinate: far from any real cell, one per code.
_CODE_BASE = -1_000_000


def hash_cells(cells: NDArray[np.int64], size: int) -> NDArray[np.intp]:
    """Return each row's table index: an FNV-style 64-bit mix of its integers, mod ``size``.

    Args:
        cells: Shape (K, C): per tiling, its index and its cell's coordinates.
        size: The table's row count.
    """
    h = np.full(cells.shape[0], _BASIS, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for column in cells.T.astype(np.uint64):
            h ^= column
            h *= _PRIME
            h ^= h >> _SHIFT
    return (h % np.uint64(size)).astype(np.intp)


@dataclass(frozen=True, eq=False)
class TileSpec:
    """A tile coding, as a bundle carries it.

    Attributes:
        dims: Dimension of z per object, in object order.
        groups: Object indices tiled together, one tuple per group.
        widths: Cell widths (z units), one set of ``n_tilings`` grids each.
        n_tilings: Grids per group and width.
        offsets: Per tiling (groups x widths x n_tilings, in that order), the grid's
            offset in cells per z dimension, shape (n_active, sum(dims)).
        size: Rows of the hashed table.
    """

    dims: tuple[int, ...]
    groups: tuple[tuple[int, ...], ...]
    widths: tuple[float, ...]
    n_tilings: int
    offsets: NDArray[np.float64]
    size: int

    def __post_init__(self) -> None:
        dims, groups = tuple(self.dims), tuple(tuple(g) for g in self.groups)
        if not dims or any(type(d) is not int or d < 1 for d in dims):
            raise BundleError(f"tiles.dims: expected ints >= 1 per object, got {dims}")
        if not groups or any(not g or not all(0 <= i < len(dims) for i in g) for g in groups):
            raise BundleError(
                f"tiles.groups: expected non-empty tuples of object indices 0..{len(dims) - 1}, "
                f"got {groups}"
            )
        widths = tuple(float(w) for w in self.widths)
        if not widths or not all(np.isfinite(w) and w > 0 for w in widths):
            raise BundleError(f"tiles.widths: expected positive widths in z units, got {widths}")
        if type(self.n_tilings) is not int or self.n_tilings < 1:
            raise BundleError(f"tiles.n_tilings: expected an int >= 1, got {self.n_tilings!r}")
        if type(self.size) is not int or self.size < 1:
            raise BundleError(f"tiles.size: expected an int >= 1, got {self.size!r}")
        offsets = np.asarray(self.offsets, dtype=np.float64)
        expected = (len(groups) * len(widths) * self.n_tilings, sum(dims))
        if offsets.shape != expected or not np.isfinite(offsets).all():
            raise BundleError(
                f"tiles.offsets: expected finite numbers of shape {expected}, got {offsets.shape}"
            )
        object.__setattr__(self, "dims", dims)
        object.__setattr__(self, "groups", groups)
        object.__setattr__(self, "widths", widths)
        object.__setattr__(self, "offsets", offsets)

    @property
    def n_active(self) -> int:
        """Active rows per state: one per tiling."""
        return len(self.offsets)

    @classmethod
    def random(
        cls,
        dims: Sequence[int],
        *,
        n_tilings: int,
        widths: Sequence[float],
        size: int,
        seed: int,
        groups: Sequence[Sequence[int]] | None = None,
    ) -> TileSpec:
        """Return a spec with offsets drawn uniformly in [0, 1) cells from ``seed``."""
        groups = [tuple(range(len(dims)))] if groups is None else [tuple(g) for g in groups]
        n_active = len(groups) * len(widths) * n_tilings
        offsets = np.random.default_rng(seed).random((n_active, sum(dims)))
        return cls(tuple(dims), tuple(groups), tuple(widths), n_tilings, offsets, size)


class TileCoder:
    """The active rows of a state under a :class:`TileSpec`.

    Args:
        spec: The tile coding.

    Attributes:
        inv_width: Per tiling, 1 / its cell width, shape (n_active, 1).
        mask: Per tiling, the z columns of its group's objects, shape (n_active, sum(dims)).
    """

    def __init__(self, spec: TileSpec) -> None:
        self.spec = spec
        self.size = spec.size
        self.n_active = spec.n_active
        starts = np.concatenate([[0], np.cumsum(spec.dims)]).astype(int)
        self._starts = starts
        per_group = len(spec.widths) * spec.n_tilings
        inv = np.repeat(1.0 / np.asarray(spec.widths), spec.n_tilings)
        self.inv_width = np.tile(inv, len(spec.groups))[:, None]
        # Each tiling sees its group's columns only: the others are masked to 0.
        mask = np.zeros((self.n_active, int(starts[-1])), dtype=bool)
        for g, group in enumerate(spec.groups):
            for i in group:
                mask[g * per_group : (g + 1) * per_group, starts[i] : starts[i + 1]] = True
        self.mask = mask

    def active(self, z: NDArray[np.float64], visibility: Sequence[int]) -> NDArray[np.intp]:
        """Return one table row per tiling, shape (n_active,).

        Args:
            z: The objects' canonical states, shape (sum(dims),).
            visibility: Each object's visibility code (a lost object's z is not read).
        """
        return self.active_many(z[None, :], np.asarray(visibility, dtype=np.int64)[None, :])[0]

    def active_many(self, z: NDArray[np.float64], codes: NDArray[np.int64]) -> NDArray[np.intp]:
        """Return the rows of many states at once (a batch of envs), shape (N, n_active).

        Args:
            z: The states' canonical states, shape (N, sum(dims)).
            codes: Each state's visibility code per object, shape (N, objects).
        """
        cells = np.floor(z[:, None, :] * self.inv_width + self.spec.offsets).astype(np.int64)
        for i in range(len(self.spec.dims)):
            lost = codes[:, i] != VISIBLE
            if lost.any():
                cells[lost, :, self._starts[i] : self._starts[i + 1]] = (
                    _CODE_BASE - codes[lost, i, None, None]
                )
        cells[:, ~self.mask] = 0
        n = len(z)
        tilings = np.broadcast_to(np.arange(self.n_active)[None, :, None], (n, self.n_active, 1))
        flat = np.concatenate([tilings, cells], axis=2).reshape(n * self.n_active, -1)
        return hash_cells(flat, self.size).reshape(n, self.n_active)
