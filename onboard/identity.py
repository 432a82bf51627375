"""The robot's identity on the wire: its client certificate must name ``robot-<id>``.

The router's access control knows a robot by its TLS client certificate's common name
(deploy/zenoh/router-tls.json5): robot ``r1`` may publish under ``<p>/robot/r1/...`` only
with a certificate naming ``robot-r1``. A robot started with another robot's certificate
connects, streams, and every put is dropped in silence, so the agent checks the name at
start (:func:`check_certificate`) and refuses to run with the wrong one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.x509.oid import NameOID

from cvarl.shared.errors import ConfigError

__all__ = ["certificate_names", "check_certificate", "expected_name"]


def expected_name(robot: str) -> str:
    """Return the name robot ``robot``'s certificate must carry (``robot-<id>``)."""
    return f"robot-{robot}"


def certificate_names(path: str) -> tuple[list[str], list[str]]:
    """Return a PEM certificate's subject common names and DNS subject alternative names.

    Raises:
        ConfigError: If the file cannot be read or is not a PEM certificate, naming it.
    """
    try:
        cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    except (OSError, ValueError) as err:
        raise ConfigError(
            f"TLS certificate {path}: {err}; expected this robot's PEM certificate "
            "(transport.link.tls.connect_certificate in its zenoh config file)"
        ) from err
    cns = [str(a.value) for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return cns, []
    return cns, [str(name) for name in san.get_values_for_type(x509.DNSName)]


def check_certificate(conf: Any, robot: str) -> None:
    """Refuse a client certificate that does not name this robot.

    Does nothing when the session presents no client certificate (no
    ``transport/link/tls/connect_certificate``).

    Args:
        conf: The robot's ``zenoh.Config`` (``cvarl.shared.zenoh_config.open_config``).
        robot: The robot's id.

    Raises:
        ConfigError: If the certificate's CN and DNS SANs all differ from ``robot-<id>``,
            naming the file, the names found and the name expected.
    """
    path = json.loads(conf.get_json("transport/link/tls/connect_certificate"))
    if not path:
        return
    want = expected_name(robot)
    cns, sans = certificate_names(path)
    if want in cns or want in sans:
        return
    found = ", ".join([*(f"CN {n}" for n in cns), *(f"SAN {n}" for n in sans)]) or "no name"
    raise ConfigError(
        f"TLS certificate {path} names {found}, expected {want} for robot {robot!r}: the "
        f"router's access control would drop every message; install robot {robot}'s "
        f"certificate ({want}-cert.pem) or correct 'robot' in the config"
    )
