"""Network- and trainer-side faults: no sample lost, and how long until data flows again.

Each fault has a full form (``slow``, run by ``make reliability``) over real processes on
loopback: ``cvarl router``, ``cvarl trainer`` and ``cvarl onboard`` agents, each agent with
an MCU emulator on a pty and a folder camera at 30 Hz (tests/faults/harness.py). Most also
have a quick form for ``make test`` over this process's parts (a router session, the
robot's :class:`Stream` fed fast, the trainer's ingest), checked the same way.

Each records, per fault:

- samples produced vs stored exactly once: per boot, every seq the robot produced (its
  own count: the agent's ``stopped after N frames``, or after a power cut what its spool
  holds) is in the trainer's store once, or was dropped by a full spool and counted lost
  by both sides, and nothing else is stored;
- time to reconnect: from the fault healed (router port open, proxy restored, process
  started) to the first sample stored after it;
- the control-loop deadline misses of the agents that ran (their telemetry).
"""

from __future__ import annotations

import random
import statistics
import time
from dataclasses import dataclass, field
from typing import Any

import pytest
from harness import (
    Account,
    Harness,
    account,
    boots,
    caught_up,
    duplicates,
    stored_seqs,
    wait_first_stored,
    wait_for,
    wait_settled,
)
from reliability import FULL, SCALES, record
from tcp_proxy import TcpProxy

from cvarl.offboard.trainer.store import Store

pytestmark = [pytest.mark.zenoh]

#: Deadline misses allowed: a share of the frames run (a loaded 2-core machine), plus a few
#: per boot (its first steps, while the process is still warming up).
MISS_SHARE = 0.02
MISS_PER_BOOT = 5


@pytest.fixture
def harness(tmp_path):
    """Processes and parts of one test, all stopped at its end."""
    parts = Harness(tmp_path)
    try:
        yield parts
    finally:
        parts.close()


def proxy_to(harness, port):
    """A started TCP proxy to the router's port, closed with the harness."""
    proxy = TcpProxy(("127.0.0.1", port)).start()
    harness.on_close(proxy.close)
    return proxy


def check_accounts(promise, rows: list[Account], scale, *, lost_allowed=False):
    """Record and assert produced vs stored once over every boot."""
    produced = sum(r.produced for r in rows)
    stored = sum(r.stored for r in rows)
    lost = sum(r.lost for r in rows)
    exact = all(r.exact for r in rows) and (lost_allowed or lost == 0)
    limit = "= produced - counted lost" if lost_allowed else "= produced"
    record(
        promise,
        "samples produced / stored once",
        f"{produced} / {stored}",
        limit=limit,
        ok=exact,
        scale=scale,
    )
    assert exact, rows
    assert produced > 0
    return produced, stored, lost


def check_reconnects(promise, times_s, limit_s, scale, what="healed to first sample stored"):
    """Record and assert the median and max of reconnect times."""
    assert times_s, "no reconnect measured"
    median, worst = statistics.median(times_s), max(times_s)
    ok = worst <= limit_s
    record(
        promise,
        f"{what}, median / max of {len(times_s)}",
        f"{median:.2f} / {worst:.2f}",
        unit="s",
        limit=f"<= {limit_s:g}",
        ok=ok,
        scale=scale,
    )
    assert ok, times_s
    return median, worst


def check_deadlines(promise, watch, robots, scale):
    """Record and assert the agents' control-loop deadline misses (their last telemetry)."""
    reports = [t for robot in robots for t in watch.of(robot.id)]
    assert reports, "no telemetry heard"
    frames = sum(t.frames for t in reports)
    missed = sum(t.missed_deadlines for t in reports)
    p99 = max(t.loop_ms_p99 for t in reports)
    ok = missed <= MISS_SHARE * frames + MISS_PER_BOOT * len(reports)
    record(
        promise,
        "control-loop deadline misses / frames",
        f"{missed} / {frames}",
        limit=f"<= {MISS_SHARE:.0%} of frames + {MISS_PER_BOOT} per boot",
        ok=ok,
        scale=scale,
    )
    record(promise, "control-loop step p99 (worst boot)", round(p99, 2), unit="ms", scale=scale)
    assert ok, reports
    return missed, frames


