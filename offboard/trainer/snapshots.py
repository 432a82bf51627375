"""The trainer's record of the robots' camera snapshots, for ``cvarl data export --format mcap``.

:class:`SnapshotRecorder` subscribes to ``<p>/robot/*/snapshot`` (docs/WIRE.md §12) and
keeps, per robot, the newest ``snapshots.keep_per_robot`` snapshots in a SQLite file of
their own (``snapshots.path``; by default ``snapshots.db`` in the store's folder: the
samples' store never waits on a JPEG). Snapshots are best effort on the wire (DROP, no
ack, no resend), so the record has gaps wherever the network dropped one; at the robots'
2 Hz the default 3,600 is the last half hour, about 50 MiB per robot at 320 x 240. A
Zenoh callback only queues the payload (bounded: a flood is dropped and counted); a
thread of the recorder decodes, refuses a snapshot whose robot is not its key's, stores
and trims, committing once per second.

Example (trainer TOML)::

    [snapshots]
    path = ""                 # "": snapshots.db beside [store] path
    keep_per_robot = 3600     # 0: record none
"""

from __future__ import annotations

import logging
import queue
import sqlite3
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cvarl.shared.errors import ConfigError, SchemaError
from cvarl.shared.keys import Keys
from cvarl.shared.logs import LogThrottle
from cvarl.shared.messages import decode
from cvarl.shared.snapshot import Snapshot

__all__ = ["SnapshotRecorder", "SnapshotRow", "SnapshotStore", "SnapshotsConfig"]

logger = logging.getLogger(__name__)

_QUEUE_MAX = 256
_COMMIT_EVERY_S = 1.0
_SCHEMA = """
CREATE TABLE IF NOT EXISTS snapshots (
    id INTEGER PRIMARY KEY,
    robot TEXT NOT NULL,
    boot TEXT NOT NULL,
    seq INTEGER NOT NULL,
    t_s REAL NOT NULL,
    received_s REAL NOT NULL,
    width_px INTEGER NOT NULL,
    height_px INTEGER NOT NULL,
    jpeg BLOB NOT NULL
);
CREATE INDEX IF NOT EXISTS snapshots_robot ON snapshots (robot, id);
"""


@dataclass(frozen=True, kw_only=True)
class SnapshotsConfig:
    """Where the trainer keeps the robots' camera snapshots, and how many.

    Attributes:
        path: The SQLite file of the snapshots; empty: ``snapshots.db`` in the folder of
            the store's file.
        keep_per_robot: Newest snapshots kept per robot; 0 records none.
    """

    path: str = ""
    keep_per_robot: int = 3600

    def file(self, store_path: str | Path) -> Path:
        """Return the snapshots' file, given the store's."""
        return Path(self.path) if self.path else Path(store_path).with_name("snapshots.db")

    def __post_init__(self) -> None:
        if isinstance(self.keep_per_robot, bool) or self.keep_per_robot < 0:
            raise ConfigError(
                f"snapshots.keep_per_robot: expected an int >= 0, got {self.keep_per_robot!r}"
            )


@dataclass(frozen=True)
class SnapshotRow:
    """One stored snapshot: its step's boot and seq, times, size and JPEG."""

    robot: str
    boot: str
    seq: int
    t_s: float
    received_s: float
    width_px: int
    height_px: int
    jpeg: bytes


class SnapshotStore:
    """The SQLite file of the snapshots (one connection, one thread at a time).

    Args:
        path: The file; created with its folder when missing.
        keep_per_robot: Newest snapshots kept per robot by :meth:`add`.
    """

    def __init__(self, path: str | Path, *, keep_per_robot: int) -> None:
        self.path = Path(path)
        self.keep_per_robot = keep_per_robot
        self._db: sqlite3.Connection | None = None

    def __repr__(self) -> str:
        return f"SnapshotStore({str(self.path)!r})"

    def open(self) -> SnapshotStore:
        """Open (and create) the file."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.executescript(_SCHEMA)
        return self

    def close(self) -> None:
        """Commit and close."""
        if self._db is not None:
            self._db.commit()
            self._db.close()
            self._db = None

    def _conn(self) -> sqlite3.Connection:
        if self._db is None:
            raise RuntimeError(f"{self}: used closed; call open() first")
        return self._db

    def add(self, snap: Snapshot, received_s: float) -> None:
        """Insert a snapshot and drop that robot's oldest past ``keep_per_robot`` (no commit)."""
        db = self._conn()
        obs = snap.obs
        db.execute(
            "INSERT INTO snapshots (robot, boot, seq, t_s, received_s, width_px, height_px, "
            "jpeg) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (snap.robot, obs.boot, obs.seq, obs.t_s, received_s, snap.width_px,
             snap.height_px, snap.jpeg),
        )  # fmt: skip
        db.execute(
            "DELETE FROM snapshots WHERE robot = ? AND id <= (SELECT id FROM snapshots "
            "WHERE robot = ? ORDER BY id DESC LIMIT 1 OFFSET ?)",
            (snap.robot, snap.robot, self.keep_per_robot),
        )

    def commit(self) -> None:
        """Commit what :meth:`add` wrote."""
        self._conn().commit()

    def rows(self, robot: str) -> Iterator[SnapshotRow]:
        """Yield a robot's stored snapshots, oldest first."""
        cursor = self._conn().execute(
            "SELECT robot, boot, seq, t_s, received_s, width_px, height_px, jpeg "
            "FROM snapshots WHERE robot = ? ORDER BY id",
            (robot,),
        )
        for row in cursor:
            yield SnapshotRow(*row)


