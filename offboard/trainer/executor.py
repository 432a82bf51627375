"""Where refits and training run: one interface, local worker processes or a Ray cluster.

:class:`LocalExecutor` runs jobs in worker processes on this machine (``spawn``: the
daemon's process holds Zenoh's threads, which a ``fork`` would copy half-alive); stopping
the daemon kills running jobs, whose versions are then never registered.
:class:`RayExecutor` runs the same job functions as Ray tasks, on a local Ray instance or on
the cluster at ``address``; Ray is the optional ``ray`` extra (``pip install 'cvarl[ray]'``).
Both return :class:`concurrent.futures.Future` objects, so the daemon does not care which.

Example (trainer.toml)::

    [executor]
    kind = "ray"
    address = "ray://10.0.0.5:10001"   # "" starts a local Ray instance
    workers = 2
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from cvarl.offboard.pools import kill_workers
from cvarl.shared.errors import ConfigError

__all__ = [
    "EXECUTOR_KINDS",
    "Executor",
    "ExecutorConfig",
    "LocalExecutor",
    "RayExecutor",
    "make_executor",
]

EXECUTOR_KINDS = ("local", "ray")

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True, kw_only=True)
class ExecutorConfig:
    """Where jobs run.

    Attributes:
        kind: ``local`` (worker processes) or ``ray``.
        workers: Most jobs at once (local: worker processes; ray: CPUs of a local
            instance). 0: one less than the cores, at least 1, so ingest keeps a core.
        address: Ray cluster address; empty starts a local Ray instance.
    """

    kind: str = "local"
    workers: int = 0
    address: str = ""

    def __post_init__(self) -> None:
        if self.kind not in EXECUTOR_KINDS:
            raise ConfigError(f"executor.kind: expected one of {EXECUTOR_KINDS}, got {self.kind!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0:
            raise ConfigError(f"executor.workers: expected an int >= 0, got {self.workers!r}")

    @property
    def worker_count(self) -> int:
        """The number of jobs that run at once."""
        return self.workers or max((os.cpu_count() or 2) - 1, 1)


class Executor(Protocol):
    """Runs picklable job functions somewhere and hands back futures."""

    def submit(self, fn: Callable[[T], R], arg: T) -> Future[R]:
        """Start ``fn(arg)``; return its future."""
        ...

    def shutdown(self) -> None:
        """Stop taking jobs; cancel the queued ones; stop the running ones."""
        ...


class LocalExecutor:
    """Jobs in local worker processes.

    Args:
        workers: Most worker processes.
    """

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn")
        )

    def __repr__(self) -> str:
        return f"LocalExecutor(workers={self.workers})"

    def submit(self, fn: Callable[[T], R], arg: T) -> Future[R]:
        """Start ``fn(arg)`` in a worker process."""
        return self._pool.submit(fn, arg)

    def shutdown(self) -> None:
        """Cancel queued jobs and kill the running ones (a refit can take minutes)."""
        kill_workers(self._pool)


class RayExecutor:
    """Jobs as Ray tasks.

    Args:
        address: A Ray cluster's address; empty starts a local instance.
        workers: CPUs of a local instance.

    Raises:
        ConfigError: If Ray is not installed.
    """

    def __init__(self, address: str, workers: int) -> None:
        try:
            import ray
        except ImportError as err:
            raise ConfigError("executor.kind = 'ray' needs Ray: pip install 'cvarl[ray]'") from err
        self._ray = ray
        self.address = address
        self._owns = not ray.is_initialized()
        if self._owns:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        self._remote: dict[Callable[..., Any], Any] = {}

    def __repr__(self) -> str:
        return f"RayExecutor({self.address or 'local'!r})"

    def submit(self, fn: Callable[[T], R], arg: T) -> Future[R]:
        """Start ``fn(arg)`` as a Ray task of one CPU."""
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = self._ray.remote(num_cpus=1)(fn)
        return remote.remote(arg).future()

    def shutdown(self) -> None:
        """Disconnect from Ray (and stop the local instance this executor started)."""
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()


def make_executor(config: ExecutorConfig) -> LocalExecutor | RayExecutor:
    """Return the executor a config names."""
    if config.kind == "ray":
        return RayExecutor(config.address, config.worker_count)
    return LocalExecutor(config.worker_count)
