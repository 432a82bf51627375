"""The trainer's store: one SQLite file in WAL mode holding the fleet's data and models.

Tables (schema version :data:`SCHEMA_VERSION`, forward migrations in :data:`MIGRATIONS`):

- ``robots``: every robot seen, with counters (stored, duplicates, rejected, the last
  rejection's reason);
- ``boots``: per (robot, boot) the contiguous ack (highest seq such that every seq from 0 up
  to it is stored, or was reported lost by the robot's spool) and the seqs lost;
- ``samples``: one row per (robot, boot, seq), inserted once whatever the copies: time,
  action, command, mode, model version, discrete state, the objects' features (msgpack
  ``{name: [kind, y or nil]}``), reward and event;
- ``episodes``: runs of a boot's samples split at a terminal event, a seq gap or a time
  gap (:class:`EpisodeRules`), derived in seq order as the ack advances;
- ``models``: every registered model version with its parent, per-object orders, training
  and evaluation figures, the bundle's sha256 and path;
- ``deployments``: every push, install, rejection and rollback per robot, with the reason;
- ``telemetry`` (version 2): the last Telemetry payload of each robot and when it came;
- ``rejections`` (version 2): refused payloads per robot and category;
- ``refits`` (version 2): every refit the daemon started, its sample count and outcome;
- ``pins`` (version 3): every pin and unpin an operator set on a robot, with the reason;
  the trainer never pushes to a robot whose last row pins it;
- ``samples.restart`` (version 4): the ObsAction's ``restart`` flag (docs/WIRE.md §4), so
  an export replays the robot's history restarts; rows stored before read 0.

The version 2 tables are read and written by :mod:`cvarl.offboard.trainer.health`, the
version 3 one by :mod:`cvarl.offboard.trainer.pins`.

Durability: each :meth:`Store.insert_batch` is one transaction, committed with
``synchronous = FULL`` (the WAL is fsynced at commit), and it moves the acks in the same
transaction, so an ack sent after it returns never names a row a crash could lose.

Not thread-safe: one thread (the ingest thread) writes; readers open their own
:class:`Store` (WAL lets them read while it writes).
"""

from __future__ import annotations

import json
import logging
import sqlite3
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from cvarl.shared.errors import ConfigError
from cvarl.shared.messages import ObsAction

__all__ = [
    "MIGRATIONS",
    "SCHEMA_VERSION",
    "BatchResult",
    "DeploymentRow",
    "EpisodeRules",
    "ModelRow",
    "Store",
    "StoreError",
    "decode_objects",
]

logger = logging.getLogger(__name__)


class StoreError(ConfigError):
    """The store file is unusable (made by a newer cvarl, or not a cvarl store)."""


_V1 = """
CREATE TABLE robots (
    robot TEXT PRIMARY KEY,
    first_seen_s REAL NOT NULL,
    last_seen_s REAL NOT NULL,
    stored INTEGER NOT NULL DEFAULT 0,
    duplicates INTEGER NOT NULL DEFAULT 0,
    rejected INTEGER NOT NULL DEFAULT 0,
    last_reject TEXT
);
CREATE TABLE boots (
    robot TEXT NOT NULL,
    boot TEXT NOT NULL,
    first_seen_s REAL NOT NULL,
    acked_seq INTEGER NOT NULL DEFAULT -1,
    lost INTEGER NOT NULL DEFAULT 0,
    PRIMARY KEY (robot, boot)
);
CREATE TABLE samples (
    robot TEXT NOT NULL,
    boot TEXT NOT NULL,
    seq INTEGER NOT NULL,
    t_s REAL NOT NULL,
    received_s REAL NOT NULL,
    action INTEGER NOT NULL,
    v REAL NOT NULL,
    phi REAL NOT NULL,
    mode TEXT NOT NULL,
    model_version INTEGER NOT NULL,
    state INTEGER,
    objects BLOB NOT NULL,
    reward REAL,
    event TEXT,
    PRIMARY KEY (robot, boot, seq)
) WITHOUT ROWID;
CREATE INDEX samples_by_time ON samples (robot, received_s);
CREATE TABLE episodes (
    robot TEXT NOT NULL,
    boot TEXT NOT NULL,
    first_seq INTEGER NOT NULL,
    last_seq INTEGER NOT NULL,
    t0_s REAL NOT NULL,
    t1_s REAL NOT NULL,
    steps INTEGER NOT NULL,
    event TEXT,
    return REAL NOT NULL,
    closed INTEGER NOT NULL,
    PRIMARY KEY (robot, boot, first_seq)
);
CREATE TABLE models (
    version INTEGER PRIMARY KEY,
    robot TEXT NOT NULL,
    parent INTEGER,
    created_s REAL NOT NULL,
    task TEXT NOT NULL,
    objects TEXT NOT NULL,
    training TEXT NOT NULL,
    evaluation TEXT NOT NULL,
    success REAL,
    sha256 TEXT NOT NULL,
    path TEXT NOT NULL
);
CREATE TABLE deployments (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot TEXT NOT NULL,
    version INTEGER,
    time_s REAL NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('pushed', 'installed', 'rejected', 'rolled_back')),
    reason TEXT NOT NULL
);
"""

