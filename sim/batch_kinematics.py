"""Array forms of the scalar controllers' geometry: the ball's roll, intercepts, hypot.

The ball's and the receiver's predictions of :mod:`cvarl.sim.behaviors` (``_roll``,
``_roll_time``, ``_intercept``) for k envs at once: a branch becomes a mask, a loop with
an early exit every candidate at once. ``math.hypot`` is (nearly always) correctly
rounded; ``np.hypot`` differs in the last bit once in about 200 pairs, which can flip a
controller's threshold. :func:`hypot` is CPython's algorithm, compiled (numba, as the
world's kernels are), since as numpy calls it would cost more than the rest of a step.
:func:`select` is ``np.select`` as nested ``np.where``: the same values, without
``np.select``'s checks and broadcasting (7 against 32 us a call at 64 envs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from cvarl.sim import behaviors as bh

__all__ = ["Rolling", "hypot", "intercept", "nonzero", "roll_time", "select"]

#: The smallest normal float (C's DBL_MIN).
_DBL_MIN = float(np.finfo(np.float64).tiny)


def select(
    conditions: Sequence[NDArray[np.bool_]], choices: Sequence[ArrayLike], default: ArrayLike
) -> NDArray:
    """Return ``np.select(conditions, choices, default)``: per element, the first true choice.

    Args:
        conditions: Masks, each of shape (k,).
        choices: One array of shape (k,) or scalar per mask.
        default: Where no mask is true.
    """
    out = default
    for condition, choice in zip(reversed(conditions), reversed(choices), strict=True):
        out = np.where(condition, choice, out)
    return np.asarray(out)


@njit(cache=True)
def hypot(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``math.hypot(x, y)`` element by element, bit for bit; x, y of shape (k,).

    A compiled loop: as numpy calls, CPython's algorithm takes some 45 of them a pair.
    """
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = _hypot_pair(x[i], y[i])
    return out


@njit(cache=True, inline="always")
def _hypot_pair(x: float, y: float) -> float:
    """Return ``math.hypot(x, y)``: CPython's ``vector_norm`` for two coordinates.

    The squares are split exactly (Dekker's product) and summed with compensation, then
    the square root gets one differential correction.

    References:
        CPython 3.11, ``Modules/mathmodule.c``: ``vector_norm``, ``dl_mul``, ``dl_split``,
        ``dl_fast_sum``; Dekker (1971), "A floating-point technique for extending the
        available precision", Numer. Math. 18.
    """
    x, y = abs(x), abs(y)
    if math.isinf(x) or math.isinf(y):
        return math.inf
    if math.isnan(x) or math.isnan(y):
        return math.nan
    top = max(x, y)
    if top == 0.0:
        return top
    unit = 1.0
    if math.frexp(top)[1] < -1023:  # CPython first rescales by DBL_MIN (exactly)
        unit = _DBL_MIN
        x, y, top = x / unit, y / unit, top / unit
    scale = math.ldexp(1.0, -math.frexp(top)[1])
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for v in (x * scale, y * scale):
        hi, lo = _product(v, v)
        total = csum + hi
        frac1 += lo
        frac2 += (csum - total) + hi
        csum = total
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _product(-h, h)
    total = csum + hi
    frac1 += lo
    frac2 += (csum - total) + hi
    h += (total - 1.0 + (frac1 + frac2)) / (2.0 * h)
    return unit * (h / scale)


@njit(cache=True, inline="always")
def _product(a: float, b: float) -> tuple[float, float]:
    """Return a * b exactly as (rounded product, remainder): Dekker's ``mul12``."""
    ah, al = _halves(a)
    bh, bl = _halves(b)
    p = ah * bh
    q = ah * bl + al * bh
    z = p + q
    return z, p - z + q + al * bl


@njit(cache=True, inline="always")
def _halves(v: float) -> tuple[float, float]:
    """Split v into a 26-bit high part and the rest (Veltkamp's split, 2 ** 27 + 1)."""
    t = v * 134217729.0
    hi = t - (t - v)
    return hi, v - hi


def nonzero(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``d or 1e-9`` element by element."""
    return np.where(d == 0.0, 1e-9, d)


class Rolling:
    """``_roll`` of :mod:`~cvarl.sim.behaviors` for k balls, its per-ball terms found once.

    Args:
        ball: (x_m, y_m, vx_mps, vy_mps), shape (k, 4).
        decel_mps2: The rolling deceleration.
    """

    def __init__(self, ball: NDArray[np.float64], decel_mps2: float) -> None:
        self.x, self.y, vx, vy = ball.T
        speed = hypot(vx, vy)
        self.rolling = speed >= 1e-6
        self.speed = np.where(self.rolling, speed, 1.0)
        self.ux, self.uy = vx / self.speed, vy / self.speed
        self.stop_s = self.speed / decel_mps2
        self.decel_mps2 = decel_mps2

    def at(self, t_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return where each ball is after t_s, shape (k,)."""
        t = np.minimum(t_s, self.stop_s)
        travel = self.speed * t - 0.5 * self.decel_mps2 * t * t
        return (
            np.where(self.rolling, self.x + self.ux * travel, self.x),
            np.where(self.rolling, self.y + self.uy * travel, self.y),
        )


def roll_time(
    speed_mps: float | NDArray[np.float64], distance_m: NDArray[np.float64], decel_mps2: float
) -> NDArray[np.float64]:
    """``roll_time`` of :mod:`~cvarl.sim.behaviors`, element by element."""
    rest = np.sqrt(np.maximum(speed_mps * speed_mps - 2.0 * decel_mps2 * distance_m, 0.0))
    return (speed_mps - rest) / decel_mps2


def intercept(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    ball: NDArray[np.float64],
    speed_mps: float,
    decel_mps2: float,
    contact_m: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``intercept`` of :mod:`~cvarl.sim.behaviors` for robots at (x, y), element by element."""
    bx, by = ball[:, 0], ball[:, 1]
    rolling = Rolling(ball, decel_mps2)
    for _ in range(bh._INTERCEPT_STEPS):
        reach_m = np.maximum(hypot(bx - x, by - y) - contact_m, 0.0)
        bx, by = rolling.at(reach_m / speed_mps)
    return bx, by
