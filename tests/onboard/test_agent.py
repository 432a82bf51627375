"""End to end: sim frames -> agent -> emulated MCU on a pty, records over real Zenoh."""

import logging
import re
import threading
import time

import numpy as np
import pytest
from agent_rig import Rig, make_config
from bundle_factory import random_bundle
from test_stream import wait
from zenoh_helpers import wait_token

from cvarl.shared.actions import ACTION_TABLE, STOP_ACTION
from cvarl.shared.bundle import encode_bundle, layout_state_count
from cvarl.shared.explore import Explorer
from cvarl.shared.keys import Keys
from cvarl.shared.messages import (
    ModelQuery,
    ModelReply,
    ObsAction,
    RefereeEvent,
    Telemetry,
    decode,
    encode,
)
from cvarl.shared.policy import Policy

world_mod = pytest.importorskip("cvarl.sim.world")
render_mod = pytest.importorskip("cvarl.sim.render")

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(90)]
KEYS = Keys()
ACTION_OF = {uv: i for i, uv in enumerate(ACTION_TABLE)}


@pytest.fixture
def rig(tmp_path, keys, router):
    made = []

    def build(**kw):
        made.append(Rig(tmp_path, keys, router[0], **kw))
        return made[-1]

    yield build
    for r in made:
        r.close()


def test_agent_streams_gapless_obs_and_drives_the_mcu(rig, client):
    obs, tel = [], []
    sub = client.declare_subscriber(
        KEYS.obs("r1"), lambda s: obs.append(decode(s.payload.to_bytes(), ObsAction))
    )
    tsub = client.declare_subscriber(
        KEYS.telemetry("r1"), lambda s: tel.append(decode(s.payload.to_bytes(), Telemetry))
    )
    r = rig()
    assert wait(lambda: r.stream._obs_pub.matching_status.matching, 5.0)
    assert r.agent.run(max_frames=150) == 150
    assert wait(lambda: len({m.seq for m in obs}) >= 150, 10.0)
    # No acks here, so the spool resends; a receiver deduplicates by seq.
    seqs = list(dict.fromkeys(m.seq for m in obs))
    assert seqs == list(range(150))
    assert {m.boot for m in obs} == {r.agent.boot} and {m.mode for m in obs} == {"explore"}
    assert len({m.action for m in obs}) > 1  # held random actions change
    assert all(m.u == tuple(float(v) for v in ACTION_TABLE[m.action]) for m in obs)
    assert any(m.objects["goal"].y is not None for m in obs)  # facing the goal
    assert wait(lambda: len(tel) >= 2, 5.0)
    assert (
        tel[-1].frames > 0 and tel[-1].link_ok and tel[-1].camera_ok and tel[-1].loop_ms_median > 0
    )
    # After run() the motors are stopped.
    assert r.mcu.wait_for(lambda c: (c.v, c.phi) == (0, 0), 2.0) is not None
    sub.undeclare()
    tsub.undeclare()


def test_pushed_model_used_from_next_frame_then_rollback(rig, client, keys):
    r = rig()
    r.agent.run(max_frames=5)
    assert r.agent.last_obs.mode == "explore" and r.agent.last_obs.model_version == 0

    def ask(query):
        (reply,) = list(client.get(KEYS.model("r1"), payload=encode(query), timeout=5.0))
        return decode(reply.ok.payload.to_bytes(), ModelReply)

    assert wait_token(client, KEYS.alive("r1"), 5.0)  # its model queryable is declared first

    q1 = np.zeros((layout_state_count(random_bundle().objects), 7))
    q1[:, 1] = 1.0  # v1 always turns forward-left
    q2 = np.zeros_like(q1)
    q2[:, 4] = 1.0  # v2 always reverses
    for version, q in ((1, q1), (2, q2)):
        reply = ask(
            ModelQuery(
                op="push",
                bundle=encode_bundle(random_bundle(key=keys[0], version=version, q_table=q)),
            )
        )
        assert reply.ok, reply.reason
        step = r.agent.step()
        assert step.model_version == version and step.mode == "greedy" and step.state is not None
        assert step.action == (1 if version == 1 else 4)
    bad = ask(
        ModelQuery(
            op="push", bundle=encode_bundle(random_bundle(key=keys[0], version=3, robot="r2"))
        )
    )
    assert not bad.ok and "wrong robot" in bad.reason
    assert r.agent.step().model_version == 2
    assert ask(ModelQuery(op="rollback")).active_version == 1
    step = r.agent.step()
    assert step.model_version == 1 and step.action == 1
    assert ask(ModelQuery(op="status")).active_version == 1


