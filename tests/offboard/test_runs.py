import logging
import os
import threading
import time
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


_LOCK = threading.Lock()


def _under_the_lock(task: int) -> int:
    with _LOCK:
        return task + 1


def _sleep_or_raise(task: tuple[str, str]) -> int:
    """Write this worker's pid and sleep for good, or raise once the sleeper is running."""
    kind, pid_file = task
    if kind == "sleep":
        Path(pid_file).write_text(str(os.getpid()))
        time.sleep(3600)
    while not Path(pid_file).exists():
        time.sleep(0.01)
    raise ValueError("the other task sleeps")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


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


@pytest.mark.timeout(60)
def test_workers_do_not_inherit_a_lock_another_thread_holds():
    # A forked child would copy the lock held, with no thread left to release it.
    holding = threading.Event()
    release = threading.Event()

    def hold() -> None:
        with _LOCK:
            holding.set()
            release.wait(30)

    holder = threading.Thread(target=hold)
    holder.start()
    holding.wait(5)
    try:
        assert parallel_map(_under_the_lock, [1, 2, 3], processes=2, desc="t") == [2, 3, 4]
    finally:
        release.set()
        holder.join()


@pytest.mark.timeout(60)
def test_a_failed_task_kills_the_workers_still_running(tmp_path):
    pid_file = tmp_path / "sleeper.pid"
    tasks = [("sleep", str(pid_file)), ("raise", str(pid_file))]
    with pytest.raises(ValueError, match="the other task sleeps"):
        parallel_map(_sleep_or_raise, tasks, processes=2, desc="t")
    sleeper = int(pid_file.read_text())
    deadline = time.monotonic() + 10
    while _alive(sleeper) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(sleeper)
