"""``cvarl fleet status`` on loopback: each robot's state and why, and what the store holds.

Online and offline for each reason, telemetry, samples against the refit rule, versions,
the last refit and the refusals by category.
The trainer's ingest runs for real (it stores what the robots publish); each robot is a
Zenoh client session that publishes as a robot does and serves its model queryable the way
the test needs: answering, holding the query, or replying with an error.
"""

import json
import time

import pytest
import zenoh
from bundle_factory import random_bundle
from message_factory import telemetry
from trainer_helpers import obs, write_trainer_toml
from zenoh_helpers import wait_token, zconf

from cvarl.offboard.trainer.health import (
    end_refit,
    last_refits,
    last_telemetry,
    note_refit,
    start_refit,
)
from cvarl.offboard.trainer.ingest import Ingest
from cvarl.offboard.trainer.keyfiles import load_signing_key
from cvarl.offboard.trainer.pins import pin
from cvarl.offboard.trainer.registry import Registry
from cvarl.offboard.trainer.store import Store
from cvarl.shared.bundle import encode_bundle
from cvarl.shared.cli import main
from cvarl.shared.keys import Keys
from cvarl.shared.messages import ModelReply, encode

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]
KEYS = Keys()
SETTINGS = "[refit]\nmin_samples = 100\nmin_new_samples = 70\nreply_timeout_s = 1.0"
#: r1 at step 59 (frames 60) of boot b1, of which the trainer has 0..49: 10 steps unacked.
TELEMETRY = telemetry(
    boot="b1", t_s=2.0, frames=60, loop_hz=29.5, spool_records=7, stop_reason=None
)