def test_replayed_history_matches_a_policy_fed_from_the_start(rig, keys):
    r = rig()
    bundle = random_bundle(key=keys[0], version=1)
    history = []
    for _ in range(10):
        r.agent.step()
        history.append(r.agent._history[-1])
    r.models.handle(ModelQuery(op="push", bundle=encode_bundle(bundle)))
    ref = Policy(bundle)
    for action, ys in history:
        ref.push(action, ys)
    step = r.agent.step()
    assert step.state == ref.state(step.features())


class StallingSource:
    def __init__(self, inner):
        self.inner = inner
        self.stalled = threading.Event()
        self.resume = threading.Event()

    def read(self):
        if self.stalled.is_set():
            self.resume.wait()
            self.stalled.clear()
        return self.inner.read()


def sim_source():
    world = world_mod.World(n_robots=1)
    world.reset(robots=[(0.0, 0.0, 0.0)], ball=(1.5, 0.2, 0.0, 0.0))
    return render_mod.SimFrameSource(world, 0)


def test_camera_stall_sends_stop_and_says_why(rig):
    source = StallingSource(sim_source())
    r = rig(source=source, threaded=True)
    for _ in range(40):
        r.agent.step()
    source.stalled.set()
    t0 = time.monotonic()
    while r.agent.stop_reason is None and time.monotonic() - t0 < 3.0:
        r.agent.step()
    assert r.agent.stop_reason.startswith("camera: no frame for")
    assert 0.45 <= time.monotonic() - t0 < 1.5
    assert r.agent.mode == "failsafe" and not r.agent.telemetry(time.monotonic()).camera_ok
    assert r.mcu.wait_for(lambda c: (c.v, c.phi) == (0, 0), 1.0) is not None
    source.resume.set()
    assert wait(lambda: r.agent.step() is not None, 3.0)
    assert r.agent.stop_reason is None and r.agent.mode == "explore"


def test_link_fault_sends_stop_and_says_why(rig):
    r = rig()
    r.agent.run(max_frames=10)
    r.mcu.stop()  # the cable is cut
    assert wait(lambda: r.agent.step() is None and r.agent.stop_reason is not None, 5.0)
    assert r.agent.stop_reason.startswith("link:")
    tel = r.agent.telemetry(time.monotonic())
    assert not tel.link_ok and tel.stop_reason.startswith("link:") and tel.mode == "failsafe"


def test_no_model_stop_mode(tmp_path, rig):
    r = rig()
    r.agent.config = make_config(tmp_path, "tcp/127.0.0.1:1", no_model="stop")
    assert r.agent.step().action == STOP_ACTION


def test_explorer_holds_actions():
    ex = Explorer(np.random.default_rng(0), 0.2, 0.5, 7)
    actions = [ex.act(t / 30) for t in range(300)]
    runs = np.diff(np.flatnonzero(np.diff(actions) != 0))
    assert len(set(actions)) == 7 and runs.min() >= 5  # held >= 0.2 s at 30 Hz (6 frames)


def test_a_pass_then_a_collision_in_one_step_still_ends_the_episode(rig, monkeypatch):
    r = rig()
    assert wait(lambda: r.agent.step() is not None, 3.0)
    events = [
        RefereeEvent(robot="r1", event="pass", reward=1.0, reset=False, t_s=1.0),
        RefereeEvent(robot="r1", event="collision", reward=-0.1, reset=False, t_s=1.0),
    ]
    monkeypatch.setattr(r.agent.stream, "take_events", lambda: events)
    record = r.agent.step()
    assert record.event == "pass" and record.reward == pytest.approx(0.9)
    monkeypatch.setattr(r.agent.stream, "take_events", lambda: events[1:] + events[1:])
    assert r.agent.step().event == "collision"


def test_the_agent_logs_a_status_line_each_interval(rig, caplog):
    caplog.set_level(logging.INFO, logger="cvarl.onboard.agent")
    r = rig(status_interval_s=0.5)
    end = time.monotonic() + 1.8
    while time.monotonic() < end:
        r.agent.step()
    lines = [rec.getMessage() for rec in caplog.records if ": status: " in rec.getMessage()]
    assert 2 <= len(lines) <= 4, lines
    assert re.search(
        r"loop \d+\.\d Hz, mode explore, camera ok, link ok, spool \d+ records, "
        r"ack lag \d+\.\d s, model none",
        lines[-1],
    ), lines[-1]