_V2 = """
CREATE TABLE telemetry (
    robot TEXT PRIMARY KEY,
    received_s REAL NOT NULL,
    message BLOB NOT NULL
);
CREATE TABLE rejections (
    robot TEXT NOT NULL,
    category TEXT NOT NULL,
    count INTEGER NOT NULL,
    PRIMARY KEY (robot, category)
);
CREATE TABLE refits (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot TEXT NOT NULL,
    version INTEGER,
    samples INTEGER NOT NULL,
    started_s REAL NOT NULL,
    finished_s REAL,
    outcome TEXT NOT NULL
        CHECK (outcome IN ('running', 'failed', 'held', 'pushed', 'push_failed')),
    detail TEXT NOT NULL
);
"""

_V3 = """
CREATE TABLE pins (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot TEXT NOT NULL,
    version INTEGER,
    time_s REAL NOT NULL,
    pinned INTEGER NOT NULL CHECK (pinned IN (0, 1)),
    reason TEXT NOT NULL
);
"""

_V4 = """
ALTER TABLE samples ADD COLUMN restart INTEGER NOT NULL DEFAULT 0 CHECK (restart IN (0, 1));
"""

#: MIGRATIONS[i] takes a store from schema version i to i + 1; a store of an older cvarl
#: is brought forward when opened, its rows untouched.
MIGRATIONS: tuple[str, ...] = (_V1, _V2, _V3, _V4)
SCHEMA_VERSION = len(MIGRATIONS)


@dataclass(frozen=True, kw_only=True)
class EpisodeRules:
    """Where one episode of a robot's stream ends.

    Attributes:
        terminal_events: Events that end the episode at their sample.
        max_gap_s: A longer pause between two samples (a failsafe stop) starts a new one.
    """

    terminal_events: frozenset[str] = frozenset({"goal", "pass", "out", "timeout"})
    max_gap_s: float = 1.0


@dataclass(frozen=True, kw_only=True)
class ModelRow:
    """One registered model version."""

    version: int
    robot: str
    parent: int | None
    created_s: float
    task: str
    objects: dict[str, Any]
    training: dict[str, Any]
    evaluation: dict[str, Any]
    success: float | None
    sha256: str
    path: str


@dataclass(frozen=True, kw_only=True)
class DeploymentRow:
    """One deployment event of a robot."""

    id: int
    robot: str
    version: int | None
    time_s: float
    status: str
    reason: str


@dataclass
class BatchResult:
    """What one :meth:`Store.insert_batch` did.

    Attributes:
        moved: The new contiguous ack of every (robot, boot) whose ack moved.
        stored: Rows inserted, per robot.
        duplicates: Records already stored (or repeated in the batch), per robot.
    """

    moved: dict[tuple[str, str], int] = field(default_factory=dict)
    stored: Counter[str] = field(default_factory=Counter)
    duplicates: Counter[str] = field(default_factory=Counter)


@dataclass
class _Boot:
    """The ack state of one (robot, boot), mirrored from the database."""

    acked: int
    above: set[int] = field(default_factory=set)
    episode: list[Any] | None = None  # [first_seq, last_seq, t0_s, t1_s, steps, return]


def _objects_blob(obs: ObsAction) -> bytes:
    return msgpack.packb(
        {name: [o.kind, None if o.y is None else list(o.y)] for name, o in obs.objects.items()},
        use_bin_type=True,
    )


