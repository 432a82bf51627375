"""A self-pipe that wakes a thread blocked in ``select`` on a serial port or pty."""

from __future__ import annotations

import contextlib
import os
import select

__all__ = ["Wakeup"]


class Wakeup:
    """A pipe one thread writes to so that another's ``select`` returns.

    ``set()`` never blocks: when a wake-up is already pending it does nothing more.
    """

    def __init__(self) -> None:
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)
        os.set_blocking(self._read_fd, False)

    def fileno(self) -> int:
        """The read end, for ``select``."""
        return self._read_fd

    def set(self) -> None:
        """Wake the waiting thread (safe from any thread)."""
        with contextlib.suppress(BlockingIOError):
            os.write(self._write_fd, b"!")

    def drain(self) -> None:
        """Consume pending wake-ups."""
        with contextlib.suppress(BlockingIOError):
            os.read(self._read_fd, 4096)

    def wait(self, timeout_s: float) -> bool:
        """Sleep until ``set()`` or the timeout.

        Args:
            timeout_s: Longest sleep in s.

        Returns:
            Whether a wake-up came.
        """
        ready, _, _ = select.select([self._read_fd], [], [], max(0.0, timeout_s))
        self.drain()
        return bool(ready)

    def close(self) -> None:
        """Close both ends."""
        os.close(self._read_fd)
        os.close(self._write_fd)
