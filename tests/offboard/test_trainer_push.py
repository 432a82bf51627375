"""Push, rollback and status through the commands, against a real onboard agent on loopback."""

import pytest
from agent_rig import Rig
from bundle_factory import random_bundle
from trainer_helpers import write_trainer_toml

from cvarl.offboard.trainer.keyfiles import load_signing_key
from cvarl.offboard.trainer.pins import current_pin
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
    text = out.out + out.err
    assert "vNone" not in text, text  # a missing version is said in words
    return code, text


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
    assert out.splitlines()[2].split()[:4] == ["r1", "moved", "forward", "2"], out
    assert "moved forward from v1 to v2: --to named a newer installed version" in out
    assert "rolled back" not in out.splitlines()[2]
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
    assert code == 1 and "older version" in out, out
    assert "v1 is below r1's highest v2 and no longer installed" in out  # never installed
    assert "'cvarl model rollback --robot r1 --to N'" in out
    assert out.splitlines()[2].split()[:4] == ["r1", "1", "refused", "2"]  # the robot's active
    code, out = run(capsys, "model", "push", "3", "--robot", "r1", *c)  # r2's model
    assert code == 1 and "fitted for robot r2" in out, out
    code, out = run(capsys, "model", "push", "9", "--robot", "r1", *c)
    assert code == 1 and "not registered" in out, out
    code, out = run(capsys, "model", "push", "3", "--robot", "r2", *c)  # r2 is offline
    assert code == 1 and "no reply" in out, out
    assert out.splitlines()[2].split()[:3] == ["r2", "3", "offline"], out
    code, out = run(capsys, "model", "rollback", "--robot", "r1", "--to", "7", *c)
    assert code == 1 and "not installed" in out and "refused the rollback to v7" in out, out
    assert out.splitlines()[2].split()[:3] == ["r1", "refused", "2"], out
    code, out = run(capsys, "model", "rollback", "--robot", "r2", "--to", "1", *c)
    assert code == 1 and "no reply to 'rollback'" in out, out
    assert out.splitlines()[2].split()[:2] == ["r2", "offline"], out
    assert agree(db, robot) == (2, 2, 2)
    with Store(db) as store:
        rejected = [d for d in store.deployments() if d.status == "rejected"]
    assert [(d.robot, d.version) for d in rejected] == [("r1", 1), ("r2", 3), ("r1", 7), ("r2", 1)]
    assert "no reply to 'rollback'" in rejected[3].reason
    assert "older version" in rejected[0].reason


def test_a_push_of_an_installed_older_version_points_to_rollback(fleet, capsys):
    config = fleet[0]
    c = ("--config", str(config))
    assert run(capsys, "model", "push", "1", "--robot", "r1", *c)[0] == 0
    assert run(capsys, "model", "push", "2", "--robot", "r1", *c)[0] == 0
    code, out = run(capsys, "model", "push", "1", "--robot", "r1", *c)
    assert code == 1, out
    assert (
        "v1 is still installed on r1 (active v2): 'cvarl model rollback --robot r1 --to 1'" in out
    )
    code, out = run(capsys, "model", "push", "2", "--robot", "r1", *c)
    assert code == 1 and "v2 is already active on r1" in out, out


@pytest.mark.parametrize(
    ("argv", "code", "said"),
    [
        (
            ("push", "latest", "--robot", "r9"),
            1,
            "no registered model of robot r9 matches 'latest'",
        ),
        (("push", "abc", "--robot", "r1"), 2, "VERSION: expected an integer from 1"),
        (("push", "1"), 2, "one of the arguments --robot --all is required"),
        (("push", "1", "--robot", "r1", "--all"), 2, "not allowed with argument"),
        (("rollback", "--robot", "r1", "--to", "0"), 2, "argument --to: expected an integer"),
        (("rollback", "--robot", "r1", "--to", "v0"), 2, "from 1 to 9223372036854775807 or"),
        (("pin", "--robot", "r1", "vx"), 2, "argument VERSION: expected an integer from 1"),
        (("pin", "v1"), 2, "the following arguments are required: --robot"),
    ],
)
def test_model_commands_exit_1_on_a_refusal_and_2_on_usage(fleet, capsys, argv, code, said):
    config = fleet[0]
    try:
        got, out = run(capsys, "model", *argv, "--config", str(config))
    except SystemExit as err:  # argparse's usage errors
        got, out = err.code, capsys.readouterr().err
    assert got == code and said in out, out
    assert "vNone" not in out and "None" not in out


def test_a_rollback_pins_the_robot_until_unpin_and_a_push_to_it_is_refused(fleet, capsys):
    config, robot, db = fleet
    c = ("--config", str(config))
    assert run(capsys, "model", "push", "v1", "--robot", "r1", *c)[0] == 0  # v1: a version
    assert run(capsys, "model", "push", "2", "--robot", "r1", *c)[0] == 0
    code, out = run(capsys, "model", "rollback", "--robot", "r1", "--to", "v1", *c)
    assert code == 0 and agree(db, robot) == (1, 1, 1), out
    assert out.splitlines()[2].split()[:3] == ["r1", "rolled", "back"], out
    assert (
        "r1 pinned at v1: the trainer pushes it no new version; "
        "'cvarl model unpin --robot r1' releases it" in out
    )
    with Store(db) as store:  # the pin is in the store: it outlives the trainer
        assert current_pin(store, "r1").version == 1
    code, out = run(capsys, "model", "push", "latest", "--robot", "r1", *c)
    assert code == 1 and agree(db, robot) == (1, 1, 1), out
    assert out.splitlines()[2].split()[:3] == ["r1", "2", "pinned"], out
    assert "'cvarl model pin --robot r1 v2' moves the pin there" in out
    code, out = run(capsys, "model", "pin", "--robot", "r1", "v2", *c)  # installed: activated
    assert code == 0 and agree(db, robot) == (2, 2, 2), out
    assert "r1 pinned at v2" in out
    code, out = run(capsys, "model", "unpin", "--robot", "r1", *c)
    assert code == 0 and "r1 released from v2" in out, out
    code, out = run(capsys, "model", "unpin", "--robot", "r1", *c)
    assert code == 0 and "r1 is not pinned; nothing to release" in out
    code, out = run(capsys, "model", "rollback", "--robot", "r1", "--no-pin", *c)
    assert code == 0 and agree(db, robot) == (1, 1, 1), out
    assert "r1 is not pinned (--no-pin)" in out
    with Store(db) as store:
        assert current_pin(store, "r1") is None
        pins = store.db.execute("SELECT version, pinned FROM pins ORDER BY id").fetchall()
    assert pins == [(1, 1), (2, 1), (2, 0)]
