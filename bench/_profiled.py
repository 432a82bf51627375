"""Run a ``cvarl`` command with every Python thread under cProfile.

``python -m cProfile`` sees only the main thread, and the trainer's work is on its ingest
thread; this wraps ``threading.Thread.run`` as well, so each thread (and the main one)
writes ``<dir>/<thread name>.prof`` when it ends. Read them with ``pstats``.

Example:
    python bench/_profiled.py /tmp/prof trainer --config trainer.toml
"""

from __future__ import annotations

import argparse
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
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("folder", type=Path, help="where the .prof files go")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="the cvarl command to profile")
    args = parser.parse_args()
    if not args.args:
        parser.error("expected a cvarl command after DIR, for example: trainer --config t.toml")
    args.folder.mkdir(parents=True, exist_ok=True)
    profile_threads(args.folder)
    profiler = cProfile.Profile()
    try:
        return int(profiler.runcall(cli_main, args.args))
    finally:
        profiler.dump_stats(args.folder / "main.prof")


if __name__ == "__main__":
    sys.exit(main())
