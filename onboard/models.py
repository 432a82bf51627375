"""Model install, rollback and the active model, on the robot's disk.

Folder layout (``models.dir``)::

    v000003.bundle     one verified bundle per installed version (the last ``keep``)
    active.json        {"active": 3, "highest": 4}: the active version and the highest
                       version ever installed here

Installing (:meth:`ModelStore.install`) decodes the bundle, checks schema, shapes, finite
values, sha256, the Ed25519 signature against the trainer's key and the robot id
(:func:`cvarl.shared.bundle.verify_bundle`), rejects a version not above the highest ever
installed (a replayed old bundle: the TUF rollback attack), then writes it atomically:
temp file, fsync, rename, fsync of the folder; and the same for ``active.json``. A rejected
bundle changes nothing. Rollback (:meth:`ModelStore.rollback`) switches to the previous
installed version or a named one; it does not lower ``highest``, so the version rolled away
from cannot be pushed again (push it under a new version).

On open, the active bundle is read back and verified again; a missing or damaged active
bundle falls back to the newest installed one that verifies, with a warning.

:class:`ModelManager` wraps a store for the agent: it answers :class:`ModelQuery` messages
(on the stream's worker thread, never the control loop's) and holds ``policy``, the policy
of the active model's kind (:func:`~cvarl.shared.policies.make_policy`), which the loop
reads once a frame; replacing it is one reference assignment, so a swap never stalls a frame.
"""

from __future__ import annotations

import json
import logging
import re
import threading
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.atomic import fsync_dir, write_atomic
from cvarl.shared.bundle import ModelBundle, decode_bundle, encode_bundle, verify_bundle
from cvarl.shared.errors import BundleError, SchemaError
from cvarl.shared.messages import ModelQuery, ModelReply, decode, show
from cvarl.shared.policies import TilePolicy, make_policy
from cvarl.shared.policy import Policy

__all__ = ["ModelManager", "ModelStore", "bundle_file", "write_atomic"]

logger = logging.getLogger(__name__)

_NAME = re.compile(r"^v(\d{6,})\.bundle$")
_STATE = "active.json"
#: Longest reason a reply carries (a refusal quotes what it refused).
_REASON_MAX = 1000


def bundle_file(directory: str | Path, version: int) -> Path:
    """Return where a robot's model folder keeps an installed version (``v000003.bundle``)."""
    return Path(directory) / f"v{version:06d}.bundle"


