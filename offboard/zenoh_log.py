"""Zenoh's own log, read back into Python's logging: its warnings and access-control denials.

Zenoh's Rust core writes its log to the process's standard output (fd 1) once
``zenoh.init_log_from_env_or`` is called, and zenoh-python offers no other way to it. Its
access control logs a refused message only at TRACE level, beside every allowed one, at
the target :data:`ACL_TARGET` (measured, eclipse-zenoh 1.10.2)::

    <zid> on Interface(lo)+CertCommonName(robot-r1)+Transport(Tls)+<zid>
        is unauthorized to Put (ingress) on cvarl/robot/r2/obs

(one line in the log).

:func:`capture_zenoh_log` turns fd 1 into a pipe that :class:`ZenohLogReader` reads on a
thread of its own: a denial becomes one WARNING naming who was refused what on which key
(at most once per 5 s per subject, action and key, with the running count), an allowed
message is dropped, and any other line is logged by the ``zenoh`` logger at its level.
The pipe's write end is non-blocking, so a reader held up by the GIL makes Zenoh drop log
lines, never stall routing.
"""

from __future__ import annotations

import fcntl
import logging
import os
import re
import threading
from collections import Counter

import zenoh

from cvarl.shared.logs import LogThrottle

__all__ = ["ACL_TARGET", "ZenohLogReader", "capture_zenoh_log"]

logger = logging.getLogger(__name__)
zenoh_logger = logging.getLogger("zenoh")

#: The Rust log target of Zenoh's access control.
ACL_TARGET = "zenoh::net::routing::interceptor::access_control"

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_DENIAL = re.compile(
    r"(?P<zid>[0-9a-f]+) on (?P<subject>\S+) is unauthorized to (?P<action>\w+)"
    r" \((?P<flow>\w+)\) on (?P<key>\S+)"
)
_IDENTITY = re.compile(r"(CertCommonName|Username)\(([^)]*)\)")
_LEVEL = re.compile(r"\b(TRACE|DEBUG|INFO|WARN|ERROR)\b")
_LEVELS = {"TRACE": logging.DEBUG, "DEBUG": logging.DEBUG, "INFO": logging.INFO}
_LEVELS.update({"WARN": logging.WARNING, "ERROR": logging.ERROR})
#: The pipe's size asked of Linux: room for bursts while the reader waits for the GIL.
_PIPE_BYTES = 1 << 20


class ZenohLogReader:
    """Turns Zenoh's log lines into Python log records (see the module docstring)."""

    def __init__(self, every_s: float = 5.0) -> None:
        self.denials: Counter[tuple[str, str, str]] = Counter()
        self._throttle = LogThrottle(every_s)

    def feed(self, line: str) -> None:
        """Log one line of Zenoh's log, or drop it if it tells of an allowed message."""
        line = _ANSI.sub("", line).strip()
        if not line or " is authorized to " in line:
            return
        denial = _DENIAL.search(line)
        if denial is None:
            level = _LEVEL.search(line)
            zenoh_logger.log(_LEVELS[level.group(1)] if level else logging.INFO, "%s", line)
            return
        names = dict(_IDENTITY.findall(denial["subject"]))
        who = names.get("CertCommonName") or names.get("Username") or "(no certificate name)"
        what = (who, f"{denial['action']} ({denial['flow']})", denial["key"])
        self.denials[what] += 1
        if self._throttle.due("\0".join(what)):
            logger.warning(
                "router: access control denied %s (zid %s) %s on %s (%d so far); the router "
                "config's access_control rules for %s do not allow it: check the client's "
                "certificate (robot-<id>) and the key prefix",
                who,
                denial["zid"],
                what[1],
                what[2],
                self.denials[what],
                who,
            )

    def read(self, fd: int) -> None:
        """Feed every line read from ``fd`` until it closes."""
        with os.fdopen(fd, "rb") as stream:
            for raw in stream:
                self.feed(raw.decode("utf-8", "replace"))


def capture_zenoh_log(*, acl: bool) -> ZenohLogReader:
    """Start Zenoh's log into this process's logging; call once, before opening a session.

    Takes over fd 1 (standard output): call it only in a process that prints nothing
    there, such as ``cvarl router``. ``RUST_LOG``, when set, replaces the levels chosen here.

    Args:
        acl: Also read access-control decisions (TRACE at :data:`ACL_TARGET`), to log
            denials; Zenoh then formats a line for every message the router checks.

    Returns:
        The reader, whose ``denials`` counts the denials seen.
    """
    read_fd, write_fd = os.pipe()
    try:
        fcntl.fcntl(write_fd, fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
    except OSError as err:  # an unprivileged process past /proc/sys/fs/pipe-max-size
        logger.debug("zenoh log: pipe kept at its default size (%s)", err)
    os.set_blocking(write_fd, False)
    os.dup2(write_fd, 1)
    os.close(write_fd)
    reader = ZenohLogReader()
    threading.Thread(target=reader.read, args=(read_fd,), name="zenoh-log", daemon=True).start()
    zenoh.init_log_from_env_or(f"warn,{ACL_TARGET}=trace" if acl else "warn")
    return reader
