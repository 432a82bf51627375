"""Process pools of the trainer and the experiments."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

__all__ = ["kill_workers"]


def kill_workers(pool: ProcessPoolExecutor) -> None:
    """Cancel the pool's queued tasks and kill its running workers.

    Python 3.14 has ``ProcessPoolExecutor.terminate_workers``; before it, the live
    workers are only reachable through the pool's ``_processes`` table.
    """
    workers = list((pool._processes or {}).values())  # shutdown empties the table
    pool.shutdown(wait=False, cancel_futures=True)
    for process in workers:
        process.kill()
