"""A fleet whose start is interrupted stops the agents it had already started."""

import sys

import pytest

from cvarl.shared.zenoh_config import ZenohConfig
from cvarl.sim import fleet as fleet_module
from cvarl.sim.fleet import Fleet, FleetConfig, FleetRobot

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(60)]

#: Stands in for ``cvarl``: an agent that runs until it is stopped, never asking for frames.
SLEEPER = [sys.executable, "-c", "import time; time.sleep(120)"]


def test_ctrl_c_while_the_agents_come_up_stops_them(router, tmp_path, monkeypatch):
    config = FleetConfig(
        robots=(
            FleetRobot(id="r1", role="passer", config=str(tmp_path / "r1.toml")),
            FleetRobot(id="r2", role="shooter", config=str(tmp_path / "r2.toml")),
        ),
        run_dir=str(tmp_path / "run"),
        lockstep=True,
        zenoh=ZenohConfig(connect=(router[0],)),
    )
    fleet = Fleet(config, cli=SLEEPER)
    started = []

    def interrupted(channel, timeout_s):
        started.extend(fleet.agents)
        raise KeyboardInterrupt  # Ctrl-C while waiting for the agents' first asks

    monkeypatch.setattr(fleet_module.FrameChannel, "wait_ask", interrupted)
    with pytest.raises(KeyboardInterrupt), fleet:
        pytest.fail("the fleet started")
    assert len(started) == 2
    assert all(proc.poll() is not None for proc in started)  # stopped, not left running
    assert fleet.agents == [] and fleet.emulators == [] and fleet.channels == []
