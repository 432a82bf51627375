import collections
import logging
import threading
import time

import pytest
import zenoh
from bundle_factory import random_bundle
from zenoh.handlers import Callback
from zenoh_helpers import free_port, wait_token, zconf

from cvarl.onboard.config import SpoolConfig, ZenohConfig
from cvarl.onboard.models import ModelManager, ModelStore
from cvarl.onboard.spool import Spool
from cvarl.onboard.stream import Stream
from cvarl.shared.bundle import encode_bundle
from cvarl.shared.keys import Keys
from cvarl.shared.messages import (
    Ack,
    ModelQuery,
    ModelReply,
    ObjectFeatures,
    ObsAction,
    RefereeEvent,
    decode,
    encode,
)

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(60)]
KEYS = Keys()


def obs_bytes(seq, boot="b1"):
    return encode(
        ObsAction(
            robot="r1",
            boot=boot,
            seq=seq,
            t_s=seq / 30,
            action=3,
            u=(0.0, 0.0),
            mode="explore",
            objects={"ball": ObjectFeatures(kind="ball", y=(1.0, 2.0))},
        )
    )


def make_stream(tmp_path, keys, endpoint, max_bytes=64 << 20, config_file="", **spool_kw):
    store = ModelStore(tmp_path / "models", robot="r1", public_key=keys[1]).open()
    spool = Spool(tmp_path / "spool", segment_records=100, max_bytes=max_bytes).open()
    return Stream(
        robot="r1",
        zenoh_cfg=ZenohConfig(connect=(endpoint,), retry_s=0.2, config_file=config_file),
        spool_cfg=SpoolConfig(resend_after_s=0.3, **spool_kw),
        spool=spool,
        models=ModelManager(store),
    )


class Trainer:
    """A minimal trainer: stores seqs by (boot, seq), acks each boot's highest contiguous one."""

    def __init__(self, session):
        self.session = session
        self.by_boot = collections.defaultdict(set)
        self.received = 0
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(KEYS.obs("r1"), self._on)

    @property
    def seqs(self):
        return self.by_boot["b1"]

    def _on(self, sample):
        msg = decode(sample.payload.to_bytes(), ObsAction)
        with self.lock:
            self.by_boot[msg.boot].add(msg.seq)
            self.received += 1

    def ack(self, boot="b1"):
        """Ack ``boot`` up to its contiguous top; return the top (-1: nothing yet)."""
        with self.lock:
            top = -1
            while top + 1 in self.by_boot[boot]:
                top += 1
        if top >= 0:
            self.session.put(KEYS.ack("r1"), encode(Ack(robot="r1", boot=boot, seq=top)))
        return top


