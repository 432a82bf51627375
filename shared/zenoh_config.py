"""A Zenoh session's settings, shared by the robot's agent, the trainer and the commands.

:class:`ZenohConfig` is the ``[zenoh]`` table of a robot's or the trainer's TOML file;
:func:`open_config` turns it into a ``zenoh.Config``: the JSON5 file it names (TLS, ACL
credentials), overridden by the table's mode, endpoints and scouting. Zenoh is imported
only when a session is opened, so the contracts in ``shared`` load without it.

Secrets a Zenoh config holds or names are checked before a session opens
(:func:`check_secrets`): a file holding a password (``transport/auth/usrpwd/password``)
must be readable by its owner only, and the shipped placeholder password is refused; a
TLS private key or a user/password dictionary it names must not be readable by others
(owner and group only: deploy/ installs TLS keys 0640, group cvarl).

Example:
    [zenoh]
    config_file = "/etc/cvarl/zenoh-robot.json5"
    mode = "client"
    connect = ["tls/10.0.0.2:7447"]
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cvarl.shared.errors import ConfigError
from cvarl.shared.keys import DEFAULT_PREFIX, check_chunk

__all__ = [
    "LINK_PROTOCOLS",
    "PLACEHOLDER_PASSWORD",
    "ZenohConfig",
    "check_endpoint",
    "check_secrets",
    "connect_error",
    "open_config",
    "open_now",
    "open_session",
    "zenoh_reason",
]

logger = logging.getLogger(__name__)

#: The password of the shipped deploy/zenoh/*-usrpwd.json5 files, to be replaced.
PLACEHOLDER_PASSWORD = "CHANGE-ME"
#: Zenoh's link protocols, the part of an endpoint before its first slash.
LINK_PROTOCOLS = (
    "tcp",
    "tls",
    "udp",
    "quic",
    "ws",
    "unixsock-stream",
    "unixpipe",
    "serial",
    "vsock",
)
#: Config keys naming files that hold a secret.
_SECRET_FILES = (
    "transport/link/tls/connect_private_key",
    "transport/link/tls/listen_private_key",
    "transport/auth/usrpwd/dictionary_file",
)


@dataclass(frozen=True, kw_only=True)
class ZenohConfig:
    """The Zenoh session.

    Attributes:
        config_file: A Zenoh JSON5 config file; the keys below override it.
        mode: ``client``, the only mode accepted: through the router, whose TLS and access
            control then apply. A Zenoh peer listens on every interface by default and
            links directly to the peers the router tells it of, around both (measured:
            tests/security/test_security_zenoh.py); the key stays so a config says so.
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
        if self.mode != "client":
            raise ConfigError(
                f"zenoh.mode: expected 'client', got {self.mode!r}: robots and the trainer are "
                "clients of the router; a peer listens for and makes direct links that go "
                "around the router's TLS and access control (docs/WIRE.md, Sessions)"
            )
        if self.retry_s <= 0:
            raise ConfigError(f"zenoh.retry_s: expected > 0, got {self.retry_s}")
        for endpoint in self.connect:
            check_endpoint(endpoint, "zenoh.connect")
        for endpoint in self.listen:
            check_endpoint(endpoint, "zenoh.listen")
        for chunk in self.prefix.split("/"):
            try:
                check_chunk(chunk, "zenoh.prefix chunk")
            except ValueError as err:
                raise ConfigError(str(err)) from err


def check_endpoint(endpoint: object, what: str) -> str:
    """Return a Zenoh endpoint, ``PROTOCOL/ADDRESS``, or refuse it before Zenoh sees it.

    Zenoh refuses an endpoint without its protocol only when the session opens, with a
    JSON5 parser's error; this says what the form is.

    Args:
        endpoint: The endpoint, e.g. ``tcp/127.0.0.1:7447``.
        what: Where it came from, for the message (``zenoh.connect``, ``--connect``).

    Raises:
        ConfigError: If it is not a string ``PROTOCOL/ADDRESS`` with ``PROTOCOL`` one of
            :data:`LINK_PROTOCOLS`; for ``HOST:PORT`` the message gives ``tcp/HOST:PORT``.
    """
    text = endpoint if isinstance(endpoint, str) else ""
    protocol, slash, address = text.partition("/")
    if slash and address and protocol in LINK_PROTOCOLS:
        return text
    if text and not slash:
        reason = (
            f"no protocol; expected PROTOCOL/ADDRESS, e.g. tcp/{text} (tls/{text} for a TLS router)"
        )
    else:
        reason = (
            f"expected PROTOCOL/ADDRESS with PROTOCOL one of {', '.join(LINK_PROTOCOLS)}, "
            "e.g. tcp/127.0.0.1:7447"
        )
    raise ConfigError(f"{what} {endpoint!r}: {reason}")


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
                f"zenoh.config_file {cfg.config_file}: {zenoh_reason(err)}; expected a "
                "readable Zenoh JSON5 file (deploy/zenoh/)"
            ) from err
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    check_secrets(conf, cfg.config_file)
    return conf


def _mode(path: Path, what: str) -> int:
    try:
        return path.stat().st_mode & 0o777
    except OSError as err:
        raise ConfigError(f"{what} {path}: {err.strerror}; expected a readable file") from err


