"""Camera snapshots for the operator's view: made off the loop, at their rate, over Zenoh."""

import time

import cv2
import numpy as np
import pytest
import zenoh
from agent_rig import Rig
from bundle_factory import random_bundle
from message_factory import obs_action
from test_stream import wait
from zenoh_helpers import wait_token

from cvarl.onboard.snapshot import SnapshotConfig, Snapshotter
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import encode_bundle, layout_state_count
from cvarl.shared.errors import ConfigError
from cvarl.shared.keys import Keys
from cvarl.shared.messages import ModelQuery, ModelReply, decode, encode
from cvarl.shared.policy import Insight
from cvarl.shared.snapshot import Snapshot

pytest.importorskip("cvarl.sim.render")

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(90)]
KEYS = Keys()


@pytest.fixture
def rig(tmp_path, keys, router):
    r = Rig(tmp_path, keys, router[0])
    yield r
    r.close()


def test_agent_publishes_its_steps_at_snapshot_hz_with_q_and_states(rig, client, keys):
    got = []
    sub = client.declare_subscriber(
        KEYS.snapshot("r1"), lambda s: got.append(decode(s.payload.to_bytes(), Snapshot))
    )
    q = np.arange(layout_state_count(random_bundle().objects) * 7, dtype=float).reshape(-1, 7)
    # Every state's greedy action stops: the robot stands facing the ball and the goal, so
    # once its models have warmed up each snapshot's states are there to see, however many
    # frames the machine renders between two snapshots (driving on, it lost them).
    q[:, ACTION_TABLE.index((0, 0))] += 1e6
    assert wait_token(client, KEYS.alive("r1"), 5.0)  # its model queryable is declared first
    (reply,) = client.get(
        KEYS.model("r1"),
        payload=encode(
            ModelQuery(op="push", bundle=encode_bundle(random_bundle(key=keys[0], q_table=q)))
        ),
        timeout=5.0,
    )
    assert decode(reply.ok.payload.to_bytes(), ModelReply).ok
    assert rig.stream._snap_pub.congestion_control == zenoh.CongestionControl.DROP
    steps = {}
    start = time.monotonic()
    while time.monotonic() - start < 2.6:
        obs = rig.agent.step()
        steps[obs.seq] = obs
    elapsed_s = time.monotonic() - start
    assert wait(lambda: len(got) >= 5, 5.0), len(got)
    sub.undeclare()
    assert len(got) <= int(elapsed_s * 2.0) + 1  # the first is due at once
    for snap in got:
        assert snap.obs == steps[snap.obs.seq]  # the step the frame came from, unchanged
        image = cv2.imdecode(np.frombuffer(snap.jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (240, 320, 3) == (snap.height_px, snap.width_px, 3)
        assert snap.scale == 0.5 and image.std() > 5  # the rendered field, not a blank
        assert snap.q == tuple(q[snap.obs.state])  # the Q-table row of the step's state
        assert set(snap.mu) == {"ball", "goal"}
    assert any(states is not None for snap in got for states in snap.mu.values())


def test_snapshots_off_makes_no_snapshotter():
    with pytest.raises(ValueError, match="off"):
        Snapshotter(SnapshotConfig(hz=0), lambda payload: None)


@pytest.mark.parametrize(
    ("kw", "match"),
    [({"hz": 2.5}, "snapshot.hz: expected 0 .off. .. 2.0"), ({"jpeg_quality": 0}, "1 .. 100")],
)
def test_snapshot_config_refuses(kw, match):
    with pytest.raises(ConfigError, match=match):
        SnapshotConfig(**kw)


def test_an_offer_sets_the_next_due_time_and_is_published_off_the_caller():
    sent = []
    snapshotter = Snapshotter(SnapshotConfig(hz=2.0), sent.append)
    frame = np.full((480, 640, 3), 90, np.uint8)
    try:
        assert snapshotter.due(0.0)
        snapshotter.offer(0.0, frame, obs_action(), Insight(q=np.zeros(7), mu={"ball": None}))
        assert not snapshotter.due(0.49) and snapshotter.due(0.5)
        assert wait(lambda: snapshotter.published == 1, 5.0)
    finally:
        snapshotter.close()
    snap = decode(sent[0], Snapshot)
    assert snap.q == (0.0,) * 7 and snap.mu == {"ball": None} and snap.width_px == 320
