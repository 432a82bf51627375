"""The robot's identity on the wire: TLS files the router accepts, naming ``robot-<id>``.

The router's access control knows a robot by its TLS client certificate's common name
(deploy/zenoh/router-tls.json5): robot ``r1`` may publish under ``<p>/robot/r1/...`` only
with a certificate naming ``robot-r1``. A robot started with another robot's certificate
connects, streams, and every put is dropped in silence; one whose certificate has expired,
is not of the fleet's CA or does not match its key is refused by the router with nothing
but "Unable to connect" on the robot's side. So the agent checks its TLS files at start
(:func:`check_certificate`), refuses to run with one the router would refuse and says
which file and why, and logs what it checked; what lies between the robot and the router
is found by :mod:`cvarl.onboard.handshake`.
"""

from __future__ import annotations

import datetime
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import NameOID

from cvarl.shared.errors import ConfigError

__all__ = ["certificate_names", "check_certificate", "expected_name"]

T = TypeVar("T")
_TLS = "transport/link/tls"
#: Where a robot's zenoh config file names each TLS file (deploy/zenoh/robot-tls.json5).
_WHERE = "in its zenoh config file"


def expected_name(robot: str) -> str:
    """Return the name robot ``robot``'s certificate must carry (``robot-<id>``)."""
    return f"robot-{robot}"


def _load_pem(path: str, load: Callable[[bytes], T], what: str, expected: str, key: str) -> T:
    """Read and parse a PEM file the zenoh config names under ``key``; refuse it naming both."""
    try:
        return load(Path(path).read_bytes())
    except (OSError, ValueError) as err:
        raise ConfigError(
            f"TLS {what} {path}: {err}; expected {expected} (transport.link.tls.{key} {_WHERE})"
        ) from err


def _load_certificate(path: str) -> x509.Certificate:
    return _load_pem(
        path,
        x509.load_pem_x509_certificate,
        "certificate",
        "this robot's PEM certificate",
        "connect_certificate",
    )


def _names(cert: x509.Certificate) -> tuple[list[str], list[str]]:
    cns = [str(a.value) for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return cns, []
    return cns, [str(name) for name in san.get_values_for_type(x509.DNSName)]


def certificate_names(path: str) -> tuple[list[str], list[str]]:
    """Return a PEM certificate's subject common names and DNS subject alternative names.

    Raises:
        ConfigError: If the file cannot be read or is not a PEM certificate, naming it.
    """
    return _names(_load_certificate(path))


def _common_name(name: x509.Name) -> str:
    cns = name.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(cns[0].value) if cns else name.rfc4514_string()


def _load_cas(path: str) -> list[x509.Certificate]:
    return _load_pem(
        path,
        x509.load_pem_x509_certificates,
        "CA certificate",
        "the fleet's CA certificate in PEM",
        "root_ca_certificate",
    )


def _check_validity(cert: x509.Certificate, path: str, now: datetime.datetime) -> None:
    start, end = cert.not_valid_before_utc, cert.not_valid_after_utc
    span = f"valid {start:%Y-%m-%d %H:%M} to {end:%Y-%m-%d %H:%M} UTC"
    if now > end:
        raise ConfigError(
            f"TLS certificate {path} expired on {end:%Y-%m-%d %H:%M} UTC ({span}): the router "
            "would refuse it; issue this robot a new certificate from the fleet's CA"
        )
    if now < start:
        raise ConfigError(
            f"TLS certificate {path} is not valid before {start:%Y-%m-%d %H:%M} UTC ({span}) "
            f"and the robot's clock reads {now:%Y-%m-%d %H:%M} UTC: set the clock (timedatectl) "
            "or issue the certificate again"
        )


def _check_issuer(cert: x509.Certificate, path: str, cas: list[x509.Certificate], ca: str) -> str:
    """Return the CN of the CA in ``ca`` that signed ``cert``; refuse one none of them did."""
    for authority in cas:
        try:
            cert.verify_directly_issued_by(authority)
        except (ValueError, TypeError, InvalidSignature):
            continue
        return _common_name(authority.subject)
    held = ", ".join(repr(_common_name(a.subject)) for a in cas) or "no certificate"
    raise ConfigError(
        f"TLS certificate {path} is issued by {_common_name(cert.issuer)!r}, not by the CA in "
        f"{ca} ({held}): the router, which trusts the fleet's CA, would refuse it; install "
        "this robot's certificate from the fleet's CA, and that CA's ca.pem"
    )


def _check_key(cert: x509.Certificate, path: str, key_path: str) -> None:
    try:
        key = serialization.load_pem_private_key(Path(key_path).read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as err:  # TypeError: an encrypted key
        raise ConfigError(
            f"TLS private key {key_path}: {err}; expected the unencrypted PEM key made with "
            f"{path} (transport.link.tls.connect_private_key {_WHERE})"
        ) from err
    spki = (serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    if key.public_key().public_bytes(*spki) != cert.public_key().public_bytes(*spki):
        raise ConfigError(
            f"TLS private key {key_path} does not belong to certificate {path} (their public "
            "keys differ): the TLS handshake would fail; install the key made with that "
            "certificate"
        )


def _check_name(cert: x509.Certificate, path: str, robot: str) -> None:
    want = expected_name(robot)
    cns, sans = _names(cert)
    if want in cns or want in sans:
        return
    found = ", ".join([*(f"CN {n}" for n in cns), *(f"SAN {n}" for n in sans)]) or "no name"
    raise ConfigError(
        f"TLS certificate {path} names {found}, expected {want} for robot {robot!r}: the "
        f"router's access control would drop every message; install robot {robot}'s "
        f"certificate ({want}-cert.pem) or correct 'robot' in the config"
    )


def check_certificate(conf: Any, robot: str, *, now: datetime.datetime | None = None) -> str | None:
    """Refuse TLS files the router would refuse, or a certificate not naming this robot.

    In order: the CA file (``root_ca_certificate``) reads as PEM certificates; the client
    certificate (``connect_certificate``) reads, is valid now, is signed by a CA of that
    file, belongs to its private key (``connect_private_key``) and names ``robot-<id>`` (CN
    or DNS SAN). What the router refuses beyond this (a fleet CA other than the robot's
    file, a revoked certificate) shows when the session will not open, in a handshake of
    the robot's own (:mod:`cvarl.onboard.handshake`).

    Args:
        conf: The robot's ``zenoh.Config`` (``cvarl.shared.zenoh_config.open_config``).
        robot: The robot's id.
        now: The time to check validity at (UTC); the system clock's by default.

    Returns:
        One line saying what was checked, for the log; ``None`` when the session uses
        no client certificate (nothing is checked then but the CA file, if named).

    Raises:
        ConfigError: Naming the file, what is wrong with it and what to do.
    """
    ca = json.loads(conf.get_json(f"{_TLS}/root_ca_certificate"))
    cas = _load_cas(ca) if ca else []
    path = json.loads(conf.get_json(f"{_TLS}/connect_certificate"))
    if not path:
        return None
    cert = _load_certificate(path)
    _check_validity(cert, path, now or datetime.datetime.now(datetime.UTC))
    issuer = (
        f"issued by {_check_issuer(cert, path, cas, ca)!r} of {ca}"
        if ca
        else "issuer not checked (no root_ca_certificate)"
    )
    key_path = json.loads(conf.get_json(f"{_TLS}/connect_private_key"))
    if key_path:
        _check_key(cert, path, key_path)
    _check_name(cert, path, robot)
    return (
        f"TLS certificate {path}: names {expected_name(robot)}, {issuer}, valid until "
        f"{cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC"
        + (f", matches its key {key_path}" if key_path else "")
    )