class SnapshotRecorder:
    """Subscribe to every robot's snapshots and keep them in a :class:`SnapshotStore`.

    Args:
        session: An open Zenoh session.
        path: The snapshots' SQLite file.
        keep_per_robot: Newest snapshots kept per robot (>= 1).
        keys: The fleet's key expressions.
    """

    def __init__(self, session: Any, path: str | Path, *, keep_per_robot: int, keys: Keys) -> None:
        if keep_per_robot < 1:
            raise ValueError("SnapshotRecorder: snapshots.keep_per_robot is 0 (record none)")
        self.session = session
        self.path = Path(path)
        self.keep_per_robot = keep_per_robot
        self.keys = keys
        self._queue: queue.Queue[tuple[str, bytes, float]] = queue.Queue(maxsize=_QUEUE_MAX)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._subscriber: Any = None
        self._throttle = LogThrottle()
        #: Counters: snapshots stored, refused (undecodable or another robot's), dropped.
        self.stored = 0
        self.refused = 0
        self.queue_drops = 0

    def __repr__(self) -> str:
        return f"SnapshotRecorder({str(self.path)!r})"

    def start(self) -> SnapshotRecorder:
        """Open the file, start the writer thread, then subscribe."""
        store = SnapshotStore(self.path, keep_per_robot=self.keep_per_robot).open()
        self._thread = threading.Thread(
            target=self._run, args=(store,), name="cvarl-snapshots", daemon=True
        )
        self._thread.start()
        self._subscriber = self.session.declare_subscriber(
            self.keys.all_snapshots(), self._on_sample
        )
        logger.info("%s: keeping the newest %d per robot", self, self.keep_per_robot)
        return self

    def stop(self) -> None:
        """Unsubscribe, store what is queued, close the file."""
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30.0)
            self._thread = None

    def _on_sample(self, sample: Any) -> None:
        try:
            self._queue.put_nowait((str(sample.key_expr), sample.payload.to_bytes(), time.time()))
        except queue.Full:
            self.queue_drops += 1

    def _run(self, store: SnapshotStore) -> None:
        next_commit_s = time.monotonic() + _COMMIT_EVERY_S
        try:
            while not (self._stop.is_set() and self._queue.empty()):
                try:
                    key, payload, received_s = self._queue.get(timeout=0.2)
                except queue.Empty:
                    key = ""
                if key:
                    self._record(store, key, payload, received_s)
                if time.monotonic() >= next_commit_s:
                    store.commit()
                    next_commit_s = time.monotonic() + _COMMIT_EVERY_S
        finally:
            store.close()

    def _record(self, store: SnapshotStore, key: str, payload: bytes, received_s: float) -> None:
        try:
            snap = decode(payload, Snapshot)
            if snap.robot != self.keys.robot_of(key):
                raise SchemaError(f"Snapshot.robot {snap.robot!r} came on {key}")
        except ValueError as err:  # SchemaError, or a key that is not a robot's
            self.refused += 1
            if self._throttle.due("refused"):
                logger.warning("%s: refused a snapshot: %s (%d so far)", self, err, self.refused)
            return
        try:
            store.add(snap, received_s)
        except sqlite3.Error as err:  # a full disk: the samples' store matters more
            if self._throttle.due("store"):
                logger.error("%s: snapshot not stored: %s", self, err)
            return
        self.stored += 1
