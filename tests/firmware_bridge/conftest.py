"""Fixtures: an emulated MCU on a pty, a raw pyserial host on it, a cuttable cable."""

import pytest
from fw_helpers import Cable, RawHost

from cvarl.firmware_bridge.emulator import Emulator


@pytest.fixture
def mcu(tmp_path):
    with Emulator(link_path=str(tmp_path / "ttyMCU")) as emulator:
        yield emulator


@pytest.fixture
def raw_host(mcu):
    host = RawHost(mcu.port_path)
    yield host
    host.close()


@pytest.fixture
def cable(mcu, tmp_path):
    bridge = Cable(mcu.device_path, str(tmp_path / "ttyCable"))
    yield bridge
    bridge.close()
