"""A robot written from docs/WIRE.md alone installs a pushed bundle and acts as the agent does.

tests/third_party_robot.py imports msgpack, zenoh, cryptography and the stdlib only. Here
the real agent (tests/agent_rig.py: sim frames, blobs, the emulated MCU) runs pushed
bundles and streams its ObsAction records; the third-party robot gets the same bundles
pushed over Zenoh and, replaying the recording (§4, "Replaying a recording"), must pick the
same action and report the same state at every frame: over a bundle of each policy kind,
and over one boot that explores, activates two bundles, takes referee resets, stalls its
camera into the failsafe and is rolled back to the version it runs.
"""

import ast
import dataclasses
import json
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
from mcap.reader import make_reader
from third_party_robot import ThirdPartyRobot
from zenoh_helpers import wait_token, zconf

from cvarl.offboard.trainer.export import export_mcap
from cvarl.offboard.trainer.ingest import Ingest
from cvarl.offboard.trainer.store import Store
from cvarl.shared.bundle import encode_bundle, layout_state_count, make_bundle, sign_bundle
from cvarl.shared.keys import Keys
from cvarl.shared.messages import ModelQuery, ModelReply, RefereeEvent, decode, encode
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


def bundle_of(kind, private_key, version=3):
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
        version=version,
        robot="r1",
        task="shoot",
        objects=objects,
        q_table=rng.normal(size=(rows, 7)),  # no ties: no random draw decides an action
        key_id="k1",
        **extra,
    )
    return encode_bundle(sign_bundle(bundle, private_key))


def ask(session, query):
    replies = list(session.get(KEYS.model("r1"), payload=encode(query), timeout=10.0))
    assert len(replies) == 1 and replies[0].ok is not None, replies
    return decode(replies[0].ok.payload.to_bytes(), ModelReply)


def push(session, data):
    return ask(session, ModelQuery(op="push", bundle=data))


class Recorder:
    """The robot's obs key, recorded: one copy of each seq (no trainer acks: it resends)."""

    def __init__(self, client):
        self._got = []
        self._sub = client.declare_subscriber(
            KEYS.obs("r1"), lambda s: self._got.append(s.payload.to_bytes())
        )

    def records(self, frames):
        """Wait for seqs 0 .. frames - 1; return them in seq order, as decoded maps."""
        deadline = time.monotonic() + 10
        while len({msgpack.unpackb(b)["seq"] for b in self._got}) < frames:
            assert time.monotonic() < deadline, "the agent's records did not all arrive"
            time.sleep(0.05)
        self._sub.undeclare()
        by_seq = {}
        for record in map(msgpack.unpackb, self._got):
            by_seq.setdefault(record["seq"], record)
        records = [by_seq[seq] for seq in sorted(by_seq)]
        assert [r["seq"] for r in records] == list(range(frames))
        return records


def record(rig, client, frames):
    recorder = Recorder(client)
    assert rig.agent.run(max_frames=frames) == frames
    return recorder.records(frames)


def public_pem(keys):
    return keys[1].public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )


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
    with zenoh.open(zconf("client", connect=[router[0]])) as session:
        robot = ThirdPartyRobot(session, "r1", public_pem(keys))
        try:
            assert wait_token(client, KEYS.alive("r1"), 5.0)
            reply = push(client, data)
            assert (reply.ok, reply.reason, reply.active_version) == (True, "installed v3", 3)
            again = push(client, data)
            assert not again.ok and "older version" in again.reason
            tampered = bytearray(data)
            tampered[data.index(b"shoot")] = ord("S")
            assert "bad sha256" in push(client, bytes(tampered)).reason
            picked = robot.replay(records)
        finally:
            robot.close()
    expected = [(r["action"], r["state"]) for r in records]
    assert picked == expected
    assert len({a for a, _ in expected}) > 1 and len({s for _, s in expected}) > 3


def stored(db, boot):
    """The trainer's contiguous ack of the boot (-1 before any)."""
    with Store(db) as store:
        return store.acks().get(("r1", boot), -1)


