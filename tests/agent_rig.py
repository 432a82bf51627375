"""The onboard agent on a simulated robot: sim frames -> agent -> emulated MCU on a pty."""

import math

import numpy as np

from cvarl.firmware_bridge.emulator import Emulator
from cvarl.firmware_bridge.link import LinkConfig, MotorLink
from cvarl.onboard.agent import Agent
from cvarl.onboard.camera import SourceCamera
from cvarl.onboard.config import (
    AgentConfig,
    CameraConfig,
    ModelsConfig,
    OnboardConfig,
    SpoolConfig,
)
from cvarl.onboard.models import ModelManager, ModelStore
from cvarl.onboard.spool import Spool
from cvarl.onboard.stream import Stream
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.zenoh_config import ZenohConfig
from cvarl.sim import render as render_mod
from cvarl.sim import world as world_mod

ACTION_OF = {uv: i for i, uv in enumerate(ACTION_TABLE)}


def make_config(tmp_path, endpoint, **agent_kw):
    return OnboardConfig(
        robot="r1",
        camera=CameraConfig(source="code", stall_timeout_ms=500),
        zenoh=ZenohConfig(connect=(endpoint,), retry_s=0.2),
        models=ModelsConfig(dir=str(tmp_path / "models")),
        spool=SpoolConfig(dir=str(tmp_path / "spool"), resend_after_s=0.3),
        agent=AgentConfig(seed=1, telemetry_hz=20, **agent_kw),
    )


class Rig:
    """The agent on a simulated robot whose wheels obey the emulated MCU."""

    def __init__(self, tmp_path, keys, endpoint, source=None, threaded=False, **agent_kw):
        self.config = make_config(tmp_path, endpoint, **agent_kw)
        self.mcu = Emulator(link_path=str(tmp_path / "ttyMCU"))
        self.mcu.start()
        self.link = MotorLink(LinkConfig(port=self.mcu.port_path, control_hz=30.0))
        self.link.open()
        assert self.link.wait_connected(5.0)
        if source is None:
            world = world_mod.World(n_robots=2)
            world.reset(robots=[(0.0, 0.0, 0.0), (2.5, 1.5, math.pi)], ball=(1.5, 0.2, 0.0, 0.0))
            source = render_mod.SimFrameSource(
                world, 0, commands=lambda w: {0: ACTION_OF[self.mcu.applied()]}
            )
        store = ModelStore(self.config.models.dir, robot="r1", public_key=keys[1]).open()
        self.models = ModelManager(store, rng=np.random.default_rng(0))
        self.spool = Spool(self.config.spool.dir).open()
        self.stream = Stream(
            robot="r1",
            zenoh_cfg=self.config.zenoh,
            spool_cfg=self.config.spool,
            spool=self.spool,
            models=self.models,
        ).start()
        assert self.stream.wait_connected(5.0)
        self.camera = SourceCamera(source, self.config.camera).open()
        self.agent = Agent(
            self.config,
            camera=self.camera,
            motors=self.link,
            models=self.models,
            stream=self.stream,
            threaded_camera=threaded,
        )

    def close(self):
        self.agent.close()
        self.stream.close()
        self.spool.close()
        self.link.close()
        self.mcu.stop()
