"""The model registry: signed bundles stored by content, and their rows in the store.

A refit's unsigned bundle is signed here with the trainer's Ed25519 key (the key never
leaves the daemon's process: worker processes and Ray tasks get none) and written to
``bundles_dir/<sha256>.bundle``, named by the bundle's content digest (the sha256 its
signature pins), so a file is never overwritten by another model's and a damaged file is
caught when read back (:meth:`Registry.bundle_bytes`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Any

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from cvarl.offboard.trainer.keyfiles import key_id
from cvarl.offboard.trainer.store import ModelRow, Store
from cvarl.shared.atomic import write_atomic
from cvarl.shared.bundle import decode_bundle, encode_bundle, sign_bundle, verify_bundle
from cvarl.shared.errors import BundleError, ConfigError

__all__ = ["Registry", "UnknownVersionError"]

logger = logging.getLogger(__name__)


class UnknownVersionError(ConfigError):
    """A model version the registry does not hold."""


class Registry:
    """Signed bundles on disk, registered in the store.

    Args:
        directory: Folder of the bundle files (created if missing).
        store: The open store.
        private_key: The trainer's signing key; ``None`` for a read-only registry (the
            ``cvarl model`` commands push what is registered, they never sign).
    """

    def __init__(
        self, directory: str | Path, store: Store, private_key: Ed25519PrivateKey | None
    ) -> None:
        self.directory = Path(directory)
        self.store = store
        self._key = private_key
        self.key_id = None if private_key is None else key_id(private_key.public_key())

    def __repr__(self) -> str:
        return f"Registry({str(self.directory)!r})"

    def register(
        self,
        *,
        bundle: bytes,
        parent: int | None,
        objects: dict[str, Any],
        training: dict[str, Any],
        evaluation: dict[str, Any],
    ) -> ModelRow:
        """Sign an unsigned bundle, store it by its digest and register its version.

        Raises:
            ConfigError: If the registry has no signing key.
        """
        if self._key is None:
            raise ConfigError(f"{self}: no signing key; only the trainer daemon registers")
        unsigned = dataclasses.replace(decode_bundle(bundle), key_id=self.key_id)
        signed = sign_bundle(unsigned, self._key)
        verify_bundle(signed, self._key.public_key())
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / f"{signed.sha256}.bundle"
        write_atomic(path, encode_bundle(signed))
        row = ModelRow(
            version=signed.version,
            robot=signed.robot,
            parent=parent,
            created_s=time.time(),
            task=signed.task,
            objects=objects,
            training=training,
            evaluation=evaluation,
            success=evaluation.get("success"),
            sha256=signed.sha256,
            path=str(path),
        )
        self.store.add_model(row)
        logger.info("%s: registered v%d for %s (%s)", self, row.version, row.robot, row.sha256[:12])
        return row

    def model(self, version: int) -> ModelRow:
        """Return a registered version's row.

        Raises:
            UnknownVersionError: If the version is not registered.
        """
        row = self.store.model(version)
        if row is None:
            known = [m.version for m in self.store.models()]
            raise UnknownVersionError(
                f"model v{version} is not registered; registered versions: {known or 'none'} "
                "(see 'cvarl model list')"
            )
        return row

    def bundle_bytes(self, version: int) -> bytes:
        """Return a registered version's signed bundle, checked against its digest.

        Raises:
            UnknownVersionError: If the version is not registered.
            BundleError: If the file is missing or does not match its registered sha256.
        """
        row = self.model(version)
        try:
            data = Path(row.path).read_bytes()
        except OSError as err:
            raise BundleError(
                f"model v{version}: bundle file {row.path} unreadable: {err}"
            ) from err
        bundle = decode_bundle(data)
        if bundle.sha256 != row.sha256 or bundle.version != version:
            raise BundleError(
                f"model v{version}: {row.path} holds v{bundle.version} {bundle.sha256[:12]}, "
                f"registered {row.sha256[:12]}; the file was replaced or damaged"
            )
        return data