def wait_caught_up(trainer, ids, watch=None, timeout_s=120.0):
    """Wait until every robot has resent what it held.

    With ``watch``, a robot has caught up when the trainer's ack is close to the frames its
    newest boot reports; without, when it is close to the newest seq stored.
    """
    for robot_id in ids:

        def done(r=robot_id):
            newest = boots(trainer.db, r)
            frames = watch.frames(r, newest[-1]) if watch is not None and newest else None
            return caught_up(trainer.db, r, frames)

        assert wait_for(done, timeout_s, every_s=0.1), f"{robot_id}: not caught up"


def stop_agents(robots, trainer, watch):
    """Once caught up, SIGTERM the agents and let the trainer store all they sent.

    Returns:
        Their accounts.
    """
    wait_caught_up(trainer, [robot.id for robot in robots], watch)
    for robot in robots:
        robot.stop()
    wait_settled(trainer.count, quiet_s=2.0, timeout_s=60.0)
    rows = []
    for robot in robots:
        (boot,) = boots(trainer.db, robot.id)
        rows += account(trainer.db, robot.id, {boot: robot.runs[-1]})
    return rows


def drain(fast, trainer):
    """Stop the in-process robot, wait until all it made is acked; return its account."""
    fast.pause()
    assert wait_for(fast.drained, 180.0), f"spool still holds {fast.stream.spool_stats}"
    return account(trainer.db, fast.robot, {fast.boot: fast.seq})


@pytest.mark.timeout(900)
@pytest.mark.parametrize("scale", SCALES)
def test_trainer_sigkilled_during_ingest_stores_every_sample_once(scale, harness):
    """The trainer SIGKILLed at random moments while it ingests, restarted each time."""
    promise = "no sample lost: trainer SIGKILLed during ingest, restarted"
    rng = random.Random(22)
    if scale.quick:
        router = harness.inprocess_router()
    else:
        router = harness.router()
        router.start()
    trainer = harness.trainer(router.endpoint)
    ids = () if scale.quick else ("r1", "r2")
    robots = [harness.robot(r, router.endpoint, trainer) for r in ids]
    watch = None if scale.quick else harness.watch(router.endpoint)
    for robot in robots:
        robot.start()
    resend = scale.pick({}, {"resend_after_s": 2.0, "resend_max_hz": 1000})
    fast = harness.stream_robot("s1", router.endpoint, segment_records=200, **resend)
    fast.run(scale.pick(500, 100))
    trainer.start()
    assert wait_first_stored(trainer.count, 0, 90.0), "the trainer never stored"
    restarts = []
    for _ in range(scale.pick(1, 10)):
        time.sleep(rng.uniform(0.2, scale.pick(1.0, 3.0)))  # a random moment of the ingest
        trainer.kill()
        time.sleep(rng.uniform(0.2, scale.pick(0.5, 2.0)))  # streaming while it is down
        before = trainer.count()
        started = trainer.start()
        stored_at = wait_first_stored(trainer.count, before, 90.0)
        assert stored_at, f"restarted trainer stored nothing: {trainer.proc.log()[-2000:]!r}"
        restarts.append(stored_at - started)
    rows = drain(fast, trainer) + stop_agents(robots, trainer, watch)
    trainer.stop()
    check_accounts(promise, rows, scale)
    check_reconnects(promise, restarts, 30.0, scale, "restart (CLI start-up too) to first stored")
    stored = sum(r.stored for r in rows)
    again = f"{duplicates(trainer.db)} / {stored}"
    record(promise, "records received again (resent) / stored", again, scale=scale)
    with Store(trainer.db) as store:
        assert store.acks()[("s1", "b1")] == fast.seq - 1
        assert store.integrity_check() == "ok"
    if watch is not None:
        check_deadlines(promise, watch, robots, scale)


@dataclass
class Fleet:
    """The parts a fault test streams through (see :func:`start_fleet`)."""

    router: Any
    trainer: Any
    ids: tuple[str, ...]
    proxies: list[TcpProxy]
    robots: list[Any] = field(default_factory=list)
    fast: Any = None
    watch: Any = None

    def count(self, robot):
        """Samples of one robot stored."""
        return self.trainer.count(robot)

    def finish(self):
        """Stop producing; return every boot's account once the trainer has it all."""
        if self.fast is not None:
            return drain(self.fast, self.trainer)
        return stop_agents(self.robots, self.trainer, self.watch)

    def check_deadlines(self, promise, scale):
        """The agents' deadline misses (none run in the quick form)."""
        if self.watch is not None:
            check_deadlines(promise, self.watch, self.robots, scale)


