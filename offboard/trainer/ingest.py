"""Ingest: every robot's ObsAction stream into the store exactly once, and the acks back.

Zenoh callbacks (on Zenoh's threads) only put the raw payload and its key into a queue
(docs/DESIGN.md, "Measured pitfalls": never block a callback). One *ingest* thread owns the
:class:`~cvarl.offboard.trainer.store.Store` and, in a loop:

1. takes up to ``batch_max`` payloads, waiting at most ``batch_interval_s`` for more;
2. refuses, with the reason logged (rate-limited) and counted per robot, a payload over
   ``max_payload_bytes``, one that :func:`~cvarl.shared.messages.decode` rejects (not
   msgpack, unknown version, missing field, wrong type or shape, NaN) and one whose
   ``robot`` field is not the robot of its key (a robot may speak only for itself);
3. inserts the good ones in one transaction (:meth:`Store.insert_batch`: idempotent on
   (robot, boot, seq), acks moved in the same transaction);
4. publishes an :class:`~cvarl.shared.messages.Ack` on ``<p>/trainer/ack/<id>`` for every
   (robot, boot) whose ack moved, and every ``ack_repeat_s`` the current ack of every boot
   heard from in the last minute (an ack lost on the way is repaired by the next).

Telemetry goes through the same queue: its ``spool_first_seq`` tells the trainer which seqs
the robot's full spool dropped (:meth:`Store.skip_lost`), and its last copy per robot is
kept for status, in memory and in the store (one transaction per batch,
:func:`~cvarl.offboard.trainer.health.record_telemetry`), which ``cvarl fleet status``
reads. Refusals are stored per robot and category in the same way. Nothing here waits on
fits or training, which run in worker processes.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from cvarl.offboard.trainer.health import record_telemetry
from cvarl.offboard.trainer.store import BatchResult, EpisodeRules, Store
from cvarl.shared.errors import ConfigError, SchemaError
from cvarl.shared.keys import Keys
from cvarl.shared.logs import LogThrottle
from cvarl.shared.messages import Ack, ObsAction, Telemetry, decode, encode

__all__ = ["Ingest", "IngestConfig", "IngestCounters"]

logger = logging.getLogger(__name__)

_RECENT_S = 60.0
_LOG_EVERY_S = 5.0


@dataclass(frozen=True, kw_only=True)
class IngestConfig:
    """Ingest settings.

    Attributes:
        batch_max: Most payloads per transaction.
        batch_interval_s: Longest wait for a batch to fill.
        max_payload_bytes: Larger payloads are refused unread.
        ack_repeat_s: Period of the repeated acks.
        queue_max: Payloads held between the callbacks and the ingest thread; past it they
            are dropped and counted (the robots resend what was not acked).
        drain_s: On stop, how long the queued payloads are still stored; what is left
            then is dropped unacked, so the robots resend it to the next trainer (a
            backlog of minutes would otherwise outlast a service manager's stop timeout).
    """

    batch_max: int = 2000
    batch_interval_s: float = 0.05
    max_payload_bytes: int = 64 * 1024
    ack_repeat_s: float = 1.0
    queue_max: int = 1_000_000
    drain_s: float = 10.0

    def __post_init__(self) -> None:
        for key in ("batch_max", "max_payload_bytes", "queue_max"):
            if getattr(self, key) < 1:
                raise ConfigError(f"ingest.{key}: expected >= 1, got {getattr(self, key)}")
        for key in ("batch_interval_s", "ack_repeat_s"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"ingest.{key}: expected > 0, got {getattr(self, key)}")
        if not self.drain_s >= 0:
            raise ConfigError(f"ingest.drain_s: expected >= 0, got {self.drain_s}")


@dataclass
class IngestCounters:
    """What the ingest has seen, per robot (read by status and the benchmark)."""

    received: Counter[str] = field(default_factory=Counter)
    stored: Counter[str] = field(default_factory=Counter)
    duplicates: Counter[str] = field(default_factory=Counter)
    resends: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    #: Rejections by category: too_large, not_msgpack, unknown_version, missing_field,
    #: not_finite, wrong_robot, bad_key, invalid (a wrong type or shape), unstorable (valid,
    #: but the store failed on it alone).
    reasons: Counter[str] = field(default_factory=Counter)
    acks_sent: int = 0
    queue_drops: int = 0
    batches: int = 0
    #: Batches whose handling raised (dropped, never acked), or whose transaction failed
    #: (then stored record by record).
    failed_batches: int = 0


class Ingest:
    """Receive, validate, store and acknowledge the fleet's records.

    Args:
        session: An open Zenoh session.
        store_path: The SQLite file (the ingest thread opens it).
        keys: The fleet's key expressions.
        config: Ingest settings.
        rules: How streams are cut into episodes.
        on_stored: Called on the ingest thread after each batch, with the robots that got
            new samples (the daemon's refit trigger); must return at once.
    """

    def __init__(
        self,
        session: zenoh.Session,
        store_path: str | Path,
        *,
        keys: Keys,
        config: IngestConfig | None = None,
        rules: EpisodeRules | None = None,
        on_stored: Callable[[set[str]], None] | None = None,
    ) -> None:
        self.session = session
        self.store_path = Path(store_path)
        self.keys = keys
        self.config = config or IngestConfig()
        self._rules = rules
        self._on_stored = on_stored
        self._queue: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=self.config.queue_max)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._subscribers: list[Any] = []
        self._heard: dict[tuple[str, str], float] = {}
        self._throttle = LogThrottle(_LOG_EVERY_S)
        self._batch_rejects: dict[str | None, tuple[Counter[str], str]] = {}
        self._batch_telemetry: dict[str, bytes] = {}
        self._opened = threading.Event()
        self._drain_until = math.inf
        self._error: BaseException | None = None
        self.counters = IngestCounters()
        #: The last Telemetry of each robot.
        self.telemetry: dict[str, Telemetry] = {}

    def __repr__(self) -> str:
        return f"Ingest({str(self.store_path)!r})"

    def start(self) -> Ingest:
        """Open the store on the ingest thread, then subscribe to obs and telemetry.

        Raises:
            StoreError: If the store cannot be opened.
        """
        self._thread = threading.Thread(target=self._run, name="cvarl-ingest", daemon=True)
        self._thread.start()
        self._opened.wait()
        if self._error is not None:
            raise self._error
        for key in (self.keys.all_obs(), self.keys.all_telemetry()):
            self._subscribers.append(self.session.declare_subscriber(key, self._on_sample))
        logger.info("%s: subscribed to %s", self, self.keys.all_obs())
        return self

    def stop(self) -> None:
        """Unsubscribe, store what is queued for up to ``drain_s``, close the store."""
        for sub in self._subscribers:
            sub.undeclare()
        self._subscribers.clear()
        self._drain_until = time.monotonic() + self.config.drain_s
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.config.drain_s + 30.0)
            self._thread = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self._queue.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            self.counters.queue_drops += 1

    def backlog(self) -> int:
        """Payloads queued and not yet stored."""
        return self._queue.qsize()

    # -- the ingest thread ----------------------------------------------------------------

    def _run(self) -> None:
        try:
            store = Store(self.store_path, rules=self._rules).open()
        except BaseException as err:
            self._error = err
            self._opened.set()
            return
        self._opened.set()
        next_repeat_s = time.monotonic() + self.config.ack_repeat_s
        try:
            while not (self._stop.is_set() and self._queue.empty()):
                if self._stop.is_set() and time.monotonic() > self._drain_until:
                    logger.warning(
                        "%s: stopping with %d payloads unstored after %.0f s of draining; "
                        "they were not acked, so the robots resend them",
                        self,
                        self._queue.qsize(),
                        self.config.drain_s,
                    )
                    break
                batch = self._take()
                if batch:
                    self._handle_safely(store, batch)
                now = time.monotonic()
                if now >= next_repeat_s:
                    self._repeat_acks(store, now)
                    next_repeat_s = now + self.config.ack_repeat_s
        finally:
            store.close()

    def _take(self) -> list[tuple[str, bytes]]:
        cfg = self.config
        batch: list[tuple[str, bytes]] = []
        deadline = time.monotonic() + cfg.batch_interval_s
        while len(batch) < cfg.batch_max:
            timeout = deadline - time.monotonic()
            try:
                item = self._queue.get(timeout=timeout) if timeout > 0 else self._queue.get_nowait()
            except queue.Empty:
                break
            batch.append(item)
        return batch

    def _reject(self, store: Store, robot: str | None, reason: str, category: str) -> None:
        name = robot or "?"
        self.counters.rejected[name] += 1
        self.counters.reasons[category] += 1
        categories, _ = self._batch_rejects.get(robot, (Counter(), ""))
        categories[category] += 1
        self._batch_rejects[robot] = (categories, reason)  # stored once per batch
        if self._throttle.due(name):
            logger.warning(
                "%s: rejected a payload from %s: %s (%d so far)",
                self,
                name,
                reason,
                self.counters.rejected[name],
            )

    def _handle_safely(self, store: Store, batch: list[tuple[str, bytes]]) -> None:
        """Handle a batch; one whose handling raises is dropped, logged and counted.

        Nothing of a failed batch was acked (acks follow the commit), so its robots resend it.
        """
        try:
            self._handle(store, batch)
        except Exception:
            self.counters.failed_batches += 1
            logger.exception("%s: a batch of %d payloads failed; dropped", self, len(batch))

    def _handle(self, store: Store, batch: list[tuple[str, bytes]]) -> None:
        self._batch_rejects, self._batch_telemetry = {}, {}
        try:
            self._store_batch(store, batch)
        finally:
            for robot, (categories, reason) in self._batch_rejects.items():
                store.count_rejected(robot, reason, categories)
            record_telemetry(store, self._batch_telemetry)

    def _store_batch(self, store: Store, batch: list[tuple[str, bytes]]) -> None:
        records: list[ObsAction] = []
        for key, payload in batch:
            try:
                robot: str | None = self.keys.robot_of(key)
            except ValueError:
                robot = None
            if robot is None:
                self._reject(store, None, f"key {key!r} is not a robot key", "bad_key")
                continue
            if len(payload) > self.config.max_payload_bytes:
                self._reject(
                    store,
                    robot,
                    f"too large: {len(payload)} bytes, expected at most "
                    f"{self.config.max_payload_bytes}",
                    "too_large",
                )
                continue
            kind = ObsAction if key.endswith("/obs") else Telemetry
            try:
                message = decode(payload, kind)
            except SchemaError as err:
                self._reject(store, robot, str(err), err.category)
                continue
            if message.robot != robot:
                self._reject(
                    store,
                    robot,
                    f"robot field {message.robot!r} on the key of robot {robot!r}; a robot "
                    "publishes only under its own key",
                    "wrong_robot",
                )
                continue
            if isinstance(message, Telemetry):
                self._batch_telemetry[robot] = payload
                self._telemetry(store, message)
                continue
            self.counters.received[robot] += 1
            self.counters.resends[robot] += message.resend
            records.append(message)
        if not records:
            return
        now = time.monotonic()
        for obs in records:
            self._heard[(obs.robot, obs.boot)] = now
        for result in self._insert(store, records):
            self.counters.batches += 1
            self.counters.stored.update(result.stored)
            self.counters.duplicates.update(result.duplicates)
            for (robot, boot), seq in result.moved.items():
                self._send_ack(robot, boot, seq)
            if result.stored and self._on_stored is not None:
                self._on_stored(set(result.stored))

    def _insert(self, store: Store, records: list[ObsAction]) -> list[BatchResult]:
        """Insert the records in one transaction; if it fails, one transaction each.

        A record the store cannot take must not hold back the rest of the fleet's: each
        that fails alone too is counted ``unstorable`` and logged, and left unacked, so
        its robot resends it (and what a passing store failure, a full disk, dropped).
        """
        try:
            return [store.insert_batch(records)]
        except Exception:
            self.counters.failed_batches += 1
            logger.exception(
                "%s: a batch of %d records failed; storing them one by one", self, len(records)
            )
        results = []
        for record in records:
            try:
                results.append(store.insert_batch([record]))
            except Exception as err:
                self.counters.reasons["unstorable"] += 1
                self.counters.rejected[record.robot] += 1
                if self._throttle.due(f"unstorable {record.robot}"):
                    logger.error(
                        "%s: %s boot %s seq %d could not be stored (%s: %s); %d so far",
                        self,
                        record.robot,
                        record.boot,
                        record.seq,
                        type(err).__name__,
                        err,
                        self.counters.reasons["unstorable"],
                    )
        return results

    def _telemetry(self, store: Store, message: Telemetry) -> None:
        self.telemetry[message.robot] = message
        if message.spool_first_seq is None:
            return
        seq = store.skip_lost(message.robot, message.boot, message.spool_first_seq)
        if seq is not None:
            logger.warning(
                "%s: %s boot %s: the robot's spool dropped records below seq %d; ack moved "
                "past them to %d",
                self,
                message.robot,
                message.boot,
                message.spool_first_seq,
                seq,
            )
            self._send_ack(message.robot, message.boot, seq)

    def _send_ack(self, robot: str, boot: str, seq: int) -> None:
        self.session.put(self.keys.ack(robot), encode(Ack(robot=robot, boot=boot, seq=seq)))
        self.counters.acks_sent += 1

    def _repeat_acks(self, store: Store, now_s: float) -> None:
        recent = {k for k, t in self._heard.items() if now_s - t <= _RECENT_S}
        self._heard = {k: self._heard[k] for k in recent}
        if not recent:
            return
        for key, seq in store.acks().items():
            if key in recent:
                self._send_ack(*key, seq)
