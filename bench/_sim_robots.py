"""Simulated robots for the trainer ingest benchmark: a publisher process and its streams.

Each robot publishes one ObsAction per 1/30 s on its own key, as the onboard stream does
(BLOCK congestion control), listens to its acks and resends from its last ack after a 2 s
ack timeout, marked as resends. :func:`publish_fleet` runs a share of the fleet in one
process (one Zenoh session), so that the benchmark can spread the robots over several
processes and the figures measure the trainer rather than one Python process publishing for
everyone. Used by ``bench/trainer_ingest.py``.
"""

from __future__ import annotations

import json
import math
import secrets
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

import numpy as np
import zenoh

from cvarl.shared.keys import Keys
from cvarl.shared.messages import Ack, ObjectFeatures, ObsAction, decode, encode, mark_resend

KEYS = Keys()
HZ = 30.0
ACK_TIMEOUT_S = 2.0
#: How long the robots wait for their last acks after the run (a loaded machine is slow).
DRAIN_TIMEOUT_S = 120.0
#: This process's boot token: a new boot per run, as a restarted robot has.
BOOT = secrets.token_hex(4)


def client_config(endpoint: str) -> zenoh.Config:
    """A client session of the router, scouting off."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def open_session(endpoint: str, timeout_s: float = 60.0) -> zenoh.Session:
    """Open a client session, retrying while the router starts."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(client_config(endpoint))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


class Robot:
    """One simulated robot's stream: publish, track acks, resend after the ack timeout."""

    def __init__(self, session: zenoh.Session, name: str) -> None:
        self.name = name
        self.boot = f"bench{name}-{BOOT}"
        self.pub = session.declare_publisher(
            KEYS.obs(name), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.sub = session.declare_subscriber(KEYS.ack(name), self._on_ack)
        self.sent_s: list[float] = []
        self.payloads: list[bytes] = []
        self.acked = -1
        self.lags_s: list[float] = []
        self.resent = 0
        self._last_progress_s = time.monotonic()
        self._lock = threading.Lock()

    def _on_ack(self, sample: zenoh.Sample) -> None:
        ack = decode(sample.payload.to_bytes(), Ack)
        now = time.monotonic()
        with self._lock:
            if ack.boot != self.boot or ack.seq <= self.acked:
                return
            for seq in range(self.acked + 1, ack.seq + 1):
                self.lags_s.append(now - self.sent_s[seq])
            self.acked = ack.seq
            self._last_progress_s = now

    def publish(self) -> None:
        """Publish the next record."""
        seq = len(self.payloads)
        message = ObsAction(
            robot=self.name,
            boot=self.boot,
            seq=seq,
            t_s=seq / HZ,
            action=seq // 10 % 7,
            u=(1.0, 0.0),
            mode="explore",
            objects={
                "ball": ObjectFeatures(kind="ball", y=(320.0 + seq % 50, 240.0)),
                "goal": ObjectFeatures(kind="goal", y=None),
            },
        )
        payload = encode(message)
        with self._lock:
            now = time.monotonic()
            if not self.payloads:
                self._last_progress_s = now  # the ack timeout runs from the first record
            self.payloads.append(payload)
            self.sent_s.append(now)
        self.pub.put(payload)

    def maybe_resend(self, now_s: float, until_s: float = math.inf) -> None:
        """Resend every unacked record, marked, when the ack has stalled for the timeout.

        Args:
            now_s: The time now (monotonic).
            until_s: Stop resending at this time (a put can block for seconds under load).
        """
        with self._lock:
            stalled = now_s - self._last_progress_s >= ACK_TIMEOUT_S
            pending = list(range(self.acked + 1, len(self.payloads)))
            if not stalled or not pending:
                return
            self._last_progress_s = now_s
        for seq in pending:
            if time.monotonic() >= until_s:
                return
            self.pub.put(mark_resend(self.payloads[seq]))
            self.resent += 1

    @property
    def done(self) -> bool:
        """Whether every record published so far is acked."""
        return self.acked == len(self.payloads) - 1


@dataclass(frozen=True)
class FleetResult:
    """What one publisher process measured.

    Attributes:
        produced: Records published (resends not counted).
        resent: Resent records.
        unacked: Robots whose last record was not acked within the drain timeout.
        lags_ms: Ack lag of every acked record, ms.
        lateness_ms: How late each 30 Hz tick of the send loop started, ms.
    """

    produced: int
    resent: int
    unacked: int
    lags_ms: np.ndarray
    lateness_ms: np.ndarray


def run_fleet(robots: list[Robot], start_s: float, seconds: float) -> np.ndarray:
    """Publish for every robot once a tick from ``start_s`` for ``seconds``.

    Returns:
        How late each tick started, seconds (the send loop's jitter).
    """
    time.sleep(max(start_s - time.monotonic(), 0.0))
    lateness: list[float] = []
    tick = start_s
    end_s = start_s + seconds
    while tick < end_s:
        lateness.append(time.monotonic() - tick)
        for robot in robots:
            robot.publish()
        now = time.monotonic()
        for robot in robots:
            robot.maybe_resend(now)
        tick += 1.0 / HZ
        time.sleep(max(tick - time.monotonic(), 0.0))
    return np.asarray(lateness)


def drain(robots: list[Robot], timeout_s: float = DRAIN_TIMEOUT_S) -> None:
    """Resend on the ack timeout until every robot's last record is acked or time is up."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not all(r.done for r in robots):
        now = time.monotonic()
        for robot in robots:
            robot.maybe_resend(now, until_s=deadline)
        time.sleep(0.1)


def publish_fleet(endpoint: str, names: list[str], seconds: float, conn: Connection) -> None:
    """One publisher process: declare the robots, wait for the start, publish, drain.

    Args:
        endpoint: The router's endpoint.
        names: This process's robots.
        seconds: How long to publish.
        conn: The parent's end of a pipe: this process sends ``"ready"`` once its robots
            are declared, receives the monotonic start time, and sends its
            :class:`FleetResult` at the end.
    """
    with open_session(endpoint) as session:
        robots = [Robot(session, name) for name in names]
        conn.send("ready")
        lateness = run_fleet(robots, conn.recv(), seconds)
        drain(robots)
        lags = [np.asarray(r.lags_s) for r in robots]
        conn.send(
            FleetResult(
                produced=sum(len(r.payloads) for r in robots),
                resent=sum(r.resent for r in robots),
                unacked=sum(not r.done for r in robots),
                lags_ms=np.concatenate(lags) * 1000 if lags else np.zeros(0),
                lateness_ms=lateness * 1000,
            )
        )
