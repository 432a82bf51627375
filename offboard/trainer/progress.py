"""A refit's phase and time left, told by its worker process through a small JSON file.

A refit runs in a worker process (:mod:`cvarl.offboard.trainer.executor`), so the daemon
cannot ask it how far it is. The worker writes its phase (``identify``, ``train``,
``evaluate``) and, while training, the episodes done of the total to a file the daemon
names (:attr:`RefitJob.progress_path <cvarl.offboard.trainer.learning.RefitJob>`),
replacing it whole each time (write, then rename), so a reader sees the last report or
the one before, never half of one. The daemon reads it for its "refit running" log line
and the refit row that ``cvarl fleet status`` shows. A worker on another machine (a Ray
cluster) cannot write the daemon's file; its refits then show no phase.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["PHASES", "ProgressFile", "RefitProgress", "read_progress"]

PHASES = ("identify", "train", "evaluate")


@dataclass(frozen=True)
class RefitProgress:
    """One report of a refit's progress.

    Attributes:
        phase: One of :data:`PHASES`.
        done: Training episodes done (``train``), else 0.
        total: Training episodes in all (``train``), else 0.
        phase_s: Seconds since the phase began.
    """

    phase: str
    done: int
    total: int
    phase_s: float

    def seconds_left(self) -> float | None:
        """Return the training's time left at its pace so far; ``None`` outside training."""
        if self.phase != "train" or self.done <= 0 or self.total < self.done:
            return None
        return self.phase_s / self.done * (self.total - self.done)

    def describe(self) -> str:
        """Return the report as a person reads it, e.g. ``train 600/1500 episodes, ~40 s left``."""
        left = self.seconds_left()
        if left is None:
            return self.phase
        return f"{self.phase} {self.done}/{self.total} episodes, ~{left:.0f} s left"


class ProgressFile:
    """The worker's side: reports each phase and the training's episodes to ``path``.

    Args:
        path: The file the daemon named; its folder must exist.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._phase = ""
        self._phase_started = time.monotonic()

    def report(self, phase: str, done: int = 0, total: int = 0) -> None:
        """Write the phase (a new one restarts its clock) and the episodes done of total.

        Raises:
            ValueError: If ``phase`` is not one of :data:`PHASES`.
        """
        if phase not in PHASES:
            raise ValueError(f"refit phase {phase!r}: expected one of {PHASES}")
        if phase != self._phase:
            self._phase, self._phase_started = phase, time.monotonic()
        record = {
            "phase": phase,
            "done": done,
            "total": total,
            "phase_s": time.monotonic() - self._phase_started,
        }
        partial = self.path.with_name(self.path.name + ".partial")
        partial.write_text(json.dumps(record), encoding="utf-8")
        os.replace(partial, self.path)


def read_progress(path: str | Path) -> RefitProgress | None:
    """Return the last report in ``path``; ``None`` if there is none or it does not read."""
    try:
        record = json.loads(Path(path).read_text(encoding="utf-8"))
        progress = RefitProgress(
            str(record["phase"]),
            int(record["done"]),
            int(record["total"]),
            float(record["phase_s"]),
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return progress if progress.phase in PHASES else None
