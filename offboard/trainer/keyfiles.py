"""The trainer's Ed25519 signing key pair on disk: ``cvarl keys init DIR``.

``DIR/trainer.key`` is the private key (PKCS#8 PEM, created 0600, never logged) and
``DIR/trainer.pub`` the public key a robot's ``models.trainer_public_key`` names.

Example:
    cvarl keys init /etc/cvarl/keys
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from cvarl.shared.bundle import (
    generate_keypair,
    load_private_key,
    save_private_key,
    save_public_key,
)
from cvarl.shared.errors import ConfigError

__all__ = ["PRIVATE_NAME", "PUBLIC_NAME", "init_keys", "key_id", "load_signing_key"]

PRIVATE_NAME = "trainer.key"
PUBLIC_NAME = "trainer.pub"


def key_id(public_key: Ed25519PublicKey) -> str:
    """Return a short id of a public key: the first 16 hex digits of its raw bytes' sha256."""
    raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def init_keys(directory: str | Path, *, force: bool = False) -> tuple[Path, Path]:
    """Make a new key pair in ``directory`` (created 0700 if missing).

    Args:
        directory: Where ``trainer.key`` and ``trainer.pub`` go.
        force: Replace an existing pair (every robot must then get the new public key).

    Returns:
        The private and public key paths.

    Raises:
        ConfigError: If a pair exists and ``force`` is not set, or the folder cannot be
            made there (a file in its path, no permission).
    """
    folder = Path(directory)
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(
            f"keys init {folder}: cannot make the folder ({err.strerror}: {err.filename}); "
            "pass a folder you can write (made 0700 if missing)"
        ) from err
    private_path, public_path = folder / PRIVATE_NAME, folder / PUBLIC_NAME
    if not force and (private_path.exists() or public_path.exists()):
        raise ConfigError(
            f"keys init: {private_path} or {public_path} exists; robots trust that key. "
            "Use --force to replace it (then give every robot the new trainer.pub)"
        )
    private, public = generate_keypair()
    private_path.unlink(missing_ok=True)
    old_umask = os.umask(0o077)
    try:
        save_private_key(private_path, private)
    finally:
        os.umask(old_umask)
    save_public_key(public_path, public)
    return private_path, public_path


def load_signing_key(path: str | Path) -> Ed25519PrivateKey:
    """Load the trainer's private key, refusing a file others can read.

    Raises:
        ConfigError: If the file is missing, readable by group or others, or not Ed25519.
    """
    target = Path(path)
    if not target.exists():
        raise ConfigError(
            f"signing key {target}: no such file; make one with 'cvarl keys init DIR'"
        )
    mode = target.stat().st_mode & 0o777
    if mode & 0o077:
        raise ConfigError(
            f"signing key {target}: mode {mode:o} lets others read it; run chmod 600 {target}"
        )
    try:
        return load_private_key(target)
    except ValueError as err:
        raise ConfigError(f"signing key {target}: {err}") from err