def wait(predicate, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def stored(db, samples):
    with Store(db) as store:
        return store.sample_count("r1") == samples and "r1" in last_telemetry(store)


@pytest.fixture
def fleet(tmp_path, router, client):
    """r1 answers, r2 holds its queries, r4 replies with an error, r3 (in [tasks]) is away."""
    config = write_trainer_toml(
        tmp_path, router[0], tasks={"r1": "pass", "r3": "shoot"}, extra=SETTINGS
    )
    db = tmp_path / "trainer.db"
    with Store(db) as store:
        registry = Registry(
            tmp_path / "bundles", store, load_signing_key(tmp_path / "keys/trainer.key")
        )
        for version in (1, 2):
            registry.register(
                bundle=encode_bundle(random_bundle(robot="r1", version=version, seed=version)),
                parent=None,
                objects={"ball": {"l": 2, "n": 2}},
                training={"samples": 0},
                evaluation={"success": 0.5, "active_success": None},
            )
        end_refit(store, start_refit(store, "r1", 2, 30), "held", "gate no_worse")
        pin(store, "r1", 2, "test: r1 held at v2")
    reply = ModelReply(
        robot="r1", op="status", ok=True, reason="active", active_version=2, versions=(1, 2)
    )
    held = []
    answers = {
        "r1": lambda q: q.reply(KEYS.model("r1"), encode(reply)),
        "r2": held.append,
        "r4": lambda q: q.reply_err(b"r4: model query failed: disk gone"),
    }
    ingest = Ingest(client, db, keys=KEYS).start()
    with zenoh.open(zconf("client", connect=[router[0]])) as robots:
        declared = []
        for robot, answer in answers.items():
            declared.append(robots.declare_queryable(KEYS.model(robot), answer))
            declared.append(robots.liveliness().declare_token(KEYS.alive(robot)))
        for robot in answers:
            assert wait_token(client, KEYS.alive(robot), 10.0)
        for seq in range(50):
            robots.put(KEYS.obs("r1"), encode(obs(seq)))
        robots.put(KEYS.telemetry("r1"), encode(TELEMETRY))
        robots.put(KEYS.obs("r1"), b"\xc1")  # not msgpack
        robots.put(KEYS.obs("r1"), encode(obs(50, robot="r2")))  # r2's record on r1's key
        assert wait(lambda: stored(db, 50)), "the ingest did not store r1's stream"
        yield config
        for query in held:
            query.drop()
        for thing in declared:
            thing.undeclare()
    ingest.stop()


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    assert "vNone" not in out.out + out.err
    return code, out.out


def test_fleet_status_json_tells_each_robot_state_and_why(fleet, capsys):
    code, out = run(capsys, "fleet", "status", "--json", "--config", str(fleet))
    assert code == 1  # some robots are offline
    view = json.loads(out)
    robots = {r["robot"]: r for r in view["robots"]}
    assert sorted(robots) == ["r1", "r2", "r3", "r4"]
    r1 = robots["r1"]
    assert r1["online"] and r1["offline_reason"] is None and r1["active_version"] == 2
    assert r1["state"] == "online" and r1["warnings"] == ["link fault"]
    assert r1["pin"]["version"] == 2 and r1["pin"]["reason"] == "test: r1 held at v2"
    assert (r1["loop_hz"], r1["camera_ok"], r1["link_ok"], r1["mode"]) == (
        29.5,
        True,
        False,
        "explore",
    )
    assert r1["spool_records"] == 7
    # steps 50..59 are not stored: timed at the robot's loop rate, never t_s against t_s
    assert (r1["ack_lag_steps"], r1["ack_lag_s"]) == (10, pytest.approx(10 / 29.5))
    assert 0 <= r1["telemetry_age_s"] < 60
    # the last refit started at 30 samples: 20 new of the 70 that start the next
    assert (r1["samples"], r1["samples_since_refit"], r1["samples_for_refit"]) == (50, 20, 70)
    assert r1["latest_version"] == 2
    assert r1["last_refit"]["outcome"] == "held" and r1["last_refit"]["version"] == 2
    assert robots["r2"]["offline_reason"] == "no reply"
    assert "within 1.0 s (Timeout)" in robots["r2"]["detail"]
    assert robots["r3"]["offline_reason"] == "no token"
    assert robots["r3"]["samples_for_refit"] == 100  # no refit yet: min_samples
    assert robots["r3"]["telemetry_age_s"] is None
    assert robots["r4"]["offline_reason"] == "unreadable reply"
    assert "disk gone" in robots["r4"]["detail"]
    assert robots["r4"]["samples_for_refit"] is None  # not in [tasks]
    assert robots["r4"]["state"] == "offline" and robots["r4"]["pin"] is None
    assert view["refusal_totals"] == {"not_msgpack": 1, "wrong_robot": 1}
    (refused,) = view["refusals"]
    assert refused["robot"] == "r1" and "on the key of robot 'r1'" in refused["last_reason"]


def test_fleet_status_table_shows_the_same(fleet, capsys):
    code, out = run(capsys, "fleet", "status", "--config", str(fleet))
    assert code == 1
    robots, refused = out.split("payloads the trainer refused:")
    lines = {line.split()[0]: line for line in robots.splitlines()[2:] if line}
    assert "online" in lines["r1"] and "29.5 Hz" in lines["r1"] and "fault" in lines["r1"]
    assert "0.34 s" in lines["r1"] and "link fault" in lines["r1"]
    assert lines["r1"].split()[14:17] == ["v2", "v2", "(0"]  # active v2, pinned at v2
    assert "20/70" in lines["r1"] and "v2 held" in lines["r1"]
    assert "offline: no reply" in lines["r2"]
    assert "offline: no token" in lines["r3"] and "never" in lines["r3"]
    assert "offline: unreadable reply" in lines["r4"] and "(not learned)" in lines["r4"]
    assert "not_msgpack 1, wrong_robot 1" in refused


def test_model_status_tells_offline_from_no_reply(fleet, capsys):
    code, out = run(capsys, "model", "status", "--config", str(fleet))
    assert code == 1
    states = {line.split()[0]: line.split()[1:3] for line in out.splitlines()[2:]}
    assert states["r1"][0] == "online" and states["r2"] == ["no", "reply"]
    assert states["r4"] == ["unreadable", "reply"]
    code, out = run(capsys, "model", "status", "--robot", "r3", "--config", str(fleet))
    assert code == 1 and out.splitlines()[2].split()[:2] == ["r3", "offline"]


def test_a_running_refits_phase_is_kept_until_it_ends(tmp_path):
    with Store(tmp_path / "t.db") as store:
        refit = start_refit(store, "r1", 3, 100)
        note_refit(store, refit, "train 600/1500 episodes, ~45 s left")
        assert last_refits(store)["r1"].detail == "train 600/1500 episodes, ~45 s left"
        end_refit(store, refit, "held", "worse than active")
        note_refit(store, refit, "evaluate")  # too late: an ended refit keeps its outcome
        row = last_refits(store)["r1"]
        assert (row.outcome, row.detail) == ("held", "worse than active")
