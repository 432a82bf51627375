import dataclasses
import json

import msgpack
import numpy as np
import pytest
from bundle_factory import random_bundle
from zenoh_helpers import wait_token

from cvarl.onboard import models as models_mod
from cvarl.onboard.config import SpoolConfig
from cvarl.onboard.models import ModelManager, ModelStore
from cvarl.onboard.spool import Spool
from cvarl.onboard.stream import Stream
from cvarl.shared.bundle import MAX_BUNDLE_BYTES, encode_bundle, generate_keypair, sign_bundle
from cvarl.shared.errors import BundleError
from cvarl.shared.keys import Keys
from cvarl.shared.messages import ModelQuery, ModelReply, decode, encode
from cvarl.shared.zenoh_config import ZenohConfig

OBSERVED = {"ball": "ball", "goal": "goal", "line": "line", "robot": "robot"}
KEYS = Keys()


def store_at(path, keys, **kw):
    return ModelStore(path, robot="r1", public_key=keys[1], observed=OBSERVED, **kw).open()


def signed(keys, version, **kw):
    return encode_bundle(random_bundle(key=keys[0], version=version, seed=version, **kw))


def tampered(keys):
    raw = msgpack.unpackb(signed(keys, 9))
    raw["task"] = "pass"
    return msgpack.packb(raw)


def test_install_activate_and_restart(tmp_path, keys):
    store = store_at(tmp_path, keys)
    assert store.active is None and store.versions() == ()
    store.install(signed(keys, 1))
    store.install(signed(keys, 2))
    assert store.active.version == 2 and store.versions() == (1, 2)
    assert json.loads((tmp_path / "active.json").read_text()) == {"active": 2, "highest": 2}
    assert not list(tmp_path.glob(".*tmp"))
    again = store_at(tmp_path, keys)
    assert again.active.version == 2 and again.active == store.active


@pytest.mark.parametrize(
    "data,reason",
    [
        (lambda k: signed(k, 5, robot="r2"), "wrong robot"),
        (lambda k: encode_bundle(random_bundle(version=5)), "absent signature"),
        (lambda k: tampered(k), "bad sha256"),
        (lambda k: signed((generate_keypair()[0], None), 5), "bad signature"),
        (lambda k: signed(k, 5, q_table=np.zeros((3, 7))), "wrong shape"),
        (lambda k: b"not a bundle", "not msgpack"),
        (lambda k: signed(k, 1), "older version"),
        (lambda k: signed(k, 5) + bytes(MAX_BUNDLE_BYTES), "too large"),  # the robot's disk
    ],
)
def test_rejected_bundle_leaves_active_alone(tmp_path, keys, data, reason):
    store = store_at(tmp_path, keys)
    store.install(signed(keys, 1))
    before = sorted(p.name for p in tmp_path.iterdir())
    manager = ModelManager(store)
    reply = manager.handle(ModelQuery(op="push", bundle=data(keys)))
    assert not reply.ok and reason in reply.reason
    assert reply.active_version == 1 and manager.active_version == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert manager.rejected == 1


def test_layout_must_match_observed_objects(tmp_path, keys):
    store = ModelStore(tmp_path, robot="r1", public_key=keys[1], observed={"ball": "ball"}).open()
    with pytest.raises(BundleError, match="does not extract"):
        store.install(signed(keys, 1))


def test_a_rollback_with_no_model_says_so_without_a_version(tmp_path, keys):
    reply = ModelManager(store_at(tmp_path, keys)).handle(ModelQuery(op="rollback"))
    assert not reply.ok and reply.reason == "rejected: rollback: no model is installed"
    assert reply.active_version is None  # not "vNone"


def test_keep_last_five_and_rollback(tmp_path, keys):
    store = store_at(tmp_path, keys)
    for version in range(1, 9):
        store.install(signed(keys, version))
    assert store.versions() == (4, 5, 6, 7, 8)
    assert store.rollback().version == 7
    assert store.rollback().version == 6
    assert store.rollback(8).version == 8
    assert store.rollback(4).version == 4
    with pytest.raises(BundleError, match="no version below"):
        store.rollback()
    with pytest.raises(BundleError, match="not installed"):
        store.rollback(2)
    assert store_at(tmp_path, keys).active.version == 4  # restart keeps the rollback
    store.install(signed(keys, 9))  # pruning never removes the active one
    assert store.versions() == (5, 6, 7, 8, 9)
    with pytest.raises(BundleError, match="older version"):
        store.install(signed(keys, 8))


