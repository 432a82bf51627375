"""Push, rollback and status through the commands, against a real onboard agent on loopback."""

import pytest
from agent_rig import Rig
from bundle_factory import random_bundle
from trainer_helpers import write_trainer_toml

from cvarl.offboard.trainer.keyfiles import load_signing_key
from cvarl.offboard.trainer.registry import Registry
from cvarl.offboard.trainer.store import Store
from cvarl.shared.bundle import encode_bundle, load_public_key
from cvarl.shared.cli import main

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]


@pytest.fixture
def fleet(tmp_path, router):
    config = write_trainer_toml(tmp_path, router[0], extra="[refit]\nreply_timeout_s = 2.0")
    public = load_public_key(tmp_path / "keys" / "trainer.pub")
    (tmp_path / "robot").mkdir()
    robot = Rig(tmp_path / "robot", (None, public), router[0])
    key = load_signing_key(tmp_path / "keys" / "trainer.key")
    with Store(tmp_path / "trainer.db") as store:
        registry = Registry(tmp_path / "bundles", store, key)
        for version, robot_id in ((1, "r1"), (2, "r1"), (3, "r2")):
            registry.register(
                bundle=encode_bundle(random_bundle(robot=robot_id, version=version, seed=version)),
                parent=None,
                objects={"ball": {"l": 2, "n": 2}},
                training={"samples": 0},
                evaluation={"success": 0.1 * version, "active_success": None},
            )
    yield config, robot, tmp_path / "trainer.db"
    robot.close()


def run(capsys, *argv):
    code = main([*argv])
    out = capsys.readouterr()
    return code, out.out + out.err


def agree(db, robot):
    """The version the deployments table says r1 runs, and the one the agent acts on."""
    with Store(db) as store:
        recorded = store.active_version("r1")
    return recorded, robot.models.store.active.version, robot.agent.step().model_version


def test_push_rollback_status_keep_the_table_and_the_robot_in_agreement(fleet, capsys):
    config, robot, db = fleet
    c = ("--config", str(config))
    code, out = run(capsys, "model", "push", "1", "--robot", "r1", *c)
    assert code == 0 and "installed" in out, out
    assert agree(db, robot) == (1, 1, 1)
    code, out = run(capsys, "model", "push", "latest", "--robot", "r1", *c)
    assert code == 0 and agree(db, robot) == (2, 2, 2)
    code, out = run(capsys, "model", "rollback", "--robot", "r1", *c)
    assert code == 0 and agree(db, robot) == (1, 1, 1)
    code, out = run(capsys, "model", "status", *c)
    assert code == 0 and "r1" in out and "yes" in out, out
    code, out = run(capsys, "model", "rollback", "--robot", "r1", "--to", "2", *c)
    assert code == 0 and agree(db, robot) == (2, 2, 2)
    code, out = run(capsys, "model", "list", *c)
    assert code == 0 and all(f"\n{v} " in out for v in (1, 2, 3)), out
    with Store(db) as store:
        statuses = [(d.version, d.status) for d in store.deployments("r1")]
    assert statuses == [
        (1, "pushed"),
        (1, "installed"),
        (2, "pushed"),
        (2, "installed"),
        (1, "rolled_back"),
        (2, "rolled_back"),
    ]


def test_refused_pushes_show_the_reason_and_exit_non_zero(fleet, capsys):
    config, robot, db = fleet
    c = ("--config", str(config))
    assert run(capsys, "model", "push", "2", "--robot", "r1", *c)[0] == 0
    code, out = run(capsys, "model", "push", "1", "--robot", "r1", *c)  # older than v2
    assert code != 0 and "older version" in out, out
    code, out = run(capsys, "model", "push", "3", "--robot", "r1", *c)  # r2's model
    assert code != 0 and "fitted for robot r2" in out, out
    code, out = run(capsys, "model", "push", "9", "--robot", "r1", *c)
    assert code != 0 and "not registered" in out, out
    code, out = run(capsys, "model", "push", "3", "--robot", "r2", *c)  # r2 is offline
    assert code != 0 and "no reply" in out, out
    code, out = run(capsys, "model", "rollback", "--robot", "r1", "--to", "7", *c)
    assert code != 0 and "not installed" in out, out
    code, out = run(capsys, "model", "rollback", "--robot", "r2", "--to", "1", *c)
    assert code != 0 and "no reply to 'rollback'" in out, out
    assert agree(db, robot) == (2, 2, 2)
    with Store(db) as store:
        rejected = [d for d in store.deployments() if d.status == "rejected"]
    assert [(d.robot, d.version) for d in rejected] == [("r1", 1), ("r2", 3), ("r1", 7), ("r2", 1)]
    assert "no reply to 'rollback'" in rejected[3].reason
    assert "older version" in rejected[0].reason
