import os
import re
import threading

import pytest
from fw_helpers import wait_until

from cvarl.shared.cli import main

pytestmark = pytest.mark.timeout(30)


def test_ping_an_emulated_mcu(mcu, capsys):
    assert main(["firmware", "ping", "--port", mcu.port_path, "--count", "3"]) == 0
    out = capsys.readouterr().out
    assert "firmware 1.0, deadman 250 ms" in out
    acked = re.search(r"(\d+) heartbeats acked \(wanted 3\)", out)
    assert acked and int(acked.group(1)) >= 3
    assert "battery 12000 mV, faults none" in out


def test_ping_with_no_mcu_says_so(tmp_path, capsys):
    port = str(tmp_path / "ttyNone")
    assert main(["firmware", "ping", "--port", port, "--timeout-ms", "300"]) == 1
    assert f"no MCU on {port}: cannot open" in capsys.readouterr().out


def test_emulate_serves_a_ping_and_cleans_up(tmp_path, capsys):
    path = str(tmp_path / "ttyMCU")
    codes = []
    emulate = ["firmware", "emulate", "--link", path, "--duration-s", "1.5"]
    thread = threading.Thread(target=lambda: codes.append(main(emulate)))
    thread.start()
    assert wait_until(lambda: os.path.lexists(path))
    assert main(["firmware", "ping", "--port", path, "--count", "2"]) == 0
    thread.join()
    assert codes == [0] and not os.path.lexists(path)
    out = capsys.readouterr().out
    assert "emulating the motor MCU on /dev/" in out and "applied v=+0 phi=+0 (stopped" in out


def test_emulate_rejects_a_bad_option():
    assert main(["firmware", "emulate", "--deadman-ms", "0"]) == 2