def wait(predicate, timeout_s, step=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if step:
            step()
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_obs_published_in_order_and_decodable(tmp_path, keys, router, client):
    got = []
    sub = client.declare_subscriber(
        KEYS.obs("r1"), lambda s: got.append(decode(s.payload.to_bytes(), ObsAction))
    )
    with make_stream(tmp_path, keys, router[0]) as stream:
        assert stream.wait_connected(5.0)
        assert wait(lambda: stream._obs_pub.matching_status.matching, 5.0)
        for seq in range(200):
            stream.submit_obs("b1", seq, obs_bytes(seq))
        assert wait(lambda: len(got) >= 200, 10.0)
    sub.undeclare()
    assert [m.seq for m in got[:200]] == list(range(200))
    assert got[0].objects["ball"].y == (1.0, 2.0)


def test_spool_resends_after_outage_exactly_once(tmp_path, keys, router, client):
    with make_stream(tmp_path, keys, router[0]) as stream:
        assert stream.wait_connected(5.0)
        start = time.perf_counter()
        for seq in range(1000):  # no trainer yet: nobody hears these
            stream.submit_obs("b1", seq, obs_bytes(seq))
        assert time.perf_counter() - start < 0.5  # submit never waits
        assert wait(lambda: stream.spool_stats.records == 1000, 10.0)
        assert stream.spool_first_seq == 0
        trainer = Trainer(client)
        for seq in range(1000, 1100):  # live records while the trainer catches up
            stream.submit_obs("b1", seq, obs_bytes(seq))
        assert wait(lambda: trainer.ack() == 1099 and stream.spool_stats.records == 0, 20.0)
        assert trainer.seqs == set(range(1100))
        assert stream.spool.stats().segments == 0
        assert stream.resent >= 1000 and stream.spool_first_seq is None
        trainer.sub.undeclare()


def test_boot_before_a_power_cut_resent_while_the_new_boot_is_acked(tmp_path, keys, router, client):
    with Spool(tmp_path / "spool", segment_records=100).open() as spool:
        for seq in range(300):  # what the agent held, unacked, when its power went
            spool.append("b0", seq, obs_bytes(seq, boot="b0"))
    trainer = Trainer(client)
    with make_stream(tmp_path, keys, router[0]) as stream:
        assert stream.wait_connected(5.0)
        seq = 0

        def live_and_acked():
            nonlocal seq
            stream.submit_obs("b1", seq, obs_bytes(seq))
            seq += 1
            trainer.ack("b1")
            trainer.ack("b0")

        assert wait(lambda: trainer.ack("b0") == 299, 15.0, step=live_and_acked)
        assert wait(lambda: stream.spool.acked("b0") == 299, 5.0, step=live_and_acked)
        assert stream.resend_passes >= 1
    trainer.sub.undeclare()
    assert trainer.by_boot["b0"] == set(range(300))


def test_full_spool_drops_oldest_and_reports_the_gap(tmp_path, keys):
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # no router: nothing is ever acked
    size = len(obs_bytes(0)) + 16
    with make_stream(tmp_path, keys, endpoint, max_bytes=350 * size) as stream:
        for seq in range(1000):
            stream.submit_obs("b1", seq, obs_bytes(seq))
        assert wait(lambda: stream.spool_first_seq == 700, 10.0)
        assert stream.spool_stats.dropped_segments == 7 and stream.spool_stats.records == 300


def test_model_queryable_status_push_rollback(tmp_path, keys, router, client):
    def ask(query):
        replies = list(client.get(KEYS.model("r1"), payload=encode(query), timeout=5.0))
        assert len(replies) == 1
        return decode(replies[0].ok.payload.to_bytes(), ModelReply)

    with make_stream(tmp_path, keys, router[0]) as stream:
        assert wait_token(client, KEYS.alive("r1"), 10.0)  # declared after the queryable
        assert ask(ModelQuery(op="status")).active_version is None
        for version in (1, 2):
            bundle = encode_bundle(random_bundle(key=keys[0], version=version))
            reply = ask(ModelQuery(op="push", bundle=bundle))
            assert reply.ok and reply.active_version == version
        bad = ask(ModelQuery(op="push", bundle=encode_bundle(random_bundle(version=3))))
        assert not bad.ok and "absent signature" in bad.reason and bad.active_version == 2
        back = ask(ModelQuery(op="rollback"))
        assert back.ok and back.active_version == 1 and back.versions == (1, 2)
        assert stream.models.policy.version == 1


def test_the_token_is_declared_after_the_model_queryable(tmp_path, keys, router, client):
    # The router registers a robot's declarations in the order they come on its link. Read
    # on the router's receiving thread as the token arrives (indirect=False), the model
    # queryable must be routed already: then whoever sees the robot alive reaches it. With
    # the token declared before the queryable this reads False on every run (issue 31).
    querier = router[1].declare_querier(KEYS.model("r1"))
    at_token = []

    def on_token(sample):
        at_token.append((sample.kind, querier.matching_status.matching))

    tokens = (
        router[1]
        .liveliness()
        .declare_subscriber(KEYS.alive("r1"), Callback(on_token, indirect=False))
    )
    status = encode(ModelQuery(op="status"))
    with make_stream(tmp_path, keys, router[0]):
        assert wait_token(client, KEYS.alive("r1"), 10.0)
        replies = list(client.get(KEYS.model("r1"), payload=status, timeout=5.0))
    tokens.undeclare()
    assert at_token[0] == (zenoh.SampleKind.PUT, True), at_token
    assert len(replies) == 1 and replies[0].ok is not None


def _held(stream, monkeypatch, until):
    """Make the model thread wait for ``until`` before each query; return the calls seen."""
    handle, started = stream.models.handle_payload, []

    def slow(payload):
        started.append(payload)
        until.wait(10.0)
        return handle(payload)

    monkeypatch.setattr(stream.models, "handle_payload", slow)
    return started


def _replies(pending):
    """Per query, its replies: ('ok', ModelReply) or ('err', text)."""
    out = []
    for handler in pending:
        out.append(
            [
                ("ok", decode(r.ok.payload.to_bytes(), ModelReply))
                if r.ok is not None
                else ("err", r.err.payload.to_bytes().decode())
                for r in handler
            ]
        )
    return out


def test_a_flood_of_model_queries_gets_one_reply_each(
    tmp_path, keys, router, client, monkeypatch, caplog
):
    # 64 queries wait at most; the others are told the robot is busy at once, never dropped
    caplog.set_level(logging.WARNING, logger="cvarl.onboard.stream")
    release = threading.Event()
    with make_stream(tmp_path, keys, router[0]) as stream:
        started = _held(stream, monkeypatch, release)
        assert wait_token(client, KEYS.alive("r1"), 10.0)
        status = encode(ModelQuery(op="status"))
        pending = [client.get(KEYS.model("r1"), payload=status, timeout=10.0) for _ in range(100)]
        assert wait(lambda: stream.queue_drops >= 35, 10.0)
        release.set()
        replies = _replies(pending)
    assert [len(r) for r in replies] == [1] * 100
    busy = [text for ((kind, text),) in replies if kind == "err"]
    answered = [reply for ((kind, reply),) in replies if kind == "ok"]
    assert len(busy) == stream.queue_drops and len(answered) == len(started) == 100 - len(busy)
    assert all("r1: model query not served: busy: 64 model queries" in text for text in busy)
    assert 64 <= len(answered) <= 65 and all(r.ok for r in answered)
    assert any("not served: busy" in r.getMessage() for r in caplog.records)


def test_model_queries_waiting_at_close_get_an_error_reply(
    tmp_path, keys, router, client, monkeypatch
):
    stream = make_stream(tmp_path, keys, router[0]).start()
    started = _held(stream, monkeypatch, stream._stop)  # the first is held until close begins
    assert wait_token(client, KEYS.alive("r1"), 10.0)
    status = encode(ModelQuery(op="status"))
    pending = [client.get(KEYS.model("r1"), payload=status, timeout=10.0) for _ in range(5)]
    assert wait(lambda: len(started) == 1 and stream._queries.qsize() == 4, 5.0)
    stream.close()
    replies = _replies(pending)
    assert [len(r) for r in replies] == [1] * 5
    kinds = sorted(kind for ((kind, _),) in replies)
    assert kinds == ["err"] * 4 + ["ok"], replies
    assert all("the robot is stopping" in text for ((kind, text),) in replies if kind == "err")


class _UnsendableQuery:
    """A query whose replies the session refuses (closed under it), as zenoh.Query raises."""

    payload = None
    key_expr = "cvarl/robot/r1/model"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def reply(self, *args):
        raise zenoh.ZError("session closed")

    reply_err = reply


def test_a_reply_that_cannot_be_sent_is_logged_and_serving_goes_on(
    tmp_path, keys, router, client, caplog
):
    caplog.set_level(logging.ERROR, logger="cvarl.onboard.stream")
    with make_stream(tmp_path, keys, router[0]) as stream:
        assert wait_token(client, KEYS.alive("r1"), 10.0)
        stream._queries.put(_UnsendableQuery())
        assert wait(lambda: any("could not send" in r.getMessage() for r in caplog.records), 5.0)
        status = encode(ModelQuery(op="status"))
        replies = list(client.get(KEYS.model("r1"), payload=status, timeout=5.0))
    assert len(replies) == 1 and replies[0].ok is not None
    (line,) = [r.getMessage() for r in caplog.records if "could not send" in r.getMessage()]
    assert "the reply to a model query on cvarl/robot/r1/model: session closed" in line


def test_liveliness_token(tmp_path, keys, router, client):
    with make_stream(tmp_path, keys, router[0]) as stream:
        assert stream.wait_connected(5.0)
        time.sleep(0.2)
        alive = [str(r.ok.key_expr) for r in client.liveliness().get(KEYS.all_alive(), timeout=2.0)]
        assert alive == [KEYS.alive("r1")]


def test_starts_without_router_and_catches_up(tmp_path, keys):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with make_stream(tmp_path, keys, endpoint) as stream:
        for seq in range(50):
            stream.submit_obs("b1", seq, obs_bytes(seq))
        assert wait(lambda: stream.spool_stats.records == 50, 5.0)
        assert not stream.connected
        with (
            zenoh.open(zconf("router", listen=[endpoint])),
            zenoh.open(zconf("client", connect=[endpoint])) as c,
        ):
            assert stream.wait_connected(10.0)
            trainer = Trainer(c)
            assert wait(lambda: trainer.ack() == 49 and stream.spool_stats.records == 0, 15.0)
            trainer.sub.undeclare()


def test_an_unusable_zenoh_config_is_retried_until_fixed(tmp_path, keys, router, client):
    # The agent refuses a missing config file at start; one that goes missing later must
    # not end the connector for good: the robot reconnects once the file is back.
    config_file = tmp_path / "zenoh.json5"
    with make_stream(tmp_path, keys, router[0], config_file=str(config_file)) as stream:
        stream.submit_obs("b1", 0, obs_bytes(0))
        assert not stream.wait_connected(1.0)
        config_file.write_text('{ mode: "client" }')
        assert stream.wait_connected(10.0)
        trainer = Trainer(client)
        assert wait(lambda: trainer.ack() == 0 and stream.spool_stats.records == 0, 15.0)
        trainer.sub.undeclare()


def test_bad_acks_counted_ignored_and_logged_rate_limited(tmp_path, keys, router, client, caplog):
    caplog.set_level(logging.WARNING, logger="cvarl.onboard.stream")
    with make_stream(tmp_path, keys, router[0]) as stream:
        assert stream.wait_connected(5.0)
        time.sleep(0.2)
        for _ in range(100):
            client.put(KEYS.ack("r1"), b"\x01\x02")
            client.put(KEYS.ack("r1"), encode(Ack(robot="r9", boot="b1", seq=3)))
        assert wait(lambda: stream.rejected == 200, 5.0)
    lines = [r.getMessage() for r in caplog.records if "ack" in r.getMessage()]
    assert len(lines) == 1, lines  # the first; the next is due 5 s later
    assert "rejected so far" in lines[0]


def test_a_flood_of_referee_events_is_bounded_and_counted(tmp_path, keys, router, client):
    event = encode(RefereeEvent(robot="r1", event="goal", reward=1.0, reset=False, t_s=1.0))
    with make_stream(tmp_path, keys, router[0]) as stream:
        assert stream.wait_connected(5.0)
        publisher = client.declare_publisher(
            KEYS.referee("r1"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        time.sleep(0.3)
        for _ in range(3000):  # between two control steps
            publisher.put(event)
        assert wait(lambda: stream.queue_drops >= 2000, 10.0)
        assert len(stream.take_events()) == 1000
        publisher.put(event)
        assert wait(lambda: stream.take_events() != [], 5.0)  # and it goes on
        publisher.undeclare()


def test_resend_passes_that_move_no_ack_back_off(tmp_path, keys, router, client):
    trainer = Trainer(client)  # hears everything, never acks
    with make_stream(tmp_path, keys, router[0]) as stream:  # ack timeout 0.3 s
        assert stream.wait_connected(5.0)
        for seq in range(30):
            stream.submit_obs("b1", seq, obs_bytes(seq))
        time.sleep(6.0)
        # a pass every 0.3 s would make about 20; waits of 0.3, 0.6, 1.2, 2.4, 2.4 s make 4-5
        assert 3 <= stream.resend_passes <= 6, stream.resend_passes
        trainer.ack()
        assert wait(lambda: stream.spool_stats.records == 0, 5.0)
    trainer.sub.undeclare()


def test_an_ack_outage_is_warned_once_with_its_causes_and_its_end_logged(
    tmp_path, keys, router, client, caplog
):
    caplog.set_level(logging.INFO, logger="cvarl.onboard.stream")
    with make_stream(tmp_path, keys, router[0], ack_warn_after_s=0.5) as stream:
        assert stream.wait_connected(5.0)
        end = time.monotonic() + 1.5  # three warning periods of streaming with no trainer
        seq = 0
        while time.monotonic() < end:
            stream.submit_obs("b1", seq, obs_bytes(seq))
            seq += 1
            time.sleep(0.02)
        warnings = [r.getMessage() for r in caplog.records if "no ack for" in r.getMessage()]
        assert len(warnings) == 1, warnings
        assert "trainer" in warnings[0] and "robot-r1" in warnings[0] and "'cvarl'" in warnings[0]
        trainer = Trainer(client)
        assert wait(lambda: "acks resumed after" in caplog.text, 10.0, step=trainer.ack)
        trainer.sub.undeclare()
    resumed = next(r.getMessage() for r in caplog.records if "acks resumed" in r.getMessage())
    assert float(resumed.split("after ")[1].split(" s")[0]) >= 1.5
