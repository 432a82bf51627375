"""BLAS thread count for the identification's hot paths, chosen by problem size.

CVA's products are tall and thin: an (N, d) block of channels against a window of a few
hundred columns at most, then eigen- and singular-value decompositions of matrices
below about 200 x 200. Splitting them over threads costs more in start-up and
synchronisation than it saves. Measured on the 2-core machine shared with other work
(OpenBLAS 0.3, pthreads; q = 8 outputs, m = 2 inputs, median of 7 calls), while the
other core was busy:

| N       | ``fit_cva(l=5)`` 1 thread | 2 threads | ``identify(l_max=8)`` 1 thread | 2 threads |
|---------|------------------:|----------:|------------------------:|----------:|
| 1 000   |   9.9 ms |  125 ms |   59 ms | 1092 ms |
| 10 000  |  26.5 ms |   90 ms |  117 ms |  366 ms |
| 100 000 |   176 ms |  235 ms |  738 ms | 1366 ms |

and with the machine quieter, the two were within noise of each other at every size
(10 vs 10 ms, 25 vs 26 ms, 201 vs 239 ms for ``fit_cva``). One thread is never much
slower and often far faster up to at least N = 1e5; only past ``_MULTI_THREAD_ELEMENTS``
elements per Gram pass (N times window columns) does the default ``"auto"`` leave BLAS
its own thread count. ``blas_threads=None`` leaves BLAS untouched at every size; an int
sets that many threads. The choice changes the order of floating-point sums only: the
models agree to rounding (tests/offboard/test_identify_threads.py).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator

from threadpoolctl import ThreadpoolController

from cvarl.shared.errors import IdentificationError

__all__ = ["BlasThreads", "blas_threads_for", "limited_blas"]

#: ``"auto"``, None (leave BLAS as it is) or a thread count >= 1.
BlasThreads = int | str | None

#: Gram-pass size (rows times window columns) above which "auto" stops limiting BLAS
#: to one thread: 10x the largest size measured faster on one thread (N = 1e5, 160 columns).
_MULTI_THREAD_ELEMENTS = 160_000_000


@functools.cache
def _controller() -> ThreadpoolController:
    """The process's thread pools, inspected once (0.3 ms; limiting through it: 8 us)."""
    return ThreadpoolController()


def blas_threads_for(setting: BlasThreads, n_rows: int, width: int) -> int | None:
    """Return the BLAS thread limit for a problem, or None to leave BLAS as it is.

    Args:
        setting: ``"auto"`` (by size), None (no limit) or a thread count >= 1.
        n_rows: Number of rows N of the record.
        width: Columns of the widest stacked window, (l + k)(m + q).

    Raises:
        IdentificationError: If ``setting`` is not one of these.
    """
    if setting is None:
        return None
    if setting == "auto":
        return 1 if n_rows * width <= _MULTI_THREAD_ELEMENTS else None
    if isinstance(setting, int) and not isinstance(setting, bool) and setting >= 1:
        return setting
    raise IdentificationError(
        f"blas_threads: expected 'auto', None or an int >= 1, got {setting!r}; 'auto' "
        f"picks one thread for the sizes where that is fastest"
    )


@contextlib.contextmanager
def limited_blas(limit: int | None) -> Iterator[None]:
    """Run the block with BLAS limited to ``limit`` threads (None: no change)."""
    if limit is None:
        yield
        return
    with _controller().limit(limits=limit, user_api="blas"):
        yield
