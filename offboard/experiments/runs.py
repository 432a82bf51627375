"""Run folders and parallel work with a progress bar, shared by the experiments.

A run folder holds ``config.json`` (every setting and the seed), ``results.json`` (every
figure) and the PNG plots of one experiment run.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import platform
import signal
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from tqdm import tqdm

from cvarl.offboard.pools import kill_workers
from cvarl.shared.errors import ConfigError

__all__ = [
    "default_processes",
    "parallel_map",
    "prepare_run_folder",
    "to_jsonable",
    "write_json",
]

logger = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")


def to_jsonable(value: Any) -> Any:
    """Return ``value`` with numpy scalars and arrays turned into plain JSON types."""
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def write_json(path: Path, value: Any) -> None:
    """Write ``value`` as indented JSON, atomically (temp file, then rename)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(to_jsonable(value), indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def prepare_run_folder(out: Path, experiment: str, config: Mapping[str, Any]) -> Path:
    """Create the run folder and write its ``config.json``.

    Args:
        out: The folder (created with parents if missing).
        experiment: The experiment's name, e.g. ``table2``.
        config: Every setting of the run, the seed included.

    Returns:
        The folder.

    Raises:
        ConfigError: If the folder cannot be made there (a file in its path, no permission).
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(
            f"--out {out}: cannot make the run folder ({err.strerror}: {err.filename}); "
            "pass a folder you can write"
        ) from err
    write_json(
        out / "config.json",
        {
            "experiment": experiment,
            "config": dict(config),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "python": sys.version.split()[0],
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
        },
    )
    return out


def default_processes() -> int:
    """Return the worker count: every core this process may use."""
    return max(1, len(os.sched_getaffinity(0)))


def parallel_map(
    fn: Callable[[T], R],
    tasks: Sequence[T] | Iterable[T],
    *,
    processes: int,
    desc: str,
    retries: int = 2,
) -> list[R]:
    """Map ``fn`` over ``tasks`` in worker processes, in order, with a progress bar.

    A worker that dies (a native crash aborts the process; chipmunk does on a failed
    assertion) breaks the pool: the tasks it lost are logged and rerun in a fresh pool,
    up to ``retries`` times, instead of the run waiting forever for them. An exception
    raised by ``fn`` is not retried: it propagates.

    Args:
        fn: A picklable function of one task.
        tasks: The tasks.
        processes: Worker count; 1 runs in this process (easier to debug and profile).
        desc: The progress bar's label.
        retries: Fresh pools to try after a worker died.

    Returns:
        The results in task order.

    Raises:
        RuntimeError: If workers still die after ``retries`` fresh pools.
    """
    items = list(tasks)
    logger.info("%s: %d task(s) on %d process(es)", desc, len(items), max(processes, 1))
    bar = _Progress(len(items), desc)
    results: dict[int, R] = {}
    try:
        if processes <= 1:
            for i, item in enumerate(items):
                results[i] = fn(item)
                bar.update()
        else:
            for attempt in range(retries + 1):
                pending = [i for i in range(len(items)) if i not in results]
                if not pending:
                    break
                if attempt:
                    logger.warning(
                        "%s: a worker process died; rerunning %d lost task(s) in a fresh pool "
                        "(retry %d of %d)",
                        desc,
                        len(pending),
                        attempt,
                        retries,
                    )
                _run_pool(fn, items, pending, processes, results, bar)
            lost = len(items) - len(results)
            if lost:
                raise RuntimeError(
                    f"{desc}: {lost} task(s) lost to dying worker processes after {retries} "
                    "retries; run with --processes 1 to see the crash in this process"
                )
        return [results[i] for i in range(len(items))]
    finally:
        bar.close()


class _Progress:
    """A progress bar on a terminal; without one (a log file, CI), a log line now and then."""

    def __init__(self, total: int, desc: str, *, log_every_s: float = 10.0) -> None:
        self._bar = tqdm(total=total, desc=desc, file=sys.stderr, disable=None)
        self._total, self._desc, self._every_s = total, desc, log_every_s
        self._done = 0
        self._started = self._logged = time.monotonic()

    def update(self) -> None:
        """Count one finished task."""
        self._bar.update()
        self._done += 1
        now = time.monotonic()
        if self._bar.disable and (now - self._logged >= self._every_s or self._done == self._total):
            self._logged = now
            logger.info(
                "%s: %d of %d done, %.0f s",
                self._desc,
                self._done,
                self._total,
                now - self._started,
            )

    def close(self) -> None:
        """Close the bar."""
        self._bar.close()


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C reaches the whole process group, but only the parent acts.

    The parent kills the workers and reports the interruption in one line; a worker that
    took the signal itself would print its own ``KeyboardInterrupt`` traceback.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_pool(
    fn: Callable[[T], R],
    items: list[T],
    pending: list[int],
    processes: int,
    results: dict[int, R],
    bar: _Progress,
) -> None:
    """Run the pending tasks in one pool, filling ``results`` with those that finish.

    Workers come from a fork server, not from forking this process: a process that has
    run Zenoh sessions, OpenCV or a progress bar holds threads, and a child forked from it
    may inherit a lock one of them held and wait on it forever (a quick Table 1 run
    never finished in CI, after the Zenoh and serial tests). On any failure (a task's
    exception, Ctrl-C, a test timeout) the workers are killed, or the interpreter would
    wait for them at exit.
    """
    context = multiprocessing.get_context("forkserver")
    with ProcessPoolExecutor(processes, mp_context=context, initializer=_ignore_sigint) as pool:
        futures = {pool.submit(fn, items[i]): i for i in pending}
        try:
            for future in as_completed(futures):
                try:
                    result = future.result()
                except BrokenProcessPool:
                    continue  # lost with the dead worker: the caller reruns it
                results[futures[future]] = result
                bar.update()
        except BaseException:
            kill_workers(pool)
            raise
