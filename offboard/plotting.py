"""Matplotlib on demand, for the modules that write PNG plots.

Importing ``matplotlib.pyplot`` takes about a second here, and every ``cvarl`` process
builds the whole command parser, so the plotting modules ask for pyplot only when they
draw. The backend is ``Agg``: plots go to files, never to a window.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = ["plot_rates", "pyplot"]


@functools.cache
def pyplot() -> ModuleType:
    """Return ``matplotlib.pyplot`` on the file-only ``Agg`` backend, imported once.

    Returns:
        The ``matplotlib.pyplot`` module.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot

    return matplotlib.pyplot


def plot_rates(rates: Mapping[str, Any], path: Path, *, xlabel: str) -> None:
    """Draw named rates as horizontal bars with their intervals, in order, to a PNG.

    Args:
        rates: Label -> a rate with ``rate`` and ``interval`` (``(low, high)``), e.g.
            :class:`~cvarl.sim.fleet_eval.Rate`.
        path: The PNG file.
        xlabel: The x axis's label.
    """
    plt = pyplot()
    names = list(rates)
    values = [rates[name].rate for name in names]
    # Clipped at 0: at a rate of 0 or 1 the interval's end can miss it by a rounding error.
    low = [max(0.0, rates[name].rate - rates[name].interval[0]) for name in names]
    high = [max(0.0, rates[name].interval[1] - rates[name].rate) for name in names]
    fig, ax = plt.subplots(figsize=(9, 0.35 * len(names) + 1.5))
    ax.barh(range(len(names)), values, height=0.6, color="tab:blue")
    ax.errorbar(values, range(len(names)), xerr=[low, high], fmt="none", color="black")
    ax.set_yticks(range(len(names)), names)
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.set_xlabel(xlabel)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
