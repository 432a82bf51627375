"""Why a robot's TLS session does not open: a TLS handshake of its own with the router.

Zenoh says only "Unable to connect to any of [tls/...]" whatever went wrong. The agent's
start checks (:mod:`cvarl.onboard.identity`) catch what its own files show; what is left
lies between the robot and the router, and one handshake with the robot's CA file,
certificate and key (Python's ``ssl``, the same TLS a Zenoh link speaks) tells the cases
apart (:func:`explain_refusal`):

- nothing accepts TCP at the address (the router is down, or elsewhere), or nothing
  answers (no route, a firewall);
- the robot does not accept the router's certificate (not of the robot's CA, expired, or
  not naming the address the robot connects to);
- the router refuses the robot's certificate: its TLS alert says why (another CA,
  expired, none sent);
- the handshake succeeds: the router accepts this robot's TLS, and the session failed
  past it (its Zenoh settings: mode, authentication, versions).

The robot's stream runs it when its session will not open, at most every
:data:`EXPLAIN_EVERY_S` (each handshake is one more line in the router's log), and logs
what it finds when that changes (:func:`cvarl.shared.zenoh_config.open_session`).
"""

from __future__ import annotations

import contextlib
import json
import socket
import ssl
from typing import Any

__all__ = ["EXPLAIN_EVERY_S", "explain_refusal"]

#: How often a robot whose session will not open shakes hands with the router to see why.
EXPLAIN_EVERY_S = 30.0
#: How long the TCP connection, the handshake and the wait for the router's alert take.
_TIMEOUT_S = 2.0
_TLS = "transport/link/tls"


def _setting(conf: Any, key: str) -> Any:
    return json.loads(conf.get_json(key))


def _context(conf: Any) -> ssl.SSLContext:
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.check_hostname = _setting(conf, f"{_TLS}/verify_name_on_connect") is not False
    ca = _setting(conf, f"{_TLS}/root_ca_certificate")
    if ca:
        context.load_verify_locations(cafile=ca)
    else:
        context.load_default_certs()
    cert = _setting(conf, f"{_TLS}/connect_certificate")
    if cert:
        context.load_cert_chain(cert, _setting(conf, f"{_TLS}/connect_private_key"))
    return context


def _shake(context: ssl.SSLContext, host: str, port: int, ca: str) -> str:
    """Return what one handshake with ``host:port`` shows, as a sentence."""
    where = f"{host}:{port}"
    try:
        raw = socket.create_connection((host, port), timeout=_TIMEOUT_S)
    except ConnectionRefusedError:
        return f"nothing accepts TCP at {where}: the router is not running, or not there"
    except OSError as err:
        return f"{where} does not answer ({err}): no route to it, or a firewall drops it"
    with raw:
        try:
            with context.wrap_socket(raw, server_hostname=host) as tls:
                tls.settimeout(_TIMEOUT_S)
                # TLS 1.3: a refusal of the client's certificate comes after the handshake;
                # a router that took it waits for this robot's Zenoh (the timeout).
                with contextlib.suppress(TimeoutError):
                    if not tls.recv(1):
                        return (
                            f"the router at {where} closed the connection after the TLS "
                            "handshake; see the router's log"
                        )
        except ssl.SSLCertVerificationError as err:
            return (
                f"this robot refuses the router's certificate at {where} "
                f"({err.verify_message}): the router's certificate must be of the CA in "
                f"{ca or 'the system'}, current, and name {host}"
            )
        except ssl.SSLError as err:
            if "alert" in str(err).lower():
                return (
                    f"the router at {where} refused this robot's certificate in the TLS "
                    f"handshake ({err.reason or err}): it trusts another CA, or the "
                    "certificate is expired or revoked; see the router's log"
                )
            return f"the TLS handshake with {where} failed ({err.reason or err})"
        except OSError as err:  # the router closed the connection
            return f"the router at {where} ended the TLS handshake ({err})"
    return (
        f"a TLS handshake with {where} succeeds (the router accepts this robot's "
        "certificate): the session failed past it, in the router's Zenoh settings "
        "(authentication, access control, its version); see the router's log"
    )


def explain_refusal(conf: Any) -> str | None:
    """Shake hands with each ``tls/`` endpoint the config connects to; say what happened.

    Args:
        conf: The robot's ``zenoh.Config`` (``cvarl.shared.zenoh_config.open_config``).

    Returns:
        One sentence per ``tls/`` endpoint, joined by ``"; "``; ``None`` when it connects
        to none (a plain ``tcp/`` router checks no certificate).
    """
    endpoints = _setting(conf, "connect/endpoints")
    targets = [e for e in endpoints if e.startswith("tls/")] if isinstance(endpoints, list) else []
    if not targets:
        return None
    try:
        context = _context(conf)
    except (OSError, ssl.SSLError) as err:  # the start checks read these files already
        return f"the robot's TLS files do not load ({err})"
    ca = _setting(conf, f"{_TLS}/root_ca_certificate")
    found = []
    for endpoint in targets:
        host, _, port = endpoint.removeprefix("tls/").split("#")[0].rpartition(":")
        found.append(_shake(context, host.strip("[]"), int(port), ca))
    return "; ".join(found)
