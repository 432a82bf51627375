"""Structured logging, configured once by the command-line entry point.

Library modules only call ``logging.getLogger(__name__)``; :func:`configure_logging` is
called by ``cvarl``'s ``main`` and nowhere else. Two formats: ``text`` for a person at a
terminal and ``json`` (one object per line) for journald and log shippers.
"""

from __future__ import annotations

import json
import logging
import sys
import time

__all__ = ["JsonFormatter", "LogThrottle", "configure_logging"]

_STANDARD_ATTRS = frozenset(logging.makeLogRecord({}).__dict__) | {"message", "asctime"}


class JsonFormatter(logging.Formatter):
    """Format a record as one JSON object: time, level, logger, message and any extras."""

    def format(self, record: logging.LogRecord) -> str:
        """Return the record as a single JSON line."""
        entry: dict[str, object] = {
            "t": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for key, value in record.__dict__.items():
            if key not in _STANDARD_ATTRS and not key.startswith("_"):
                entry[key] = value if isinstance(value, int | float | str | bool) else repr(value)
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return json.dumps(entry)


class LogThrottle:
    """Rate-limits a repeated log line: due at most once per ``every_s`` for each key.

    A flood of bad input must be counted, not logged line by line. Log the first of a kind
    and then one every ``every_s``, with the running count in the line.

    Example:
        if self._throttle.due("ack"):
            logger.warning("rejected ack: %s (%d so far)", err, self.rejected)
    """

    def __init__(self, every_s: float = 5.0) -> None:
        self.every_s = every_s
        self._last_s: dict[str, float] = {}

    def due(self, key: str) -> bool:
        """Return whether a line of ``key`` may be logged now (and if so, note it)."""
        now = time.monotonic()
        if now - self._last_s.get(key, -self.every_s) < self.every_s:
            return False
        self._last_s[key] = now
        return True


def configure_logging(level: str = "info", fmt: str = "text") -> None:
    """Configure the root logger once for a cvarl process.

    Args:
        level: One of debug, info, warning, error.
        fmt: ``text`` (human readable) or ``json`` (one JSON object per line).

    Raises:
        ValueError: If level or fmt is not one of the accepted values.
    """
    levels = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING}
    levels["error"] = logging.ERROR
    if level not in levels:
        raise ValueError(f"log level: expected one of {sorted(levels)}, got {level!r}")
    if fmt not in ("text", "json"):
        raise ValueError(f"log format: expected 'text' or 'json', got {fmt!r}")
    handler = logging.StreamHandler(sys.stderr)
    if fmt == "json":
        handler.setFormatter(JsonFormatter())
    else:
        handler.setFormatter(
            logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s", "%H:%M:%S")
        )
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(levels[level])