def check_secrets(conf: Any, source: str = "") -> None:
    """Refuse a Zenoh config whose secrets others could read.

    Args:
        conf: A ``zenoh.Config``.
        source: The JSON5 file it was read from ("" when built in code).

    Raises:
        ConfigError: If it holds a password and ``source`` is readable by group or others,
            holds the shipped placeholder password, or names a TLS private key or a
            user/password dictionary readable by others; the message names the file and
            the fix, never the secret.
    """
    password = json.loads(conf.get_json("transport/auth/usrpwd/password"))
    if password is not None:
        what = f"zenoh config {source or '(built in code)'}"
        if password == PLACEHOLDER_PASSWORD:
            raise ConfigError(
                f"{what}: transport/auth/usrpwd/password is the shipped placeholder "
                f"{PLACEHOLDER_PASSWORD!r}; set this client's password from the router's "
                "dictionary file"
            )
        if source:
            mode = _mode(Path(source), "zenoh.config_file")
            if mode & 0o077:
                raise ConfigError(
                    f"{what}: holds a password (transport/auth/usrpwd) and its mode {mode:o} "
                    f"lets others read it; run chmod 600 {source}"
                )
    for key in _SECRET_FILES:
        name = json.loads(conf.get_json(key))
        if not name:
            continue
        mode = _mode(Path(name), key)
        if mode & 0o007:
            raise ConfigError(
                f"{key} {name}: mode {mode:o} lets every user read this secret; run "
                f"chmod o-rwx {name} (owner and group cvarl only)"
            )


#: The Rust source location Zenoh appends to its errors: nothing a person can act on.
_RUST_LOCATION = re.compile(r"\s*at \S+\.rs:\d+\.?")


def zenoh_reason(err: Exception) -> str:
    """Return Zenoh's error without the Rust source locations it carries, or its type."""
    return _RUST_LOCATION.sub("", str(err)).strip().rstrip("!.") or type(err).__name__


def connect_error(cfg: ZenohConfig, err: Exception, found: str | None = None) -> str:
    """Return one line saying which endpoints a session could not reach, and the likely causes.

    Args:
        cfg: The session's settings.
        err: Zenoh's error.
        found: What a check of the caller's own found (a TLS handshake's outcome), said
            instead of the likely causes.
    """
    reason = zenoh_reason(err)
    endpoints = ", ".join(cfg.connect) or f"the endpoints of {cfg.config_file or 'the config'}"
    if found:
        return f"zenoh: cannot connect to {endpoints} ({reason}): {found}"
    causes = ["the router is not running or not reachable there"]
    if any(e.startswith("tcp/") for e in cfg.connect):
        causes.append("a TLS router listens there (connect with tls/ and a client certificate)")
    if any(e.startswith("tls/") for e in cfg.connect):
        causes.append(
            "the router's certificate does not name that address, or the CA, the client "
            f"certificate or its key in {cfg.config_file or 'the config file'} is missing or "
            "not the fleet's"
        )
    return f"zenoh: cannot connect to {endpoints} ({reason}); likely: " + "; or ".join(causes)


def open_now(cfg: ZenohConfig) -> Any:
    """Open a session once (a command: no retry).

    Raises:
        ConfigError: If the config file is unusable or no router answers, in one line
            naming the endpoints and the likely causes (:func:`connect_error`).
    """
    import zenoh

    try:
        return zenoh.open(open_config(cfg))
    except zenoh.ZError as err:
        raise ConfigError(connect_error(cfg, err)) from None


def open_session(
    cfg: ZenohConfig,
    *,
    stop: threading.Event | None = None,
    timeout_s: float | None = None,
    explain: Callable[[], str | None] | None = None,
    explain_every_s: float = 30.0,
) -> Any:
    """Open a session, retrying every ``cfg.retry_s`` while no router answers.

    A client cannot open without a router, and a router may start after its clients (a
    machine booting, a router restarted). The first failure is logged with its likely
    causes, or with what ``explain`` found; a retry is logged only when that changes.

    Args:
        cfg: The session's settings.
        stop: Give up when it is set (a daemon stopping).
        timeout_s: Give up after this long; ``None`` retries until ``stop``.
        explain: Says why the session failed, from a check of the caller's own (the
            robot's TLS handshake with the router), or ``None`` when it cannot tell.
        explain_every_s: Call ``explain`` at most this often.

    Raises:
        ConfigError: If the config file is unusable, or on giving up, naming the endpoints.
    """
    import zenoh

    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    said: str | None = None  # the failure line last logged
    found: str | None = None
    explained_s = -math.inf
    while True:
        try:
            return zenoh.open(open_config(cfg))
        except zenoh.ZError as err:
            gave_up = (stop is not None and stop.is_set()) or (
                deadline is not None and time.monotonic() > deadline
            )
            if gave_up:
                raise ConfigError(connect_error(cfg, err, found)) from None
            if explain is not None and time.monotonic() - explained_s >= explain_every_s:
                found, explained_s = explain(), time.monotonic()
            line = connect_error(cfg, err, found)
            if line != said:
                logger.warning("%s; retrying every %.1f s", line, cfg.retry_s)
                said = line
            if stop is not None:
                stop.wait(cfg.retry_s)
            else:
                time.sleep(cfg.retry_s)
