"""The daemon and a pin: a real agent streams, the refit passes the gate, nothing is pushed."""

import threading
import time

import pytest
from agent_rig import Rig
from trainer_helpers import write_trainer_toml

from cvarl.offboard.trainer.config import load_trainer_config
from cvarl.offboard.trainer.daemon import TrainerDaemon
from cvarl.offboard.trainer.health import last_refits
from cvarl.offboard.trainer.pins import current_pin, pin
from cvarl.offboard.trainer.store import Store
from cvarl.shared.bundle import load_public_key

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(300)]

SETTINGS = """
[refit]
min_samples = 1500
min_new_samples = 1000000
check_interval_s = 0.5
reply_timeout_s = 3.0
gate = "always"
[training]
episodes = 20
eval_episodes = 5
checkpoints = 1
validation_episodes = 3
[executor]
workers = 1
"""


def test_a_pinned_robot_gets_no_push_from_a_refit_that_passes_the_gate(tmp_path, router):
    config = write_trainer_toml(tmp_path, router[0], tasks={"r1": "shoot"}, extra=SETTINGS)
    with Store(tmp_path / "trainer.db") as store:  # set before the daemon opens the store
        pin(store, "r1", None, "test: hold r1 at no model")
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
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline and not (
            daemon.counters.held or daemon.counters.pushed or daemon.counters.refits_failed
        ):
            time.sleep(0.2)
    finally:
        daemon.stop()
        thread.join(60.0)
        robot.close()
    assert not thread.is_alive()
    assert daemon.counters.registered == [1] and daemon.counters.refits_failed == 0
    assert daemon.counters.pushed == [] and daemon.counters.held == [1]
    assert robot.models.store.active is None
    with Store(tmp_path / "trainer.db") as store:
        assert store.deployments("r1") == []
        refit = last_refits(store)["r1"]
        assert refit.outcome == "held"
        assert refit.detail == (
            "passed gate always, not pushed: r1 is pinned at none; "
            "'cvarl model unpin --robot r1' releases it"
        )
        assert current_pin(store, "r1").version is None  # the daemon leaves the pin alone