def test_damaged_active_falls_back(tmp_path, keys):
    store = store_at(tmp_path, keys)
    store.install(signed(keys, 1))
    store.install(signed(keys, 2))
    (tmp_path / "v000002.bundle").write_bytes(b"\x00" * 10)
    again = store_at(tmp_path, keys)
    assert again.active.version == 1
    assert json.loads((tmp_path / "active.json").read_text())["active"] == 1


def test_manager_queries(tmp_path, keys):
    manager = ModelManager(store_at(tmp_path, keys), rng=np.random.default_rng(0))
    status = manager.handle_payload(encode(ModelQuery(op="status")))
    assert status.ok and status.active_version is None and manager.policy is None
    reply = manager.handle_payload(encode(ModelQuery(op="push", bundle=signed(keys, 3))))
    assert reply.ok and reply.active_version == 3 and reply.versions == (3,)
    assert manager.policy.version == 3
    manager.handle(ModelQuery(op="push", bundle=signed(keys, 4)))
    reply = manager.handle(ModelQuery(op="rollback"))
    assert reply.ok and reply.active_version == 3 and manager.policy.version == 3
    bad = manager.handle_payload(b"\x93garbage")
    assert not bad.ok and "bad query" in bad.reason


def test_a_rollback_to_the_active_version_keeps_its_policy(tmp_path, keys):
    # A new policy would restart the agent's history with no mark in its stream: a
    # bundle becomes active only when the version changes (docs/WIRE.md §4, §7).
    manager = ModelManager(store_at(tmp_path, keys), rng=np.random.default_rng(0))
    manager.handle(ModelQuery(op="push", bundle=signed(keys, 3)))
    running = manager.policy
    reply = manager.handle(ModelQuery(op="rollback", version=3))
    assert (reply.ok, reply.reason, reply.active_version) == (True, "rolled back to v3", 3)
    assert manager.policy is running


# Cases the fuzz suite (tests/fuzz/test_fuzz_bundle.py) found.
def test_a_signed_bundle_with_another_action_table_is_refused(tmp_path, keys):
    store = store_at(tmp_path, keys)
    bundle = random_bundle(version=2, seed=2)
    reversed_table = dataclasses.replace(bundle, actions=bundle.actions[::-1])
    data = encode_bundle(sign_bundle(reversed_table, keys[0]))
    with pytest.raises(BundleError, match="wrong action table"):
        store.install(data)  # the agent drives ACTION_TABLE[action]: it would mis-steer
    assert store.versions() == ()


def test_a_disk_error_on_install_is_a_refusal_and_long_reasons_are_cut(tmp_path, keys, monkeypatch):
    manager = ModelManager(store_at(tmp_path, keys))

    def full(path, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(models_mod, "write_atomic", full)
    reply = manager.handle(ModelQuery(op="push", bundle=signed(keys, 1)))
    assert not reply.ok and "No space left" in reply.reason and reply.versions == ()

    def wordy(data):
        raise BundleError("bundle v2: " + "x" * 100_000)

    monkeypatch.setattr(manager.store, "install", wordy)
    reply = manager.handle(ModelQuery(op="push", bundle=signed(keys, 2)))
    assert not reply.ok and len(reply.reason) == 1000 and reply.reason.endswith("...")


def test_a_failed_state_write_leaves_the_version_installable(tmp_path, keys, monkeypatch):
    store = store_at(tmp_path, keys)
    data = signed(keys, 1)

    def full():
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store, "_write_state", full)
    with pytest.raises(OSError, match="No space"):
        store.install(data)
    assert store.active is None and store.versions() == ()
    monkeypatch.undo()
    assert store.install(data).version == 1  # not "older version: this robot has had v1"


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_the_model_queryable_keeps_serving_after_a_query_raised(tmp_path, keys, router, client):
    store = store_at(tmp_path / "models", keys)
    manager = ModelManager(store)
    calls = []

    def flaky(payload):
        calls.append(payload)
        if len(calls) == 1:
            raise RuntimeError("a bug in a handler")
        return ModelManager.handle_payload(manager, payload)

    manager.handle_payload = flaky
    stream = Stream(
        robot="r1",
        zenoh_cfg=ZenohConfig(connect=(router[0],), retry_s=0.2),
        spool_cfg=SpoolConfig(),
        spool=Spool(tmp_path / "spool").open(),
        models=manager,
    )
    with stream:
        assert wait_token(client, KEYS.alive("r1"), 10.0)  # declared after the queryable
        query = encode(ModelQuery(op="status"))
        (first,) = client.get(KEYS.model("r1"), payload=query, timeout=5.0)
        assert first.ok is None and b"model query failed" in first.err.payload.to_bytes()
        (second,) = client.get(KEYS.model("r1"), payload=query, timeout=5.0)
        assert decode(second.ok.payload.to_bytes(), ModelReply).ok
    stream.spool.close()
