"""A robot written from docs/WIRE.md alone installs a pushed bundle and acts as the agent does.

tests/third_party_robot.py imports msgpack, zenoh, cryptography and the stdlib only. Here
the real agent (tests/agent_rig.py: sim frames, blobs, the emulated MCU) runs a pushed
bundle of each policy kind and streams its ObsAction records; the third-party robot gets
the same bundle pushed over Zenoh and, replaying the recorded features, must pick the
same action and report the same state at every frame.
"""

import ast
import dataclasses
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from agent_rig import Rig
from bundle_factory import random_estimator
from cryptography.hazmat.primitives import serialization
from third_party_robot import ThirdPartyRobot
from zenoh_helpers import wait_token, zconf

from cvarl.shared.bundle import encode_bundle, layout_state_count, make_bundle, sign_bundle
from cvarl.shared.keys import Keys
from cvarl.shared.messages import ModelQuery, ModelReply, decode, encode
from cvarl.shared.tiles import TileSpec

KEYS = Keys()
ALLOWED = {"msgpack", "zenoh", "cryptography"}


def test_the_third_party_robot_imports_nothing_of_cvarl():
    tree = ast.parse(Path(__file__).with_name("third_party_robot.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add((node.module or "").split(".")[0])
    foreign = imported - ALLOWED - set(sys.stdlib_module_names) - {"__future__"}
    assert not foreign, f"third_party_robot.py imports {sorted(foreign)}"
    assert imported >= ALLOWED


#: Image features about which the rig's views vary (ball centre, goal corners), in px.
TYPICAL = {"ball": (320.0, 300.0), "goal": (220.0, 50.0, 230.0, 110.0, 420.0, 50.0, 410.0, 110.0)}


def estimator(name, *, n, seed):
    """A random state map centred on typical features, so states move as the robot does."""
    est = random_estimator(name, l=2, n=n, seed=seed, scale=0.03)
    centre = np.concatenate((np.zeros(4), np.tile(TYPICAL[name], 2)))
    return dataclasses.replace(est, p_mean=centre)


def bundle_of(kind, private_key):
    objects = (estimator("ball", n=2, seed=4), estimator("goal", n=1, seed=5))
    rng = np.random.default_rng(6)
    if kind == "tiles":
        spec = TileSpec.random(
            (2, 1), n_tilings=4, widths=(0.5, 1.0), size=4096, seed=7, groups=((0, 1), (0,), (1,))
        )
        extra = {"policy": "tiles", "tiles": spec, "width_px": 640, "hold_cap_steps": 5}
        rows = spec.size
    else:
        extra = {"hold_cap_steps": 4}
        rows = layout_state_count(objects)
    bundle = make_bundle(
        version=3,
        robot="r1",
        task="shoot",
        objects=objects,
        q_table=rng.normal(size=(rows, 7)),  # no ties: no random draw decides an action
        key_id="k1",
        **extra,
    )
    return encode_bundle(sign_bundle(bundle, private_key))


def push(session, data):
    query = encode(ModelQuery(op="push", bundle=data))
    replies = list(session.get(KEYS.model("r1"), payload=query, timeout=10.0))
    assert len(replies) == 1 and replies[0].ok is not None, replies
    return decode(replies[0].ok.payload.to_bytes(), ModelReply)


def record(rig, client, frames):
    got = []
    sub = client.declare_subscriber(KEYS.obs("r1"), lambda s: got.append(s.payload.to_bytes()))
    try:
        assert rig.agent.run(max_frames=frames) == frames
        deadline = time.monotonic() + 10
        while len({msgpack.unpackb(b)["seq"] for b in got}) < frames:
            assert time.monotonic() < deadline, "the agent's records did not all arrive"
            time.sleep(0.05)
    finally:
        sub.undeclare()
    by_seq = {}  # no trainer acks here, so the robot resends: keep one copy of each seq
    for record in map(msgpack.unpackb, got):
        by_seq.setdefault(record["seq"], record)
    records = [by_seq[seq] for seq in sorted(by_seq)]
    assert [r["seq"] for r in records] == list(range(frames))
    return records


@pytest.mark.zenoh
@pytest.mark.timeout(120)
@pytest.mark.parametrize("kind", ["tabular", "tiles"])
def test_it_installs_a_pushed_bundle_and_acts_as_the_agent(tmp_path, keys, router, client, kind):
    data = bundle_of(kind, keys[0])
    rig = Rig(tmp_path, keys, router[0])
    try:
        # Its token comes after its model queryable: a push sent before it is seen can
        # reach the router first and end with no reply (it did once in a CI run).
        assert wait_token(client, KEYS.alive("r1"), 5.0)
        assert push(client, data).ok
        records = record(rig, client, 150)
    finally:
        rig.close()
    assert {r["mode"] for r in records} == {"greedy"} and {r["model_version"] for r in records} == {
        3
    }
    pem = keys[1].public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    with zenoh.open(zconf("client", connect=[router[0]])) as session:
        robot = ThirdPartyRobot(session, "r1", pem)
        try:
            assert wait_token(client, KEYS.alive("r1"), 5.0)
            reply = push(client, data)
            assert (reply.ok, reply.reason, reply.active_version) == (True, "installed v3", 3)
            again = push(client, data)
            assert not again.ok and "older version" in again.reason
            tampered = bytearray(data)
            tampered[data.index(b"shoot")] = ord("S")
            assert "bad sha256" in push(client, bytes(tampered)).reason
            frames = [{n: o["y"] for n, o in r["objects"].items()} for r in records]
            picked = robot.replay(frames)
        finally:
            robot.close()
    expected = [(r["action"], r["state"]) for r in records]
    assert picked == expected
    assert len({a for a, _ in expected}) > 1 and len({s for _, s in expected}) > 3
