"""A fleet whose start is interrupted stops the agents it had already started."""

import sys

import pytest

from cvarl.shared.errors import ConfigError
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


#: Stands in for ``cvarl``: an agent that refuses to start, saying why on stderr.
REFUSER = [
    sys.executable,
    "-c",
    "import sys; print('starting', file=sys.stderr); "
    "print('onboard: tls.ca_file /etc/cvarl/ca.pem: no such file', file=sys.stderr); "
    "sys.exit(1)",
]


@pytest.mark.parametrize("logged", [True, False], ids=["log_dir", "stderr"])
def test_an_agent_that_exits_at_start_is_reported_with_its_reason(router, tmp_path, logged):
    config = FleetConfig(
        robots=(
            FleetRobot(id="r1", role="passer", config=str(tmp_path / "r1.toml")),
            FleetRobot(id="r2", role="shooter"),
        ),
        run_dir=str(tmp_path / "run"),
        lockstep=True,
        log_dir=str(tmp_path / "logs") if logged else "",
        zenoh=ZenohConfig(connect=(router[0],)),
    )
    with pytest.raises(ConfigError) as refused, Fleet(config, cli=REFUSER):
        pytest.fail("the fleet started")
    said = str(refused.value)
    assert "agent r1 exited with 1" in said
    if logged:
        log = tmp_path / "logs" / "r1.log"
        assert f"its log {log} ends: onboard: tls.ca_file /etc/cvarl/ca.pem: no such file" in said
    else:
        assert "printed above" in said
