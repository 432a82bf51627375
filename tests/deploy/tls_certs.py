"""Test certificates for mutual TLS: a CA, a router certificate and client certificates.

Made with the ``cryptography`` package (a project dependency). Every certificate is signed
by one CA; the router's carries ``localhost`` and ``127.0.0.1`` as subject alternative
names, so a client that verifies the router's name on connect accepts it on loopback.
"""

import datetime
import ipaddress
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID


def _name(common_name):
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _general_name(name):
    """A subject alternative name: an IP address if ``name`` parses as one, else DNS."""
    try:
        return x509.IPAddress(ipaddress.ip_address(name))
    except ValueError:
        return x509.DNSName(name)


def _write_key(key, path):
    path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    path.chmod(0o600)


def _write_cert(cert, path):
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


class TestCA:
    """A throwaway certificate authority writing PEM files into one folder."""

    __test__ = False  # not a pytest class

    def __init__(self, folder, common_name="cvarl test CA"):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        self.cert = (
            x509.CertificateBuilder()
            .subject_name(_name(common_name))
            .issuer_name(_name(common_name))
            .public_key(self.key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    key_cert_sign=True,
                    crl_sign=True,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(
                x509.SubjectKeyIdentifier.from_public_key(self.key.public_key()), critical=False
            )
            .sign(self.key, hashes.SHA256())
        )
        self.ca_path = self.folder / "ca.pem"
        _write_cert(self.cert, self.ca_path)

    def issue(self, common_name, *, server=False, names=None, expired=False, file_stem=None):
        """Write ``<cn>-cert.pem`` and ``<cn>-key.pem``; return their paths (cert, key).

        Args:
            common_name: The subject's CN (the router ACL's ``cert_common_names``).
            server: Add server auth and the loopback names; else client auth only.
            names: Replace the loopback names of a server certificate (DNS names and IP
                addresses as text), e.g. ``["router.example"]`` for a wrong-hostname one.
            expired: Make a certificate whose validity ended an hour ago.
            file_stem: The files' stem instead of ``<cn>`` (two certificates of one CN).
        """
        key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        if expired:
            now -= datetime.timedelta(days=1, hours=1)
        usage = [ExtendedKeyUsageOID.SERVER_AUTH] if server else []
        usage.append(ExtendedKeyUsageOID.CLIENT_AUTH)
        builder = (
            x509.CertificateBuilder()
            .subject_name(_name(common_name))
            .issuer_name(self.cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(self.key.public_key()),
                critical=False,
            )
        )
        if names is None:
            names = [common_name, "localhost", "127.0.0.1"] if server else [common_name]
        builder = builder.add_extension(
            x509.SubjectAlternativeName([_general_name(n) for n in names]), critical=False
        )
        cert = builder.sign(self.key, hashes.SHA256())
        stem = file_stem or common_name
        cert_path = self.folder / f"{stem}-cert.pem"
        key_path = self.folder / f"{stem}-key.pem"
        _write_cert(cert, cert_path)
        _write_key(key, key_path)
        return cert_path, key_path
