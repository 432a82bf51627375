"""Run a ``cvarl`` command with every Python thread under cProfile.

``python -m cProfile`` sees only the main thread, and the trainer's work is on its ingest
thread; this wraps ``threading.Thread.run`` as well, so each thread (and the main one)
writes ``<dir>/<thread name>.prof`` when it ends. Read them with ``pstats``.

Example:
    python bench/_profiled.py /tmp/prof trainer --config trainer.toml
"""

from __future__ import annotations

import cProfile
import re
import sys
import threading
from pathlib import Path

from cvarl.shared.cli import main as cli_main


def profile_threads(folder: Path) -> None:
    """Profile every thread started from now on, each into its own file under ``folder``."""
    run = threading.Thread.run

    def profiled_run(self: threading.Thread) -> None:
        profiler = cProfile.Profile()
        try:
            profiler.runcall(run, self)
        finally:
            profiler.dump_stats(folder / f"{_safe(self.name)}.prof")

    threading.Thread.run = profiled_run  # type: ignore[method-assign]


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def main() -> int:
    """Profile ``cvarl <args>``: ``_profiled.py DIR ARGS...``."""
    if len(sys.argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    folder = Path(sys.argv[1])
    folder.mkdir(parents=True, exist_ok=True)
    profile_threads(folder)
    profiler = cProfile.Profile()
    try:
        return int(profiler.runcall(cli_main, sys.argv[2:]))
    finally:
        profiler.dump_stats(folder / "main.prof")


if __name__ == "__main__":
    sys.exit(main())