def exported_records(db, path):
    """``cvarl data export --format mcap``'s obs messages of r1, in the file's (stream) order."""
    with Store(db) as store:
        export_mcap(store, "r1", path, object_name=None)
    with open(path, "rb") as f:
        messages = make_reader(f).iter_messages(topics=["/cvarl/r1/obs"], log_time_order=False)
        return [json.loads(message.data) for _, _, message in messages]


class StallingSource:
    """A frame source that fails while ``until_s`` (monotonic) is ahead: a camera stall."""

    def __init__(self, source):
        self.source = source
        self.until_s = 0.0

    def read(self):
        if time.monotonic() < self.until_s:
            raise RuntimeError("test: the camera gives nothing")
        return self.source.read()


@pytest.mark.zenoh
@pytest.mark.timeout(180)
def test_it_replays_a_recorded_boot_with_restarts_and_activations_exactly(
    tmp_path, keys, router, client
):
    bundles = {3: bundle_of("tabular", keys[0], 3), 4: bundle_of("tiles", keys[0], 4)}
    db = tmp_path / "trainer.db"
    ingest = Ingest(client, db, keys=KEYS).start()  # the trainer's recording: the store
    rig = Rig(tmp_path, keys, router[0])
    camera = StallingSource(rig.camera.source)
    rig.camera.source = camera
    referee = client.declare_publisher(KEYS.referee("r1"))
    frames = 0

    def run(n):
        nonlocal frames
        assert rig.agent.run(max_frames=n) == n
        frames += n

    def reset():  # a trial's end: taken by the agent at its next step
        event = RefereeEvent(robot="r1", event="goal", reward=1.0, reset=True, t_s=0.0)
        referee.put(encode(event))
        time.sleep(0.3)

    try:
        assert wait_token(client, KEYS.alive("r1"), 5.0)
        recorder = Recorder(client)
        run(40)  # exploring: the buffer fills
        assert push(client, bundles[3]).ok
        run(40)  # v3 active on the explored buffer
        reset()
        run(30)
        camera.until_s = time.monotonic() + 0.8  # over the rig's 500 ms stall timeout
        run(30)  # the failsafe, then frames again
        assert push(client, bundles[4]).ok
        run(40)  # v4 active on the buffer since the failsafe
        reset()
        run(30)
        rolled = ask(client, ModelQuery(op="rollback", version=4))
        assert (rolled.ok, rolled.reason, rolled.active_version) == (True, "rolled back to v4", 4)
        run(30)  # v4 runs on: the rollback to the active version changed nothing
        records = recorder.records(frames)
        deadline = time.monotonic() + 20
        while stored(db, rig.agent.boot) < frames - 1:
            assert time.monotonic() < deadline, "the trainer did not store the whole boot"
            time.sleep(0.05)
    finally:
        referee.undeclare()
        rig.close()
        ingest.stop()
    exported = exported_records(db, tmp_path / "r1.mcap")
    assert [(r["seq"], r.get("restart", False)) for r in records] == [
        (r["seq"], r["restart"]) for r in exported
    ]

    restarts = [r["seq"] for r in records if r.get("restart", False)]
    after_reset = [s for s in restarts if records[s - 1]["event"] == "goal"]
    assert len(after_reset) == 2 and len(restarts) == 3, restarts  # two resets, one failsafe
    versions = [r["model_version"] for r in records]
    assert [v for i, v in enumerate(versions) if i == 0 or v != versions[i - 1]] == [0, 3, 4]
    with zenoh.open(zconf("client", connect=[router[0]])) as session:
        robot = ThirdPartyRobot(session, "r1", public_pem(keys))
        try:
            assert wait_token(client, KEYS.alive("r1"), 5.0)
            for data in bundles.values():
                assert push(client, data).ok
            picked = robot.replay(records)
            from_export = robot.replay(exported)
            blind = robot.replay([{**r, "restart": False} for r in records])
        finally:
            robot.close()
    expected = [(r["action"], r["state"]) for r in records]
    assert picked == expected
    assert from_export == expected  # the trainer's MCAP export replays as exactly
    # The flag is what makes it exact: without it the replay goes wrong after a restart.
    wrong = [i for i, (got, want) in enumerate(zip(blind, expected, strict=True)) if got != want]
    assert wrong and wrong[0] >= restarts[0], (wrong[:5], restarts)
