"""Matplotlib on demand, for the modules that write PNG plots.

Importing ``matplotlib.pyplot`` takes about a second here, and every ``cvarl`` process
builds the whole command parser, so the plotting modules ask for pyplot only when they
draw. The backend is ``Agg``: plots go to files, never to a window.
"""

from __future__ import annotations

import functools
from types import ModuleType

__all__ = ["pyplot"]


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