def start_fleet(harness, scale, *, proxied=False, rate_hz=300, ids=("r1", "r2"), **spool):
    """Start streaming; return once every robot has a sample stored.

    Quick: this process's router session, ingest and one fast robot stream (``s1`` at
    ``rate_hz``). Full: ``cvarl router``, ``cvarl trainer`` and an agent per id. With
    ``proxied``, each robot reaches the router through a TCP proxy of its own.
    """
    if scale.quick:
        router, ids = harness.inprocess_router(), ("s1",)
        trainer = harness.ingest(router.endpoint)
    else:
        router = harness.router()
        router.start()
        trainer = harness.trainer(router.endpoint)
        trainer.start()
    proxies = [proxy_to(harness, router.port) for _ in ids] if proxied else []
    endpoints = [p.endpoint for p in proxies] or [router.endpoint] * len(ids)
    fleet = Fleet(router, trainer, ids, proxies)
    if scale.quick:
        fleet.fast = harness.stream_robot("s1", endpoints[0], **spool)
        fleet.fast.run(rate_hz)
    else:
        fleet.robots = [
            harness.robot(r, e, trainer, **spool) for r, e in zip(ids, endpoints, strict=True)
        ]
        for robot in fleet.robots:
            robot.start()
        fleet.watch = harness.watch(router.endpoint)
    for robot_id in ids:
        stored = wait_first_stored(lambda r=robot_id: fleet.count(r), 0, 90.0)
        assert stored, f"{robot_id}: nothing stored"
    return fleet


def outages(fleet, rng, times, down_s, *, fail, heal):
    """Stream a while, ``fail()``, stay down ``down_s`` (a random span), ``heal()``; repeat.

    Args:
        fleet: The parts streaming.
        rng: Draws how long to stream before each fault and how long it lasts.
        times: Outages.
        down_s: (shortest, longest) outage.
        fail: Starts the fault.
        heal: Ends it; returns the moment it did (monotonic).

    Returns:
        Per outage and robot, the time from the heal to its first sample stored after it.
        Each outage starts once every robot has caught up with the last.
    """
    heals = []
    for _ in range(times):
        wait_caught_up(fleet.trainer, fleet.ids, fleet.watch)
        time.sleep(rng.uniform(0.5, 2.0))
        fail()
        time.sleep(rng.uniform(*down_s))
        before = {r: wait_settled(lambda r=r: fleet.count(r), 0.3, 30.0) for r in fleet.ids}
        healed = heal()
        for robot_id in fleet.ids:
            stored_at = wait_first_stored(lambda r=robot_id: fleet.count(r), before[robot_id], 60.0)
            assert stored_at, f"{robot_id}: nothing stored after the fault was healed"
            heals.append(stored_at - healed)
    return heals


@pytest.mark.timeout(600)
@pytest.mark.parametrize("scale", SCALES)
def test_router_restarted_while_robots_stream(scale, harness):
    """The router stopped and started again on its port while robots stream."""
    promise = "no sample lost: router restarted while robots stream"
    fleet = start_fleet(harness, scale)
    router = fleet.router
    heals = outages(
        fleet, random.Random(7), scale.pick(1, 4), (0.5, 2.0), fail=router.stop, heal=router.start
    )
    check_accounts(promise, fleet.finish(), scale)
    check_reconnects(promise, heals, 15.0, scale, "router up to first sample stored")
    fleet.check_deadlines(promise, scale)


@pytest.mark.timeout(600)
@pytest.mark.parametrize("scale", SCALES)
def test_robot_session_cut_and_restored(scale, harness):
    """Each robot's TCP link to the router dropped (a proxy cuts it), then restored."""
    promise = "no sample lost: a robot's Zenoh session cut and restored"
    fleet = start_fleet(harness, scale, proxied=True)

    def cut():
        for proxy in fleet.proxies:
            proxy.cut()

    def restore():
        for proxy in fleet.proxies:
            proxy.restore()
        return time.monotonic()

    down_s = (1.0, scale.pick(1.5, 4.0))
    heals = outages(fleet, random.Random(3), scale.pick(1, 5), down_s, fail=cut, heal=restore)
    check_accounts(promise, fleet.finish(), scale)
    check_reconnects(promise, heals, 15.0, scale, "link restored to first sample stored")
    fleet.check_deadlines(promise, scale)


