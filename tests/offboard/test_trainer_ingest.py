import math
import random
import sqlite3
import threading
import time

import msgpack
import pytest
import zenoh
from trainer_helpers import obs, wait
from zenoh_helpers import zconf

from cvarl.offboard.trainer.ingest import Ingest, IngestConfig
from cvarl.offboard.trainer.store import Store
from cvarl.onboard.config import SpoolConfig
from cvarl.onboard.models import ModelManager, ModelStore
from cvarl.onboard.spool import Spool
from cvarl.onboard.stream import Stream
from cvarl.shared.keys import Keys
from cvarl.shared.messages import Ack, ObsAction, decode, encode
from cvarl.shared.zenoh_config import ZenohConfig

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(90)]
KEYS = Keys()


class AckLog:
    """Every ack the trainer sends for r1, in arrival order."""

    def __init__(self, session):
        self.seqs = []
        self.sub = session.declare_subscriber(KEYS.ack("r1"), self._on)

    def _on(self, sample):
        self.seqs.append(decode(sample.payload.to_bytes(), Ack).seq)


@pytest.fixture
def trainer(router, tmp_path):
    with zenoh.open(zconf("client", connect=[router[0]])) as session:
        ingest = Ingest(
            session, tmp_path / "t.db", keys=KEYS, config=IngestConfig(ack_repeat_s=0.2)
        ).start()
        try:
            yield ingest
        finally:
            ingest.stop()


