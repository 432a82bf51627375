"""The robot's Zenoh side: obs and telemetry publishers, liveliness, model queryable, acks.

Nothing here runs on the control loop's thread but :meth:`Stream.submit_obs` and
:meth:`Stream.submit_telemetry`, which only put into a queue and return. The rest runs on
threads of its own (docs/DESIGN.md, "Measured pitfalls": never block a Zenoh callback, a
slow queryable serialises later queries, BLOCK can hold a put for 5 s):

- *connector*: opens the session (retrying every ``zenoh.retry_s`` while no router
  answers: a client cannot open without one; what a TLS handshake of the robot's own with
  the router shows is logged as the reason, :mod:`cvarl.onboard.handshake`) and declares
  the publishers, the ack subscriber, the model queryable and, last, the liveliness token
  ``<p>/robot/<id>/alive``;
- *worker*: appends each submitted ObsAction to the :class:`~cvarl.onboard.spool.Spool`
  (before publishing it), publishes it with congestion control BLOCK, applies acks
  (releasing spool segments), fsyncs the spool once a second, and resends (below);
- *models*: answers model queries (verify + install can take milliseconds) and replies.

Camera snapshots for the operator's view are put by the agent's
:class:`~cvarl.onboard.snapshot.Snapshotter` thread through :meth:`Stream.publish_snapshot`,
on a publisher with congestion control DROP: a slow view loses snapshots, never a step.

Every model query gets exactly one reply, or a logged reason why none could be sent: a
query that finds the queue full gets a Zenoh error reply ``<id>: model query not served:
busy ...`` at once, one still waiting when the stream closes gets ``... the robot is
stopping``, and a reply the session cannot send is logged with the reason.

The token is declared last so that a robot seen alive is a robot that answers its queries.
The declarations travel in order on the session's one link, and the router registers each
before it reads the next. A get that reaches the router after the queryable was declared on
the robot but before that declaration arrived ends at once with no reply. Zenoh says "Send
final reply (no matching queryables)", the querier gets an empty reply list, and the robot
never sees the query. ``connected`` only says the declarations were made on this side;
wait for the token through the router before relying on the queryable (docs/WIRE.md §7).

Referee events (``<p>/referee/<id>``, the simulator's rewards) are queued as they come and
taken by the control loop with :meth:`Stream.take_events`. Zenoh callbacks only enqueue,
into bounded queues: a flood is dropped and counted (``queue_drops``), never stored up.

Resending (docs/WIRE.md, "Acks and resends"): while a subscriber matches the obs key and
records are held, a boot whose ack has not advanced for ``spool.resend_after_s`` (the
ack timeout) starts one *pass*: that boot's held records from its last ack up to the newest
one held when the pass began are sent again, oldest first, each marked ``resend``, with
those of every other boot timed out alike (a boot spooled before a power cut is timed out
after one ack timeout of the new process, however well the new boot is acked), paced to at most
``spool.resend_max_hz`` records a second (a token bucket with 0.2 s of burst). After a pass
the next one waits for another ack timeout, twice as long after a pass that moved no ack
(up to 8 ack timeouts), so a slow trainer is not buried in copies. A trainer that acks
keeps the pass from ever starting; one that stores but does not ack sees the live stream
plus at most ``resend_max_hz`` copies a second.

Ack outages: when no ack has come for ``spool.ack_warn_after_s`` (10 s) since a record was
published, the worker logs one warning naming the likely causes (the trainer down, or the
router's access control dropping this robot's puts: a certificate of another robot id, a
key prefix that differs from the trainer's), and once an ack comes, how long the outage was.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

import zenoh

from cvarl.onboard.config import SpoolConfig
from cvarl.onboard.handshake import EXPLAIN_EVERY_S, explain_refusal
from cvarl.onboard.models import ModelManager
from cvarl.onboard.spool import Spool, SpoolStats
from cvarl.shared.errors import ConfigError, SchemaError
from cvarl.shared.keys import Keys
from cvarl.shared.logs import LogThrottle
from cvarl.shared.messages import Ack, RefereeEvent, decode, encode, mark_resend, show
from cvarl.shared.zenoh_config import ZenohConfig, open_config, open_session

__all__ = ["Stream"]

logger = logging.getLogger(__name__)

_SYNC_INTERVAL_S = 1.0
_QUEUE_MAX = 100_000
#: Bounds of the referee-event and model-query queues: a flood is dropped and counted.
_EVENTS_MAX = 1_000
#: The longest wait between resend passes that move no ack, in ack timeouts.
_PASS_BACKOFF_MAX = 8
_QUERIES_MAX = 64
#: Burst of the resend token bucket, in seconds of the resend rate.
_RESEND_BURST_S = 0.2


class Stream:
    """Publish a robot's records and serve its model queryable, off the control loop.

    Args:
        robot: Robot id.
        zenoh_cfg: Session settings.
        spool_cfg: Resend settings.
        spool: An opened spool (owned by the worker thread from :meth:`start` on).
        models: The model manager the queryable drives.
    """

    def __init__(
        self,
        *,
        robot: str,
        zenoh_cfg: ZenohConfig,
        spool_cfg: SpoolConfig,
        spool: Spool,
        models: ModelManager,
    ) -> None:
        self.robot = robot
        self.keys = Keys(prefix=zenoh_cfg.prefix)
        self._zcfg = zenoh_cfg
        self._scfg = spool_cfg
        self.spool = spool
        self.models = models
        self._out: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=_QUEUE_MAX)
        self._queries: queue.Queue[Any] = queue.Queue(maxsize=_QUERIES_MAX)
        self._events: queue.Queue[bytes] = queue.Queue(maxsize=_EVENTS_MAX)
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._session: zenoh.Session | None = None
        self._obs_pub: Any = None
        self._tel_pub: Any = None
        self._snap_pub: Any = None
        self._declared: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._started_s = time.monotonic()
        #: Per boot, when its ack last advanced (a boot never acked counts from the start).
        self._ack_progress_s: dict[str, float] = {}
        self._next_pass_s = 0.0
        #: Ack timeouts to wait before the next pass: doubled by a pass that moved no ack.
        self._pass_backoff = 1
        self._acked_in_pass = False
        #: The resend pass under way: per boot, the last seq resent and the pass's end.
        self._resend_cursor: dict[str, int] | None = None
        self._resend_end: dict[str, int] = {}
        self._resend_tokens = 0.0
        self._resend_at_s = 0.0
        #: When a record was first published since the last ack (``None``: all heard of).
        self._unacked_since_s: float | None = None
        self._last_ack_s: float | None = None
        self._ack_outage = False
        #: Counters read by telemetry (written by this stream's threads only).
        self.published = 0
        self.resent = 0
        self.resend_passes = 0
        self.queue_drops = 0
        self.rejected = 0
        self._throttle = LogThrottle()
        self.spool_stats: SpoolStats = spool.stats()
        #: Lowest seq of the current boot still held, ``None`` when none.
        self.spool_first_seq: int | None = None
        self._boot: str | None = None

    def __repr__(self) -> str:
        return f"Stream({self.robot!r})"

    @property
    def connected(self) -> bool:
        """True once the session is open and everything is declared."""
        return self._connected.is_set()

    def wait_connected(self, timeout_s: float) -> bool:
        """Wait until connected; return whether it happened within ``timeout_s``."""
        return self._connected.wait(timeout_s)

    def start(self) -> Stream:
        """Start the connector, worker and model threads."""
        for name, target in (
            ("connector", self._connect_loop),
            ("worker", self._work_loop),
            ("models", self._model_loop),
        ):
            thread = threading.Thread(target=target, name=f"cvarl-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def close(self) -> None:
        """Stop the threads, flush the queue into the spool, close the session."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=10.0)
        stuck = [thread.name for thread in self._threads if thread.is_alive()]
        if stuck:
            logger.warning("%s: %s still running after 10 s; closing under it", self, stuck)
        self._threads.clear()
        session = self._session
        self._session = None
        self._connected.clear()
        if session is not None:
            for entity in reversed(self._declared):
                try:
                    entity.undeclare()
                except (RuntimeError, zenoh.ZError) as err:  # in use by a stuck thread
                    logger.warning("%s: undeclare failed: %s", self, err)
            self._declared.clear()
            self._refuse_waiting("the robot is stopping")  # the queryable is gone now
            session.close()

    def __enter__(self) -> Stream:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- called by the control loop: never blocks -----------------------------------------

    def submit_obs(self, boot: str, seq: int, payload: bytes) -> None:
        """Queue an encoded ObsAction for the spool and the network; never blocks."""
        self._offer(self._out, ("obs", (boot, seq, payload)))

    def submit_telemetry(self, payload: bytes) -> None:
        """Queue an encoded Telemetry for the network; never blocks."""
        self._offer(self._out, ("telemetry", payload))

    def publish_snapshot(self, payload: bytes) -> None:
        """Put an encoded Snapshot now (DROP: never blocks); dropped while not connected."""
        pub = self._snap_pub
        if pub is None or self._stop.is_set():
            return
        try:
            pub.put(payload)
        except zenoh.ZError as err:  # the session closing under the snapshot thread
            if self._throttle.due("snapshot"):
                logger.warning("%s: snapshot not sent: %s", self, err)

    def _offer(self, into: queue.Queue[Any], item: Any) -> None:
        """Put without blocking; a full queue drops the item and counts it."""
        try:
            into.put_nowait(item)
        except queue.Full:
            self.queue_drops += 1

    # -- threads --------------------------------------------------------------------------

    def _connect_loop(self) -> None:
        """Open the session and declare the robot's keys, retrying until it works or stop.

        The agent refuses an unusable Zenoh config at start; one that becomes unusable
        later (its file replaced) is logged and retried every ``retry_s``, so a fixed file
        reconnects the robot without a restart, while it goes on driving and spooling.
        """
        while not self._stop.is_set():
            session = None
            try:
                session = open_session(
                    self._zcfg,
                    stop=self._stop,
                    explain=lambda: explain_refusal(open_config(self._zcfg)),
                    explain_every_s=EXPLAIN_EVERY_S,
                )
                self._declare(session)
            except (ConfigError, zenoh.ZError) as err:
                if session is not None:
                    session.close()
                if self._stop.is_set():
                    return
                if self._throttle.due("connect"):
                    logger.error(
                        "%s: no Zenoh session: %s; trying again every %.1f s",
                        self,
                        err,
                        self._zcfg.retry_s,
                    )
                self._stop.wait(self._zcfg.retry_s)
                continue
            self._session = session
            self._connected.set()
            logger.info("%s: zenoh session open (%s)", self, self._zcfg.mode)
            return

    def _declare(self, session: zenoh.Session) -> None:
        k, rid = self.keys, self.robot
        self._obs_pub = session.declare_publisher(
            k.obs(rid), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._tel_pub = session.declare_publisher(
            k.telemetry(rid), congestion_control=zenoh.CongestionControl.DROP
        )
        self._snap_pub = session.declare_publisher(
            k.snapshot(rid), congestion_control=zenoh.CongestionControl.DROP
        )
        self._declared = [
            self._obs_pub,
            self._tel_pub,
            self._snap_pub,
            session.declare_subscriber(k.ack(rid), self._on_ack),
            session.declare_queryable(k.model(rid), self._on_query),
            session.declare_subscriber(k.referee(rid), self._on_referee),
            # last: whoever sees the token through the router is routed to the rest
            session.liveliness().declare_token(k.alive(rid)),
        ]

    def _on_ack(self, sample: zenoh.Sample) -> None:
        self._offer(self._out, ("ack", sample.payload.to_bytes()))

    def _on_referee(self, sample: zenoh.Sample) -> None:
        self._offer(self._events, sample.payload.to_bytes())

    def take_events(self) -> list[RefereeEvent]:
        """Return the referee events received since the last call (bad ones counted)."""
        events = []
        while True:
            try:
                payload = self._events.get_nowait()
            except queue.Empty:
                return events
            try:
                event = decode(payload, RefereeEvent)
            except SchemaError as err:
                self.rejected += 1
                if self._throttle.due("referee"):
                    logger.warning(
                        "%s: rejected referee event: %s (%d rejected so far)",
                        self,
                        err,
                        self.rejected,
                    )
                continue
            if event.robot == self.robot:
                events.append(event)

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            self._queries.put_nowait(query)
        except queue.Full:
            self.queue_drops += 1
            with query:
                self._refuse(query, f"busy: {_QUERIES_MAX} model queries already waiting")

    def _model_loop(self) -> None:
        while not self._stop.is_set():
            try:
                query = self._queries.get(timeout=0.2)
            except queue.Empty:
                continue
            with query:
                self._serve(query)

    def _serve(self, query: zenoh.Query) -> None:
        """Answer one model query with its ModelReply, or an error reply if handling fails."""
        payload = query.payload
        try:
            reply = encode(
                self.models.handle_payload(b"" if payload is None else payload.to_bytes())
            )
        except Exception as err:  # a query must never end the thread serving them
            self.rejected += 1
            logger.exception("%s: model query failed", self)
            self._send(query, error=f"{self.robot}: model query failed: {show(err)}")
            return
        self._send(query, reply)

    def _refuse(self, query: zenoh.Query, why: str) -> None:
        """Give a query that will not be served an error reply saying why, and log it."""
        if self._throttle.due(f"refuse {why}"):
            logger.warning(
                "%s: model query not served: %s (%d queue drops so far)",
                self,
                why,
                self.queue_drops,
            )
        self._send(query, error=f"{self.robot}: model query not served: {why}; ask again")

    def _send(self, query: zenoh.Query, reply: bytes = b"", *, error: str = "") -> None:
        """Send a query's one reply (``error``: an error reply); log why if it cannot go."""
        try:
            if error:
                query.reply_err(error.encode())
            else:
                query.reply(self.keys.model(self.robot), reply)
        except Exception as err:  # the session closed under it, or Zenoh refused the reply
            what = "error reply" if error else "reply"
            logger.error(
                "%s: could not send the %s to a model query on %s: %s",
                self,
                what,
                query.key_expr,
                err,
            )

    def _refuse_waiting(self, why: str) -> None:
        """Refuse every query still queued (the stream is closing)."""
        while True:
            try:
                query = self._queries.get_nowait()
            except queue.Empty:
                return
            with query:
                self._refuse(query, why)

    def _work_loop(self) -> None:
        next_sync_s = time.monotonic() + _SYNC_INTERVAL_S
        while True:
            try:
                kind, item = self._out.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    break
                kind, item = "", None
            stopping = self._stop.is_set()  # then only spool what is queued, and fast
            if kind == "obs":
                self._obs(*item, publish=not stopping)
            elif kind == "telemetry":
                if self._tel_pub is not None and not stopping:
                    self._tel_pub.put(item)
            elif kind == "ack":
                self._ack(item)
            now = time.monotonic()
            if not stopping:
                self._resend(now)
                self._watch_acks(now)
            if now >= next_sync_s:
                self.spool.sync()
                next_sync_s = now + _SYNC_INTERVAL_S
                self._refresh_stats()
        self.spool.sync()
        self._refresh_stats()

    def _refresh_stats(self) -> None:
        self.spool_stats = self.spool.stats()
        if self._boot is not None:
            self.spool_first_seq = self.spool.first_seq(self._boot)

    def _obs(self, boot: str, seq: int, payload: bytes, *, publish: bool = True) -> None:
        self._boot = boot
        self.spool.append(boot, seq, payload)
        if publish and self._obs_pub is not None:
            self._obs_pub.put(payload)
            self.published += 1
            if self._unacked_since_s is None:
                self._unacked_since_s = time.monotonic()

    def _ack(self, payload: bytes) -> None:
        try:
            ack = decode(payload, Ack)
        except SchemaError as err:
            self.rejected += 1
            if self._throttle.due("ack"):
                logger.warning(
                    "%s: rejected ack: %s (%d rejected so far)", self, err, self.rejected
                )
            return
        if ack.robot != self.robot:
            self.rejected += 1
            if self._throttle.due("ack"):
                logger.warning(
                    "%s: ack for robot %r ignored (%d rejected so far)",
                    self,
                    ack.robot,
                    self.rejected,
                )
            return
        self._heard_ack(time.monotonic())
        if ack.seq > self.spool.acked(ack.boot):
            self.spool.ack(ack.boot, ack.seq)
            self._ack_progress_s[ack.boot] = time.monotonic()
            self._acked_in_pass, self._pass_backoff = True, 1
            self._refresh_stats()

    def ack_wait_s(self, now_s: float) -> float:
        """Seconds since a record was published with no ack heard since (0 when none)."""
        since = self._unacked_since_s
        return 0.0 if since is None else max(now_s - since, 0.0)

    def _heard_ack(self, now_s: float) -> None:
        if self._ack_outage:
            logger.info(
                "%s: acks resumed after %.1f s without one",
                self,
                now_s - (self._last_ack_s or self._started_s),
            )
            self._ack_outage = False
        self._last_ack_s, self._unacked_since_s = now_s, None

    def _watch_acks(self, now_s: float) -> None:
        """Warn once per outage when no ack has come for ``ack_warn_after_s``."""
        if self._ack_outage or self.ack_wait_s(now_s) < self._scfg.ack_warn_after_s:
            return
        self._ack_outage = True
        logger.warning(
            "%s: no ack for %.0f s while streaming (%d records held); is the trainer "
            "running and connected? If it is, the router's access control is dropping "
            "this robot's puts: check that its certificate names robot-%s (not another "
            "robot's) and that zenoh.prefix %r is the trainer's",
            self,
            self.ack_wait_s(now_s),
            self.spool_stats.records,
            self.robot,
            self._zcfg.prefix,
        )

    def _timed_out_boots(self, now_s: float) -> dict[str, int]:
        """Return, per boot holding unacked records past the ack timeout, its newest seq."""
        timeout_s = self._scfg.resend_after_s
        return {
            boot: last
            for boot, last in self.spool.last_seqs().items()
            if last > self.spool.acked(boot)
            and now_s - self._ack_progress_s.get(boot, self._started_s) >= timeout_s
        }

    def _resend(self, now_s: float) -> None:
        """Start a resend pass when the ack timed out; send what the rate allows now."""
        pub = self._obs_pub
        if pub is None:
            return
        if self._resend_cursor is None:
            if now_s < self._next_pass_s or not pub.matching_status.matching:
                return
            timed_out = self._timed_out_boots(now_s)
            if not timed_out:
                return
            self._resend_cursor, self._resend_end = {}, timed_out
            self._acked_in_pass = False
            self._resend_tokens, self._resend_at_s = 0.0, now_s
            self.resend_passes += 1
            logger.info(
                "%s: no ack progress for %.1f s on boot(s) %s; resending",
                self,
                self._scfg.resend_after_s,
                ", ".join(sorted(timed_out)),
            )
        rate = self._scfg.resend_max_hz
        elapsed = now_s - self._resend_at_s
        self._resend_tokens = min(self._resend_tokens + elapsed * rate, rate * _RESEND_BURST_S)
        self._resend_at_s = now_s
        budget = int(self._resend_tokens)
        if budget < 1:
            return
        sent, done = 0, False
        pending = self.spool.pending(
            limit=budget, after=self._resend_cursor, boots=self._resend_end
        )
        for boot, seq, payload in pending:
            if seq > self._resend_end.get(boot, -1):
                done = True  # newer than the pass: everything after it is too
                break
            pub.put(mark_resend(payload))
            self._resend_cursor[boot] = seq
            sent += 1
        done = done or sent < budget
        self._resend_tokens -= sent
        self.resent += sent
        if done:
            self._resend_cursor = None
            if not self._acked_in_pass:
                self._pass_backoff = min(self._pass_backoff * 2, _PASS_BACKOFF_MAX)
            self._next_pass_s = now_s + self._scfg.resend_after_s * self._pass_backoff