def decode_objects(blob: bytes) -> dict[str, tuple[str, tuple[float, ...] | None]]:
    """Return a stored ``objects`` blob as {name: (kind, y or None)}."""
    raw = msgpack.unpackb(blob, raw=False)
    return {name: (kind, None if y is None else tuple(y)) for name, (kind, y) in raw.items()}


class Store:
    """The trainer's SQLite store.

    Args:
        path: The database file (created with its folder if missing).
        rules: How the stream is cut into episodes.
        clock: Wall clock in seconds since the epoch (received times, deployments).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        rules: EpisodeRules | None = None,
        clock: Any = time.time,
    ) -> None:
        self.path = Path(path)
        self.rules = rules or EpisodeRules()
        self.clock = clock
        self._boots: dict[tuple[str, str], _Boot] = {}
        self._db: sqlite3.Connection | None = None

    def __repr__(self) -> str:
        return f"Store({str(self.path)!r})"

    # -- opening and schema ---------------------------------------------------------------

    def open(self) -> Store:
        """Open (creating or migrating) the database.

        Raises:
            StoreError: If the file was made by a newer cvarl or is not a database.
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        db = sqlite3.connect(self.path, isolation_level=None, timeout=30.0)
        try:
            db.execute("PRAGMA journal_mode = WAL")
            db.execute("PRAGMA synchronous = FULL")
            db.execute("PRAGMA foreign_keys = ON")
            self._migrate(db)
        except sqlite3.DatabaseError as err:
            db.close()
            raise StoreError(f"{self}: not a cvarl store ({err}); point at another file") from err
        except StoreError:
            db.close()
            raise
        self._db = db
        return self

    def _migrate(self, db: sqlite3.Connection) -> None:
        """Bring the schema up to date, in one write transaction (one migrator at a time)."""
        db.execute("BEGIN IMMEDIATE")
        try:
            db.execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)")
            row = db.execute("SELECT version FROM schema_version").fetchone()
            version = 0 if row is None else int(row[0])
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{self}: schema version {version} was made by a newer cvarl (this one "
                    f"reads up to {SCHEMA_VERSION}); upgrade cvarl"
                )
            for target in range(version, SCHEMA_VERSION):
                for statement in MIGRATIONS[target].split(";"):
                    if statement.strip():
                        db.execute(statement)
                logger.info("%s: schema migrated to version %d", self, target + 1)
            if version < SCHEMA_VERSION:
                db.execute("DELETE FROM schema_version")
                db.execute("INSERT INTO schema_version VALUES (?)", (SCHEMA_VERSION,))
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise

    def close(self) -> None:
        """Checkpoint the WAL and close the database."""
        if self._db is not None:
            self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            self._db.close()
            self._db = None

    def __enter__(self) -> Store:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def db(self) -> sqlite3.Connection:
        """The open connection.

        Raises:
            StoreError: If the store is not open.
        """
        if self._db is None:
            raise StoreError(f"{self}: not open; call open() first")
        return self._db

    def integrity_check(self) -> str:
        """Return SQLite's ``PRAGMA integrity_check`` verdict (``ok`` when sound)."""
        return str(self.db.execute("PRAGMA integrity_check").fetchone()[0])

    # -- ingest ---------------------------------------------------------------------------

    def _boot(self, robot: str, boot: str, now_s: float) -> _Boot:
        state = self._boots.get((robot, boot))
        if state is not None:
            return state
        db = self.db
        row = db.execute(
            "SELECT acked_seq FROM boots WHERE robot = ? AND boot = ?", (robot, boot)
        ).fetchone()
        if row is None:
            db.execute(
                "INSERT INTO boots (robot, boot, first_seen_s) VALUES (?, ?, ?)",
                (robot, boot, now_s),
            )
            state = _Boot(acked=-1)
        else:
            state = _Boot(acked=int(row[0]))
            state.above = {
                int(r[0])
                for r in db.execute(
                    "SELECT seq FROM samples WHERE robot = ? AND boot = ? AND seq > ?",
                    (robot, boot, state.acked),
                )
            }
            open_row = db.execute(
                "SELECT first_seq, last_seq, t0_s, t1_s, steps, return FROM episodes "
                "WHERE robot = ? AND boot = ? AND closed = 0",
                (robot, boot),
            ).fetchone()
            state.episode = None if open_row is None else list(open_row)
        self._boots[(robot, boot)] = state
        return state

    def _touch_robot(self, robot: str, now_s: float) -> None:
        self.db.execute(
            "INSERT INTO robots (robot, first_seen_s, last_seen_s) VALUES (?, ?, ?) "
            "ON CONFLICT (robot) DO UPDATE SET last_seen_s = excluded.last_seen_s",
            (robot, now_s, now_s),
        )

    def insert_batch(self, records: Sequence[ObsAction]) -> BatchResult:
        """Store a batch once per (robot, boot, seq) and move the acks, in one transaction.

        Args:
            records: Decoded, validated records, in any order, copies allowed.

        Returns:
            The acks that moved and the per-robot counts of stored rows and duplicates.
        """
        if not records:
            return BatchResult()
        db = self.db
        now_s = self.clock()
        db.execute("BEGIN IMMEDIATE")
        try:
            moved = self._insert(records, now_s)
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            self._boots.clear()  # the mirror may be ahead of the database: reload it
            raise
        return moved

    def _insert(self, records: Sequence[ObsAction], now_s: float) -> BatchResult:
        db = self.db
        fresh: dict[tuple[str, str], list[int]] = {}
        result = BatchResult()
        stored, dupes = result.stored, result.duplicates
        rows = []
        for obs in records:
            key = (obs.robot, obs.boot)
            if key not in fresh:
                self._touch_robot(obs.robot, now_s)
                fresh[key] = []
            state = self._boot(obs.robot, obs.boot, now_s)
            if obs.seq <= state.acked or obs.seq in state.above:
                dupes[obs.robot] += 1
                continue
            state.above.add(obs.seq)
            fresh[key].append(obs.seq)
            stored[obs.robot] += 1
            v, phi = obs.u
            rows.append(
                (
                    obs.robot,
                    obs.boot,
                    obs.seq,
                    obs.t_s,
                    now_s,
                    obs.action,
                    v,
                    phi,
                    obs.mode,
                    obs.model_version,
                    obs.state,
                    _objects_blob(obs),
                    obs.reward,
                    obs.event,
                    int(obs.restart),
                )
            )
        db.executemany("INSERT INTO samples VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", rows)
        for robot in set(stored) | set(dupes):
            db.execute(
                "UPDATE robots SET stored = stored + ?, duplicates = duplicates + ? "
                "WHERE robot = ?",
                (stored.get(robot, 0), dupes.get(robot, 0), robot),
            )
        for (robot, boot), seqs in fresh.items():
            if seqs and self._advance(robot, boot):
                result.moved[(robot, boot)] = self._boots[(robot, boot)].acked
        return result

    def _advance(self, robot: str, boot: str, *, lost_below: int | None = None) -> bool:
        """Move a boot's ack over every stored seq, and past ``lost_below`` - 1."""
        state = self._boots[(robot, boot)]
        start = state.acked
        lost = 0
        if lost_below is not None and lost_below - 1 > state.acked:
            held = {s for s in state.above if s < lost_below}
            lost = lost_below - 1 - state.acked - len(held)
            state.above -= held
            state.acked = lost_below - 1
        while state.acked + 1 in state.above:
            state.acked += 1
            state.above.discard(state.acked)
        if state.acked == start:
            return False
        self.db.execute(
            "UPDATE boots SET acked_seq = ?, lost = lost + ? WHERE robot = ? AND boot = ?",
            (state.acked, lost, robot, boot),
        )
        self._cut_episodes(robot, boot, start, state)
        return True

    def _cut_episodes(self, robot: str, boot: str, start: int, state: _Boot) -> None:
        """Extend and close the boot's episodes over the seqs start+1 .. acked, in order."""
        db = self.db
        rules = self.rules
        episode = state.episode
        rows = db.execute(
            "SELECT seq, t_s, reward, event FROM samples "
            "WHERE robot = ? AND boot = ? AND seq > ? AND seq <= ? ORDER BY seq",
            (robot, boot, start, state.acked),
        ).fetchall()
        closed = []
        for seq, t_s, reward, event in rows:
            if episode is not None and (
                seq != episode[1] + 1 or t_s - episode[3] > rules.max_gap_s
            ):
                closed.append((*episode, None))
                episode = None
            if episode is None:
                episode = [seq, seq, t_s, t_s, 0, 0.0]
            episode[1], episode[3] = seq, t_s
            episode[4] += 1
            episode[5] += reward or 0.0
            if event in rules.terminal_events:
                closed.append((*episode, event))
                episode = None
        for first, last, t0, t1, steps, ret, event in closed:
            db.execute(
                "INSERT OR REPLACE INTO episodes VALUES (?,?,?,?,?,?,?,?,?,1)",
                (robot, boot, first, last, t0, t1, steps, event, ret),
            )
        if episode is not None:
            db.execute(
                "INSERT OR REPLACE INTO episodes VALUES (?,?,?,?,?,?,?,NULL,?,0)",
                (robot, boot, *episode),
            )
        state.episode = episode

    def skip_lost(self, robot: str, boot: str, first_held_seq: int) -> int | None:
        """Move an ack past seqs the robot's spool dropped (it holds none below ``first_held_seq``).

        Args:
            robot: Robot id.
            boot: The boot the robot reports on.
            first_held_seq: The lowest seq the robot still holds (telemetry
                ``spool_first_seq``): seqs below it that are not stored will never come.

        Returns:
            The new ack, or ``None`` when it did not move.
        """
        db = self.db
        db.execute("BEGIN IMMEDIATE")
        try:
            self._touch_robot(robot, self.clock())
            self._boot(robot, boot, self.clock())
            moved = self._advance(robot, boot, lost_below=first_held_seq)
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            self._boots.clear()
            raise
        return self._boots[(robot, boot)].acked if moved else None

    def count_rejected(self, robot: str | None, reason: str, categories: Counter[str]) -> None:
        """Add rejected payloads to a robot's counters (``None``: the robot is unknown).

        Args:
            robot: The robot of the payloads' key.
            reason: The last one's reason (its first 500 characters are kept).
            categories: How many were refused per category (docs/WIRE.md §3).
        """
        name = robot if robot is not None else "?"
        now_s = self.clock()
        db = self.db
        db.execute("BEGIN IMMEDIATE")
        self._touch_robot(name, now_s)
        db.execute(
            "UPDATE robots SET rejected = rejected + ?, last_reject = ? WHERE robot = ?",
            (sum(categories.values()), reason[:500], name),
        )
        db.executemany(
            "INSERT INTO rejections VALUES (?, ?, ?) ON CONFLICT (robot, category) "
            "DO UPDATE SET count = count + excluded.count",
            [(name, category, count) for category, count in categories.items()],
        )
        db.execute("COMMIT")

    def acks(self) -> dict[tuple[str, str], int]:
        """Return the contiguous ack of every (robot, boot) with one."""
        return {
            (r, b): int(a)
            for r, b, a in self.db.execute("SELECT robot, boot, acked_seq FROM boots")
            if a >= 0
        }

    # -- reading --------------------------------------------------------------------------

    def robots(self) -> list[dict[str, Any]]:
        """Return every robot's row of counters, by id."""
        cur = self.db.execute("SELECT * FROM robots ORDER BY robot")
        names = [d[0] for d in cur.description]
        return [dict(zip(names, row, strict=True)) for row in cur]

    def sample_count(self, robot: str | None = None) -> int:
        """Return the number of stored samples (of one robot, or all)."""
        if robot is None:
            return int(self.db.execute("SELECT COUNT(*) FROM samples").fetchone()[0])
        return int(
            self.db.execute("SELECT COUNT(*) FROM samples WHERE robot = ?", (robot,)).fetchone()[0]
        )

    def iter_samples(
        self, robot: str, *, since_s: float | None = None, until_s: float | None = None
    ) -> Iterator[dict[str, Any]]:
        """Yield one robot's samples in stream order: boots by first sighting, then seq.

        Args:
            robot: Robot id.
            since_s: Only samples received at or after this wall time.
            until_s: Only samples received before this wall time.
        """
        query = (
            "SELECT s.boot, s.seq, s.t_s, s.received_s, s.action, s.v, s.phi, s.mode, "
            "s.model_version, s.state, s.objects, s.reward, s.event, s.restart FROM samples s "
            "JOIN boots b ON b.robot = s.robot AND b.boot = s.boot WHERE s.robot = ?"
        )
        args: list[Any] = [robot]
        if since_s is not None:
            query += " AND s.received_s >= ?"
            args.append(since_s)
        if until_s is not None:
            query += " AND s.received_s < ?"
            args.append(until_s)
        cur = self.db.execute(query + " ORDER BY b.first_seen_s, s.boot, s.seq", args)
        names = [d[0] for d in cur.description]
        while True:
            chunk = cur.fetchmany(2048)
            if not chunk:
                return
            for row in chunk:
                yield dict(zip(names, row, strict=True))

    def episodes(self, robot: str) -> list[dict[str, Any]]:
        """Return a robot's episodes in stream order."""
        cur = self.db.execute(
            "SELECT e.* FROM episodes e JOIN boots b ON b.robot = e.robot AND b.boot = e.boot "
            "WHERE e.robot = ? ORDER BY b.first_seen_s, e.boot, e.first_seq",
            (robot,),
        )
        names = [d[0] for d in cur.description]
        return [dict(zip(names, row, strict=True)) for row in cur]

    # -- models and deployments -----------------------------------------------------------

    def next_version(self) -> int:
        """Return the next free model version (versions rise across the whole fleet)."""
        row = self.db.execute("SELECT MAX(version) FROM models").fetchone()
        return 1 if row[0] is None else int(row[0]) + 1

    def add_model(self, row: ModelRow) -> None:
        """Register a model version.

        Raises:
            StoreError: If the version is taken.
        """
        try:
            self.db.execute(
                "INSERT INTO models VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                (
                    row.version,
                    row.robot,
                    row.parent,
                    row.created_s,
                    row.task,
                    json.dumps(row.objects),
                    json.dumps(row.training),
                    json.dumps(row.evaluation),
                    row.success,
                    row.sha256,
                    row.path,
                ),
            )
        except sqlite3.IntegrityError as err:
            raise StoreError(f"{self}: model version {row.version} exists") from err

    def models(self, robot: str | None = None) -> list[ModelRow]:
        """Return the registered models (of one robot, or all), by version."""
        query, args = "SELECT * FROM models", ()
        if robot is not None:
            query, args = query + " WHERE robot = ?", (robot,)
        return [self._model(row) for row in self.db.execute(query + " ORDER BY version", args)]

    def model(self, version: int) -> ModelRow | None:
        """Return one model version, or ``None`` if it is not registered."""
        row = self.db.execute("SELECT * FROM models WHERE version = ?", (version,)).fetchone()
        return None if row is None else self._model(row)

    @staticmethod
    def _model(row: Sequence[Any]) -> ModelRow:
        return ModelRow(
            version=row[0],
            robot=row[1],
            parent=row[2],
            created_s=row[3],
            task=row[4],
            objects=json.loads(row[5]),
            training=json.loads(row[6]),
            evaluation=json.loads(row[7]),
            success=row[8],
            sha256=row[9],
            path=row[10],
        )

    def add_deployment(
        self, robot: str, version: int | None, status: str, reason: str
    ) -> DeploymentRow:
        """Record a deployment event (``pushed``, ``installed``, ``rejected``, ``rolled_back``).

        ``reason`` is kept to its first 1000 characters (a robot's reply names its reason).
        """
        now_s = self.clock()
        reason = reason[:1000]
        cur = self.db.execute(
            "INSERT INTO deployments (robot, version, time_s, status, reason) VALUES (?,?,?,?,?)",
            (robot, version, now_s, status, reason),
        )
        return DeploymentRow(
            id=int(cur.lastrowid or 0),
            robot=robot,
            version=version,
            time_s=now_s,
            status=status,
            reason=reason,
        )

    def deployments(self, robot: str | None = None) -> list[DeploymentRow]:
        """Return deployment events (of one robot, or all), oldest first."""
        query, args = "SELECT * FROM deployments", ()
        if robot is not None:
            query, args = query + " WHERE robot = ?", (robot,)
        names = ("id", "robot", "version", "time_s", "status", "reason")
        return [
            DeploymentRow(**dict(zip(names, row, strict=True)))
            for row in self.db.execute(query + " ORDER BY id", args)
        ]

    def active_version(self, robot: str) -> int | None:
        """Return the version the deployments say a robot runs (installed or rolled back to)."""
        row = self.db.execute(
            "SELECT version FROM deployments WHERE robot = ? AND status IN "
            "('installed', 'rolled_back') ORDER BY id DESC LIMIT 1",
            (robot,),
        ).fetchone()
        return None if row is None else row[0]
