"""The whole loop on loopback: a real agent streams, the daemon refits, signs and pushes."""

import dataclasses
import logging
import re
import threading
import time

import pytest
from agent_rig import Rig
from trainer_helpers import write_trainer_toml

from cvarl.offboard.trainer.config import RefitConfig, TrainerConfig, load_trainer_config
from cvarl.offboard.trainer.daemon import TrainerDaemon
from cvarl.offboard.trainer.health import last_refits
from cvarl.offboard.trainer.snapshots import SnapshotStore
from cvarl.offboard.trainer.store import Store
from cvarl.shared.bundle import load_public_key
from cvarl.shared.keys import Keys

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(300)]

SETTINGS = """
[refit]
min_samples = 1500
min_new_samples = 1000000
check_interval_s = 0.5
reply_timeout_s = 3.0
[training]
episodes = 20
eval_episodes = 5
checkpoints = 1
validation_episodes = 3
[executor]
workers = 1
"""


def wait(predicate, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.2)
    return False


def test_the_daemon_refits_from_the_stream_and_pushes_a_signed_model(tmp_path, router, client):
    config = write_trainer_toml(tmp_path, router[0], tasks={"r1": "shoot"}, extra=SETTINGS)
    (tmp_path / "robot").mkdir()
    robot = Rig(
        tmp_path / "robot", (None, load_public_key(tmp_path / "keys/trainer.pub")), router[0]
    )
    daemon = TrainerDaemon(load_trainer_config(config))
    thread = threading.Thread(target=daemon.run)
    thread.start()
    try:
        assert daemon.wait_ready(60.0)
        assert robot.agent.run(max_frames=1600) == 1600
        assert wait(
            lambda: robot.models.store.active is not None or daemon.counters.refits_failed,
            240.0,
        ), daemon.counters
        assert robot.models.store.active is not None, daemon.counters
        assert robot.agent.step().model_version == 1
        assert robot.agent.last_obs.mode == "greedy"
    finally:
        daemon.stop()
        thread.join(60.0)
        robot.close()
    assert not thread.is_alive()
    assert daemon.counters.pushed == [1] and daemon.counters.refits_failed == 0
    assert not list(client.liveliness().get(Keys().trainer_alive(), timeout=1.0))
    with Store(tmp_path / "trainer.db") as store:
        (model,) = store.models("r1")
        assert model.training["samples"] >= 1500 and set(model.objects) == {"ball", "goal"}
        assert [d.status for d in store.deployments("r1")] == ["pushed", "installed"]
        refit = last_refits(store)["r1"]  # what 'cvarl fleet status' shows
        assert (refit.version, refit.outcome, refit.samples) == (
            1,
            "pushed",
            model.training["samples"],
        )
        assert refit.detail == "installed v1" and refit.finished_s >= refit.started_s
        assert store.sample_count("r1") >= 1600 and store.integrity_check() == "ok"
    # The robot's camera snapshots were kept beside the store (for the MCAP export).
    snapshots = SnapshotStore(tmp_path / "snapshots.db", keep_per_robot=3600).open()
    try:
        kept = list(snapshots.rows("r1"))
    finally:
        snapshots.close()
    assert kept and all(
        row.boot == robot.agent.boot and row.jpeg[:2] == b"\xff\xd8" for row in kept
    )


@pytest.mark.parametrize(
    ("gate", "margin", "new", "active", "pushed"),
    [
        ("no_worse", 0.0, 0.5, 0.5, True),
        ("no_worse", 0.0, 0.4, 0.5, False),
        ("no_worse", 0.2, 0.4, 0.5, True),
        ("no_worse", 0.0, 0.1, None, True),
        ("always", 0.0, 0.0, 0.9, True),
        ("never", 0.0, 0.9, 0.1, False),
    ],
)
def test_the_gate_pushes_only_what_is_at_least_as_good(gate, margin, new, active, pushed):
    daemon = TrainerDaemon(TrainerConfig(refit=RefitConfig(gate=gate, gate_margin=margin)))
    assert daemon._gate({"success": new, "active_success": active}) is pushed


def test_the_daemon_logs_a_status_line_each_interval(tmp_path, router, caplog):
    caplog.set_level(logging.INFO, logger="cvarl.offboard.trainer.daemon")
    config = load_trainer_config(write_trainer_toml(tmp_path, router[0]))
    daemon = TrainerDaemon(dataclasses.replace(config, status_interval_s=0.5))
    (tmp_path / "robot").mkdir()
    robot = Rig(tmp_path / "robot", (None, None), router[0])
    thread = threading.Thread(target=daemon.run)
    thread.start()
    try:
        assert daemon.wait_ready(60.0)
        assert robot.agent.run(max_frames=60) == 60
        assert wait(lambda: daemon.ingest.counters.stored["r1"] >= 60, 20.0)
        assert wait(lambda: "status: 1 robots seen (r1), 0 samples" in caplog.text, 10.0)
    finally:
        daemon.stop()
        thread.join(60.0)
        robot.close()
    lines = [r.getMessage() for r in caplog.records if "trainer: status:" in r.getMessage()]
    stored = [int(re.search(r"(\d+) samples stored", line)[1]) for line in lines]
    assert sum(stored) == 60, lines
    assert all("refits 0 running, 0 queued" in line for line in lines)
