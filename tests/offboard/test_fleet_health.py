"""``cvarl fleet status`` on a real agent: ack lag on the robot's own clock, then stale.

The agent's frames come from the simulator (ObsAction ``t_s`` is sim time from 0) while
its telemetry is stamped on the host's monotonic clock: an ack lag that set one against
the other read the host's uptime.
"""

import json
import time

import pytest
from agent_rig import Rig
from trainer_helpers import wait, write_trainer_toml

from cvarl.offboard.trainer.health import last_telemetry
from cvarl.offboard.trainer.ingest import Ingest
from cvarl.offboard.trainer.store import Store
from cvarl.shared.cli import main
from cvarl.shared.keys import Keys

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]
FRAMES = 90


def acked_and_reported(db, boot):
    """Every frame acked, and a telemetry of the boot stored."""
    with Store(db) as store:
        received = last_telemetry(store).get("r1")
        return store.acks().get(("r1", boot)) == FRAMES - 1 and (
            received is not None and received[1].boot == boot
        )


def telemetry_age_s(db):
    with Store(db) as store:
        return time.time() - last_telemetry(store)["r1"][0]


def status(capsys, config, *options):
    code = main(["fleet", "status", "--robot", "r1", *options, "--config", str(config)])
    return code, capsys.readouterr().out


def test_current_acks_lag_under_a_second_and_stopped_telemetry_is_stale(
    tmp_path, router, client, capsys
):
    config = write_trainer_toml(tmp_path, router[0], extra="[refit]\nreply_timeout_s = 2.0")
    db = tmp_path / "trainer.db"
    (tmp_path / "robot").mkdir()
    ingest = Ingest(client, db, keys=Keys()).start()
    robot = Rig(tmp_path / "robot", (None, None), router[0])
    try:
        assert robot.agent.run(max_frames=FRAMES) == FRAMES
        assert wait(lambda: acked_and_reported(db, robot.agent.boot), 30.0)
        code, out = status(capsys, config, "--json", "--loop-target-hz", "1")
        (r1,) = json.loads(out)["robots"]
        assert r1["state"] == "online" and r1["warnings"] == [], r1
        assert r1["ack_lag_s"] is not None and 0.0 <= r1["ack_lag_s"] < 1.0, r1
        assert code == 0, r1
        # The agent stepped its last: no telemetry comes any more, its session lives on.
        assert wait(lambda: telemetry_age_s(db) > 1.0, 10.0)
        code, out = status(capsys, config, "--json", "--stale-after-s", "1")
        (r1,) = json.loads(out)["robots"]
        assert code == 1 and r1["state"] == "stale" and not r1["online"], r1
        assert r1["offline_reason"] is None  # it still answers its queries
        code, out = status(capsys, config, "--stale-after-s", "1")
        assert code == 1 and "stale (last seen " in out and " s ago)" in out, out
    finally:
        robot.close()
        ingest.stop()
