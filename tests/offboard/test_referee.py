"""cvarl referee: an operator's calls on the wire, through a robot's agent into the store."""

import io
import time

import pytest
import zenoh
from agent_rig import Rig
from trainer_helpers import wait
from zenoh_helpers import zconf

from cvarl.offboard.referee import OperatorReferee, events_of
from cvarl.offboard.trainer.ingest import Ingest, IngestConfig
from cvarl.offboard.trainer.store import Store
from cvarl.shared.cli import main
from cvarl.shared.errors import ConfigError
from cvarl.shared.keys import Keys
from cvarl.shared.messages import RefereeEvent, decode

KEYS = Keys()
ROLES = {"r1": "pass", "r2": "shoot"}
ROBOTS = ["--robot", "r1=pass", "--robot", "r2=shoot"]


def told(events):
    return [(e.robot, e.event, e.reward, e.reset) for e in events]


@pytest.mark.parametrize(
    ("call", "expected"),
    [
        ("goal", [("r1", "goal", 0.0, True), ("r2", "goal", 1.0, True)]),
        ("pass", [("r1", "pass", 1.0, False), ("r2", "pass_received", 0.0, False)]),
        ("out", [("r1", "out", 0.0, True), ("r2", "out", 0.0, True)]),
        ("reset", [("r1", "timeout", 0.0, True), ("r2", "timeout", 0.0, True)]),
    ],
)
def test_each_call_gives_every_robot_the_simulators_event_for_its_role(call, expected):
    events = events_of(call, ROLES, 12.5)
    assert told(events) == expected and {e.t_s for e in events} == {12.5}


@pytest.mark.parametrize(
    ("call", "roles", "message"),
    [
        ("kick", ROLES, "expected one of"),
        ("pass", {"r2": "shoot"}, "needs a passer and a shooter"),
    ],
)
def test_a_call_that_cannot_be_made_is_refused(call, roles, message):
    with pytest.raises(ConfigError, match=message):
        events_of(call, roles, 0.0)


@pytest.fixture
def heard(client):
    """RefereeEvents arriving on every robot's referee key, decoded: (key, event)."""
    got = []
    sub = client.declare_subscriber(
        f"{KEYS.prefix}/referee/*",
        lambda s: got.append((str(s.key_expr), decode(s.payload.to_bytes(), RefereeEvent))),
    )
    yield got
    sub.undeclare()


@pytest.mark.zenoh
@pytest.mark.timeout(30)
def test_a_one_shot_call_puts_each_robots_event_on_its_key(router, heard, capsys):
    before = time.time()
    assert main(["referee", *ROBOTS, "--connect", router[0], "goal"]) == 0
    assert wait(lambda: len(heard) == 2, 5.0)
    assert [key for key, _ in heard] == [KEYS.referee("r1"), KEYS.referee("r2")]
    assert told(e for _, e in heard) == [("r1", "goal", 0.0, True), ("r2", "goal", 1.0, True)]
    assert all(before <= e.t_s <= time.time() for _, e in heard)  # Unix time
    assert "r2 goal 1 (trial ends" in capsys.readouterr().out


@pytest.mark.zenoh
@pytest.mark.timeout(30)
def test_interactive_keys_from_a_pipe_are_published_in_order(router, heard, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO("p\nkick\ng\nreset\nq\no\n"))
    assert main(["referee", *ROBOTS, "--connect", router[0]]) == 0
    assert wait(lambda: len(heard) == 6, 5.0)
    time.sleep(0.3)  # nothing after q
    events = [e.event for _, e in heard if e.robot == "r2"]
    assert events == ["pass_received", "goal", "timeout"]
    assert "'kick': expected one of" in capsys.readouterr().out


def test_a_bad_call_or_role_is_a_usage_error_before_connecting(capsys):
    argv = ["referee", "--robot", "r2=shoot", "--connect", "tcp/127.0.0.1:9", "pass"]
    assert main(argv) == 2  # refused before trying the unreachable router
    assert main(["referee", "--robot", "r1=keeper", "goal"]) == 2
    assert "expected ID=TASK" in capsys.readouterr().err


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_a_call_reaches_the_store_through_the_robots_agent(tmp_path, keys, router):
    robot = Rig(tmp_path, keys, router[0])
    with zenoh.open(zconf("client", connect=[router[0]])) as session:
        ingest = Ingest(
            session, tmp_path / "t.db", keys=KEYS, config=IngestConfig(ack_repeat_s=0.2)
        ).start()
        try:
            referee = OperatorReferee(session, KEYS, {"r1": "shoot"})
            robot.agent.run(max_frames=5)
            assert told(referee.call("goal")) == [("r1", "goal", 1.0, True)]
            scored = None
            deadline = time.monotonic() + 5.0
            while scored is None and time.monotonic() < deadline:
                step = robot.agent.step()
                scored = step if step.event is not None else None
            assert (scored.reward, scored.event) == (1.0, "goal")
            robot.agent.run(max_frames=5)
            last = robot.agent.last_obs.seq
            assert wait(lambda: ingest.counters.stored.get("r1", 0) > last, 10.0)
        finally:
            ingest.stop()
            robot.close()
    with Store(tmp_path / "t.db") as store:
        rows = [(s["seq"], s["reward"], s["event"]) for s in store.iter_samples("r1")]
        (episode, *rest) = store.episodes("r1")
    assert [row for row in rows if row[2] is not None] == [(scored.seq, 1.0, "goal")]
    assert (episode["last_seq"], episode["event"], episode["return"]) == (scored.seq, "goal", 1.0)
    assert rest and rest[0]["first_seq"] == scored.seq + 1