@pytest.mark.timeout(600)
@pytest.mark.parametrize("scale", SCALES)
def test_full_spool_drops_oldest_counted_on_both_sides(scale, harness):
    """An outage longer than the spool's cap: the oldest segments go, counted as lost."""
    promise = "a full spool drops only its oldest segments, counted by robot and trainer"
    spool = scale.pick(
        {"segment_records": 50, "max_bytes": 50 * 200 * 8},  # 0.8 s at 500 Hz
        {"segment_records": 30, "max_bytes": 25_000},  # about 3 s at 30 Hz
    )
    fleet = start_fleet(harness, scale, proxied=True, rate_hz=500, ids=("r1",), **spool)
    (robot_id,), (proxy,) = fleet.ids, fleet.proxies
    time.sleep(1.0)
    proxy.cut()
    time.sleep(scale.pick(2.0, 12.0))
    before = fleet.count(robot_id)
    proxy.restore()
    healed = time.monotonic()
    stored_at = wait_first_stored(lambda: fleet.count(robot_id), before, 60.0)
    assert stored_at, "nothing stored after the link came back"
    (row,) = fleet.finish()
    if fleet.fast is not None:
        dropped = fleet.fast.stream.spool_stats.dropped_records
    else:
        dropped = fleet.robots[0].dropped_records()
    check_accounts(promise, [row], scale, lost_allowed=True)
    ok = 0 < row.lost <= dropped
    record(
        promise,
        "seqs dropped by the full spool: robot counted / trainer counted lost",
        f"{dropped} / {row.lost}",
        limit="0 < lost <= dropped",
        ok=ok,
        scale=scale,
    )
    assert ok, (dropped, row)
    check_reconnects(promise, [stored_at - healed], 15.0, scale, "link restored to first stored")
    fleet.check_deadlines(promise, scale)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_power_loss_old_boot_resent_after_restart(harness):
    """The agent SIGKILLed while its link is down, restarted: its old boot's spool is resent.

    Before each cut the robot has caught up, so what the old boot still holds is what it
    produced while its link was down; its count is what the spool holds once it is dead
    (and never less than its last telemetry's ``frames``).
    """
    promise = "no sample lost: robot power cut (agent SIGKILLed) and restarted"
    router = harness.router()
    router.start()
    trainer = harness.trainer(router.endpoint)
    trainer.start()
    proxy = proxy_to(harness, router.port)
    # an ack timeout well above the agent's start-up: a pass at connect would hide the fault
    robot = harness.robot("r1", proxy.endpoint, trainer, resend_after_s=4.0, resend_max_hz=300.0)
    watch = harness.watch(router.endpoint)
    produced: dict[str, int] = {}
    restarts, resent = [], []
    robot.start()
    assert wait_first_stored(lambda: trainer.count("r1"), 0, 90.0), "nothing stored"
    for _ in range(3):
        wait_caught_up(trainer, ["r1"], watch)
        boot = boots(trainer.db, "r1")[-1]
        proxy.cut()
        time.sleep(2.0)  # records held unacked in the spool
        robot.kill()
        proxy.restore()
        seqs = stored_seqs(trainer.db, "r1").get(boot, [])
        produced[boot] = max(robot.spooled().get(boot, -1), seqs[-1] if seqs else -1) + 1
        heard = [t.frames for t in watch.of("r1") if t.boot == boot]
        assert max(heard, default=0) <= produced[boot], "telemetry counted frames now gone"
        started = robot.start().started_s
        booted = wait_first_stored(lambda: len(boots(trainer.db, "r1")), len(produced), 90.0)
        assert booted, "the restarted agent stored nothing"
        restarts.append(booted - started)

        def old_boot_stored(boot=boot):
            return len(stored_seqs(trainer.db, "r1").get(boot, [])) >= produced[boot]

        if wait_for(old_boot_stored, 20.0, every_s=0.1):
            resent.append(time.monotonic() - started)
    wait_caught_up(trainer, ["r1"], watch)
    robot.stop()
    wait_settled(lambda: trainer.count("r1"), quiet_s=2.0, timeout_s=60.0)
    produced[boots(trainer.db, "r1")[-1]] = robot.runs[-1]
    check_reconnects(promise, restarts, 30.0, FULL, "agent restart to first sample stored")
    check_deadlines(promise, watch, [robot], FULL)
    ok = len(resent) == len(restarts)
    record(
        promise,
        "restarts after which the old boot was all stored within 20 s",
        f"{len(resent)} / {len(restarts)}",
        limit="= restarts",
        ok=ok,
        scale=FULL,
    )
    check_accounts(promise, account(trainer.db, "r1", produced), FULL)
    assert ok, resent
    check_reconnects(promise, resent, 30.0, FULL, "agent restart to old boot all stored")
