"""A Zenoh session's settings, shared by the robot's agent, the trainer and the commands.

:class:`ZenohConfig` is the ``[zenoh]`` table of a robot's or the trainer's TOML file;
:func:`open_config` turns it into a ``zenoh.Config``: the JSON5 file it names (TLS, ACL
credentials), overridden by the table's mode, endpoints and scouting. Zenoh is imported
only when a session is opened, so the contracts in ``shared`` load without it.

Example:
    [zenoh]
    config_file = "/etc/cvarl/zenoh-robot.json5"
    mode = "client"
    connect = ["tls/10.0.0.2:7447"]
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

from cvarl.shared.errors import ConfigError
from cvarl.shared.keys import DEFAULT_PREFIX, check_chunk

__all__ = ["ZenohConfig", "open_config", "open_session"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ZenohConfig:
    """The Zenoh session.

    Attributes:
        config_file: A Zenoh JSON5 config file; the keys below override it.
        mode: ``client`` (recommended, through a router) or ``peer``.
        connect: Endpoints to connect to, for example ``tcp/10.0.0.2:7447``.
        listen: Endpoints to listen on.
        multicast_scouting: Off by default (docs/DESIGN.md, "Measured pitfalls").
        prefix: Leading key chunk(s) of every key.
        retry_s: Seconds between attempts to open the session while it fails.
    """

    config_file: str = ""
    mode: str = "client"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    prefix: str = DEFAULT_PREFIX
    retry_s: float = 2.0

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer"):
            raise ConfigError(f"zenoh.mode: expected 'client' or 'peer', got {self.mode!r}")
        if self.retry_s <= 0:
            raise ConfigError(f"zenoh.retry_s: expected > 0, got {self.retry_s}")
        for chunk in self.prefix.split("/"):
            try:
                check_chunk(chunk, "zenoh.prefix chunk")
            except ValueError as err:
                raise ConfigError(str(err)) from err


def open_config(cfg: ZenohConfig) -> Any:
    """Build the ``zenoh.Config`` of a session: the file (if any), then the overrides.

    Raises:
        ConfigError: If the file cannot be read or parsed, naming it.
    """
    import zenoh

    if cfg.config_file:
        try:
            conf = zenoh.Config.from_file(cfg.config_file)
        except zenoh.ZError as err:
            raise ConfigError(
                f"zenoh.config_file {cfg.config_file}: {err}; expected a readable Zenoh "
                "JSON5 file (deploy/zenoh/)"
            ) from err
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    return conf


def open_session(
    cfg: ZenohConfig, *, stop: threading.Event | None = None, timeout_s: float | None = None
) -> Any:
    """Open a session, retrying every ``cfg.retry_s`` while no router answers.

    A client cannot open without a router, and a router may start after its clients (a
    machine booting, a router restarted).

    Args:
        cfg: The session's settings.
        stop: Give up when it is set (a daemon stopping).
        timeout_s: Give up after this long; ``None`` retries until ``stop``.

    Raises:
        ConfigError: If the config file is unusable, or on giving up, naming the endpoints.
    """
    import zenoh

    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(open_config(cfg))
        except zenoh.ZError as err:
            gave_up = (stop is not None and stop.is_set()) or (
                deadline is not None and time.monotonic() > deadline
            )
            if gave_up:
                raise ConfigError(
                    f"zenoh: no session with {list(cfg.connect)} ({err}); is the router up?"
                ) from err
            logger.warning("zenoh: %s; retrying in %.1f s", err, cfg.retry_s)
            if stop is not None:
                stop.wait(cfg.retry_s)
            else:
                time.sleep(cfg.retry_s)