def test_repeated_reordered_records_stored_once_with_contiguous_durable_acks(
    trainer, client, tmp_path
):
    acks = AckLog(client)
    rng = random.Random(4)
    seqs = list(range(600)) + rng.sample(range(600), 300)
    rng.shuffle(seqs)
    pub = client.declare_publisher(KEYS.obs("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.5)
    for seq in seqs:
        pub.put(encode(obs(seq)))
    assert wait(lambda: acks.seqs and acks.seqs[-1] == 599, 20.0)
    assert acks.seqs == sorted(acks.seqs)  # acks only move forward
    counters = trainer.counters
    assert counters.stored["r1"] == 600 and counters.duplicates["r1"] == 300
    trainer.stop()
    with Store(tmp_path / "t.db") as store:
        assert store.sample_count("r1") == 600 and store.acks() == {("r1", "b1"): 599}
        assert store.integrity_check() == "ok"


BAD = {
    "not msgpack": b"\xc1\xff\x00garbage",
    "wrong version": msgpack.packb({"v": 99, "type": "obs"}),
    "missing field": msgpack.packb({"v": 1, "type": "obs", "robot": "r1", "boot": "b1"}),
    "wrong shape": msgpack.packb({**msgpack.unpackb(encode(obs(0))), "u": [1.0, 2.0, 3.0]}),
    "nan": msgpack.packb({**msgpack.unpackb(encode(obs(0))), "t_s": math.nan}),
    "another robot": encode(obs(0, robot="r2")),
    "10 MB": b"\x00" * (10 << 20),
}


def test_malformed_payloads_are_rejected_and_counted_while_good_ones_flow(
    trainer, client, tmp_path
):
    acks = AckLog(client)
    pub = client.declare_publisher(KEYS.obs("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.5)
    for seq in range(40):
        pub.put(encode(obs(seq)))
        pub.put(BAD[list(BAD)[seq % len(BAD)]])
    assert wait(lambda: acks.seqs and acks.seqs[-1] == 39, 20.0)
    counters = trainer.counters
    assert counters.stored["r1"] == 40
    assert counters.rejected["r1"] == 40
    assert set(counters.reasons) == {
        "not_msgpack",
        "unknown_version",
        "missing_field",
        "invalid",
        "not_finite",
        "wrong_robot",
        "too_large",
    }, dict(counters.reasons)
    assert sum(counters.reasons.values()) == 40
    with Store(tmp_path / "t.db") as store:  # counted in the store too, once per batch
        (row,) = store.robots()
        assert row["rejected"] == 40 and row["stored"] == 40


def test_a_record_the_store_fails_on_holds_back_no_other(trainer, client, tmp_path, monkeypatch):
    insert = Store._insert

    def failing_on_r2_seq_13(self, records, now_s):
        if any(r.robot == "r2" and r.seq == 13 for r in records):
            raise sqlite3.OperationalError("injected: the store fails on r2 seq 13")
        return insert(self, records, now_s)

    monkeypatch.setattr(Store, "_insert", failing_on_r2_seq_13)
    acks = AckLog(client)
    pubs = {
        robot: client.declare_publisher(
            KEYS.obs(robot), congestion_control=zenoh.CongestionControl.BLOCK
        )
        for robot in ("r1", "r2")
    }
    time.sleep(0.5)
    for seq in range(40):
        for robot, pub in pubs.items():
            pub.put(encode(obs(seq, robot=robot)))
    assert wait(lambda: acks.seqs and acks.seqs[-1] == 39, 20.0)
    assert wait(lambda: trainer.counters.stored["r2"] == 39, 10.0)
    assert trainer.counters.reasons == {"unstorable": 1}
    assert trainer.counters.rejected == {"r2": 1}
    assert trainer.counters.received == {"r1": 40, "r2": 40}  # each decoded and counted once
    trainer.stop()
    with Store(tmp_path / "t.db") as store:
        # r2's ack stops below the record it could not store; r2 resends from there.
        assert store.acks() == {("r1", "b1"): 39, ("r2", "b1"): 12}
        assert store.sample_count("r1") == 40 and store.sample_count("r2") == 39


def test_stop_drains_the_backlog_for_drain_s_only_and_the_rest_is_resent(
    router, client, tmp_path, monkeypatch, caplog
):
    insert = Store._insert

    def slow(self, records, now_s):  # a store far behind the fleet: a backlog builds
        time.sleep(0.3)
        return insert(self, records, now_s)

    monkeypatch.setattr(Store, "_insert", slow)
    config = IngestConfig(batch_max=100, drain_s=1.0)
    pub = client.declare_publisher(KEYS.obs("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
    with zenoh.open(zconf("client", connect=[router[0]])) as session:
        ingest = Ingest(session, tmp_path / "t.db", keys=KEYS, config=config).start()
        time.sleep(0.5)
        for seq in range(3000):
            pub.put(encode(obs(seq)))
        assert wait(lambda: ingest.backlog() > 1000, 10.0)
        started = time.monotonic()
        ingest.stop()
        took = time.monotonic() - started
    assert took < 1.0 + 2.0, took  # drain_s, the batch in hand, and the thread's exit
    assert "payloads unstored after 1 s of draining" in caplog.text
    with Store(tmp_path / "t.db") as store:
        stored = store.sample_count("r1")
        assert 0 < stored < 3000 and store.acks() == {("r1", "b1"): stored - 1}
        assert store.integrity_check() == "ok"


def _stream(tmp_path, keys, endpoint, **spool):
    store = ModelStore(tmp_path / "models", robot="r1", public_key=keys[1]).open()
    return Stream(
        robot="r1",
        zenoh_cfg=ZenohConfig(connect=(endpoint,), retry_s=0.2),
        spool_cfg=SpoolConfig(**spool),
        spool=Spool(tmp_path / "spool", segment_records=100).open(),
        models=ModelManager(store),
    )


def test_the_agent_resends_after_an_outage_and_stops_once_acked(router, keys, tmp_path):
    with _stream(tmp_path, keys, router[0], resend_after_s=0.3, resend_max_hz=2000) as stream:
        assert stream.wait_connected(10.0)
        for seq in range(300):  # the trainer is down: nothing acks
            stream.submit_obs("b1", seq, encode(obs(seq)))
        assert wait(lambda: stream.spool_stats.records == 300, 10.0)
        with zenoh.open(zconf("client", connect=[router[0]])) as session:
            ingest = Ingest(session, tmp_path / "t.db", keys=KEYS).start()
            try:
                assert wait(lambda: stream.spool_stats.records == 0, 20.0)
                assert ingest.counters.stored["r1"] == 300
                assert ingest.counters.resends["r1"] >= 300
                resent = stream.resent
                for seq in range(300, 400):
                    stream.submit_obs("b1", seq, encode(obs(seq)))
                    time.sleep(0.005)
                assert wait(lambda: stream.spool_stats.records == 0, 10.0)
                time.sleep(1.0)  # three ack timeouts: acked records are never sent again
                assert stream.resent == resent
                assert ingest.counters.stored["r1"] == 400
            finally:
                ingest.stop()


def test_without_acks_one_robot_at_30_hz_resends_at_most_the_configured_rate(
    router, keys, client, tmp_path
):
    got = {"live": 0, "resend": 0}
    lock = threading.Lock()

    def count(sample):
        message = decode(sample.payload.to_bytes(), ObsAction)
        with lock:
            got["resend" if message.resend else "live"] += 1

    client.declare_subscriber(KEYS.obs("r1"), count)  # an integrator's listener: no acks
    rate_hz = 40.0
    with _stream(tmp_path, keys, router[0], resend_after_s=0.5, resend_max_hz=rate_hz) as stream:
        assert stream.wait_connected(10.0)
        time.sleep(0.5)
        start = time.monotonic()
        seq = 0
        while time.monotonic() - start < 6.0:
            stream.submit_obs("b1", seq, encode(obs(seq)))
            seq += 1
            time.sleep(1 / 30)
        elapsed = time.monotonic() - start
    assert got["live"] == seq
    assert got["resend"] > 0  # it does resend
    assert got["resend"] <= rate_hz * elapsed + rate_hz * 0.2 + 1, (got, elapsed)


# Cases the fuzz suite (tests/fuzz/test_fuzz_zenoh.py) found.
def test_a_seq_past_64_bits_is_refused_and_ingest_goes_on(trainer, client):
    """It raised OverflowError in SQLite and ended the ingest thread: nothing more stored."""
    acks = AckLog(client)
    pub = client.declare_publisher(KEYS.obs("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.5)
    pub.put(msgpack.packb({**msgpack.unpackb(encode(obs(0))), "seq": 2**63}))
    pub.put(encode(obs(0)))
    assert wait(lambda: 0 in acks.seqs, 10.0)
    assert trainer._thread.is_alive()
    assert trainer.counters.reasons == {"invalid": 1} and trainer.counters.stored["r1"] == 1


def test_a_batch_whose_transaction_fails_once_is_stored_record_by_record_and_acked(
    trainer, client, monkeypatch
):
    """A passing store failure costs one retry, not the batch: stored once, then acked."""
    acks = AckLog(client)
    real = Store.insert_batch
    calls = []

    def failing_once(self, records):
        calls.append(len(records))
        if len(calls) == 1:
            raise sqlite3.OperationalError("disk I/O error")
        return real(self, records)

    monkeypatch.setattr(Store, "insert_batch", failing_once)
    pub = client.declare_publisher(KEYS.obs("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.5)
    pub.put(encode(obs(0)))
    assert wait(lambda: 0 in acks.seqs, 10.0)
    assert calls == [1, 1]  # the batch's transaction, then the record's own
    assert trainer.counters.failed_batches == 1
    assert trainer.counters.stored["r1"] == 1 and trainer.counters.reasons == {}


def test_a_store_that_fails_every_record_acks_nothing_and_ingest_goes_on(
    trainer, client, monkeypatch
):
    """A full disk: nothing is acked while it lasts, so the robot keeps it and resends."""
    acks = AckLog(client)
    real = Store.insert_batch
    broken = threading.Event()
    broken.set()

    def failing_while_broken(self, records):
        if broken.is_set():
            raise sqlite3.OperationalError("database or disk is full")
        return real(self, records)

    monkeypatch.setattr(Store, "insert_batch", failing_while_broken)
    pub = client.declare_publisher(KEYS.obs("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.5)
    pub.put(encode(obs(0)))
    assert wait(lambda: trainer.counters.reasons.get("unstorable") == 1, 10.0)
    assert trainer.counters.failed_batches == 1
    time.sleep(0.5)  # two ack repeats: an unstored record is never acked
    assert acks.seqs == [] and trainer.counters.stored["r1"] == 0
    broken.clear()
    pub.put(encode(obs(0, resend=True)))
    assert wait(lambda: 0 in acks.seqs, 10.0) and trainer._thread.is_alive()
