import logging
import os
from pathlib import Path

import pytest

from cvarl.offboard.experiments.runs import parallel_map


def _square_or_die_once(task: tuple[int, str]) -> int:
    """Square the number; the task 3 kills its worker the first time (as chipmunk aborts)."""
    value, marker = task
    if value == 3 and not Path(marker).exists():
        Path(marker).touch()
        os._exit(134)
    return value * value


def _always_die(task: int) -> int:
    os._exit(134)


def _raise(task: int) -> int:
    raise ValueError(f"bad task {task}")


def test_results_come_back_in_task_order_in_this_process_and_in_workers(tmp_path):
    tasks = [(i, str(tmp_path / "never")) for i in range(6) if i != 3]
    assert parallel_map(_square_or_die_once, tasks, processes=1, desc="t") == [0, 1, 4, 16, 25]
    assert parallel_map(_square_or_die_once, tasks, processes=2, desc="t") == [0, 1, 4, 16, 25]


def test_a_dead_worker_is_logged_and_its_lost_tasks_rerun(tmp_path, caplog):
    marker = tmp_path / "died"
    tasks = [(i, str(marker)) for i in range(6)]
    with caplog.at_level(logging.WARNING):
        results = parallel_map(_square_or_die_once, tasks, processes=2, desc="t")
    assert results == [0, 1, 4, 9, 16, 25]
    assert marker.exists()
    assert "worker process died" in caplog.text and "retry 1 of 2" in caplog.text


def test_workers_that_keep_dying_end_the_run_with_an_error_instead_of_hanging():
    with pytest.raises(RuntimeError, match=r"lost to dying worker processes after 1 retries"):
        parallel_map(_always_die, [1, 2], processes=2, desc="t", retries=1)


def test_an_exception_in_a_task_propagates_without_retries():
    with pytest.raises(ValueError, match="bad task 2"):
        parallel_map(_raise, [2], processes=2, desc="t")