class ModelStore:
    """The installed bundles of one robot and which one is active.

    Args:
        directory: The model folder (created if missing).
        robot: This robot's id; bundles for another robot are rejected.
        public_key: The trainer's Ed25519 public key.
        keep: Installed versions to keep (the active one is always kept).
        observed: Object name -> kind of what this robot extracts; a bundle whose layout
            needs another object is rejected. ``None`` skips the check.
    """

    def __init__(
        self,
        directory: str | Path,
        *,
        robot: str,
        public_key: Ed25519PublicKey,
        keep: int = 5,
        observed: Mapping[str, str] | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.robot = robot
        self.public_key = public_key
        self.keep = keep
        self.observed = None if observed is None else dict(observed)
        self.active: ModelBundle | None = None
        self.highest = 0
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"ModelStore({str(self.directory)!r}, robot={self.robot!r})"

    def _path(self, version: int) -> Path:
        return bundle_file(self.directory, version)

    def versions(self) -> tuple[int, ...]:
        """Return the installed versions, ascending."""
        found = []
        for path in self.directory.iterdir():
            match = _NAME.match(path.name)
            if match:
                found.append(int(match.group(1)))
        return tuple(sorted(found))

    def _verify(self, bundle: ModelBundle) -> None:
        verify_bundle(bundle, self.public_key, robot=self.robot)
        if bundle.actions != ACTION_TABLE:
            raise BundleError(
                f"bundle v{bundle.version}: wrong action table {show(bundle.actions)}: this "
                f"robot drives {ACTION_TABLE} (cvarl.shared.actions)"
            )
        make_policy(bundle)  # raises BundleError naming why it does not run
        if self.observed is None:
            return
        for est in bundle.objects:
            if self.observed.get(est.object) != est.kind:
                raise BundleError(
                    f"bundle v{bundle.version}: needs object {est.object!r} ({est.kind}), "
                    f"which this robot does not extract (it sees {self.observed}); add it "
                    "to blobs.objects or retrain without it"
                )

    def _load(self, version: int) -> ModelBundle:
        bundle = decode_bundle(self._path(version).read_bytes())
        self._verify(bundle)
        if bundle.version != version:
            raise BundleError(f"{self._path(version).name}: holds version {bundle.version}")
        return bundle

    def open(self) -> ModelStore:
        """Create the folder and load the active model (falling back if it is damaged)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        for stale in self.directory.glob(".*.tmp"):
            stale.unlink()
        state_path = self.directory / _STATE
        active_version = 0
        if state_path.exists():
            try:
                state = json.loads(state_path.read_text(encoding="utf-8"))
                active_version = int(state.get("active") or 0)
                self.highest = int(state.get("highest") or 0)
            except (ValueError, TypeError, AttributeError) as err:
                logger.warning("%s: %s is unreadable (%s); ignoring it", self, _STATE, err)
        versions = self.versions()
        self.highest = max([self.highest, *versions])
        candidates = [active_version] if active_version in versions else []
        if active_version and not candidates:
            logger.warning("%s: active version %d is missing", self, active_version)
        candidates += [v for v in reversed(versions) if v != active_version]
        for version in candidates:
            try:
                self.active = self._load(version)
            except (BundleError, OSError) as err:
                logger.warning("%s: v%d does not load: %s", self, version, err)
                continue
            if version != active_version:
                logger.warning("%s: falling back to v%d", self, version)
                self._write_state()
            break
        if self.active is not None:
            logger.info("%s: active model v%d", self, self.active.version)
        return self

    def _write_state(self) -> None:
        state = {"active": self.active.version if self.active else 0, "highest": self.highest}
        write_atomic(self.directory / _STATE, json.dumps(state).encode())

    def install(self, data: bytes) -> ModelBundle:
        """Verify and install encoded bundle bytes, and make the bundle active.

        Raises:
            BundleError: With the reason; nothing on disk or in memory changes.
        """
        bundle = decode_bundle(data)
        self._verify(bundle)
        with self._lock:
            if bundle.version <= self.highest:
                raise BundleError(
                    f"bundle v{bundle.version}: older version: this robot has had "
                    f"v{self.highest}; push a bundle with a version above {self.highest}"
                )
            write_atomic(self._path(bundle.version), encode_bundle(bundle))
            previous = self.active, self.highest
            self.active, self.highest = bundle, bundle.version
            try:
                self._write_state()
            except OSError:
                self.active, self.highest = previous
                self._path(bundle.version).unlink(missing_ok=True)
                raise
            self._prune()
        logger.info("%s: installed and activated v%d", self, bundle.version)
        return bundle

    def rollback(self, version: int | None = None) -> ModelBundle:
        """Activate an installed version: ``version``, or the one below the active one.

        Raises:
            BundleError: If there is no such version, or it no longer verifies.
        """
        with self._lock:
            versions = self.versions()
            current = self.active.version if self.active else None
            if version is None:
                lower = [v for v in versions if current is None or v < current]
                if not lower:
                    raise BundleError(
                        "rollback: no model is installed"
                        if current is None
                        else f"rollback: no version below the active v{current}; "
                        f"installed {versions}"
                    )
                version = lower[-1]
            elif version not in versions:
                raise BundleError(f"rollback: v{version} is not installed; installed {versions}")
            bundle = self._load(version)
            self.active = bundle
            self._write_state()
        logger.info("%s: rolled back to v%d", self, version)
        return bundle

    def _prune(self) -> None:
        versions = self.versions()
        active = self.active.version if self.active else None
        for version in versions[: max(len(versions) - self.keep, 0)]:
            if version != active:
                self._path(version).unlink(missing_ok=True)
        fsync_dir(self.directory)


class ModelManager:
    """The agent's view of its models: answers queries and holds the active policy.

    Args:
        store: An opened model store.
        rng: Random generator for the policies' tie-breaking.
    """

    def __init__(self, store: ModelStore, rng: np.random.Generator | None = None) -> None:
        self.store = store
        self._rng = rng if rng is not None else np.random.default_rng()
        self.rejected = 0
        #: The active model's policy, ``None`` without a model; replaced on a swap.
        self.policy: Policy | TilePolicy | None = self._policy(store.active)

    def _policy(self, bundle: ModelBundle | None) -> Policy | TilePolicy | None:
        return None if bundle is None else make_policy(bundle, rng=self._rng)

    @property
    def active_version(self) -> int:
        """The active model version, 0 when none."""
        policy = self.policy
        return 0 if policy is None else policy.version

    def _reply(self, op: str, ok: bool, reason: str) -> ModelReply:
        active = self.store.active
        return ModelReply(
            robot=self.store.robot,
            op=op,
            ok=ok,
            reason=reason if len(reason) <= _REASON_MAX else reason[: _REASON_MAX - 3] + "...",
            active_version=None if active is None else active.version,
            versions=self.store.versions(),
        )

    def handle_payload(self, payload: bytes) -> ModelReply:
        """Decode a :class:`ModelQuery` payload and answer it (see :meth:`handle`)."""
        try:
            query = decode(payload, ModelQuery)
        except SchemaError as err:
            self.rejected += 1
            logger.warning("%s: rejected model query: %s", self.store, err)
            return self._reply("status", False, f"bad query: {err}")
        return self.handle(query)

    def handle(self, query: ModelQuery) -> ModelReply:
        """Run a status, push or rollback query; a failure leaves the active model alone."""
        if query.op == "status":
            active = self.store.active
            return self._reply("status", True, "active" if active else "no model")
        try:
            if query.op == "push":
                assert query.bundle is not None  # ModelQuery checks it
                bundle = self.store.install(query.bundle)
                reason = f"installed v{bundle.version}"
            else:
                bundle = self.store.rollback(query.version)
                reason = f"rolled back to v{bundle.version}"
        except (BundleError, OSError) as err:  # OSError: the disk (full, read-only)
            self.rejected += 1
            logger.warning("%s: %s rejected: %s", self.store, query.op, err)
            return self._reply(query.op, False, f"rejected: {err}")
        if bundle.version != self.active_version:
            # A rollback to the version running keeps its policy: a bundle becomes active
            # only when the version changes, which its stream shows (docs/WIRE.md §4, §8).
            self.policy = self._policy(bundle)
        return self._reply(query.op, True, reason)
