import os
import re
import threading
import tty
from pathlib import Path

import pytest
from fw_helpers import wait_until

from cvarl.firmware_bridge.emulator import Emulator, EmulatorConfig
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
    assert re.search(r"received \d+ frames, dropped none, unexpected 0; deadman trips 0", out)


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["emulate", "--deadman-ms", "0"], "argument --deadman-ms: expected an integer from 10"),
        (["emulate", "--duration-s", "-1"], "argument --duration-s: expected a number > 0"),
        (["emulate", "--protocol-version", "256"], "from 0 to 255, got '256'"),
        (["emulate", "--battery-mv", "lots"], "argument --battery-mv: expected an integer"),
        (["ping", "--port", "x", "--count", "0"], "argument --count: expected an integer from 1"),
        (["ping", "--port", "x", "--timeout-ms", "-5"], "argument --timeout-ms: expected"),
        (["ping", "--port", "x", "--baud", "9e9"], "argument --baud: expected an integer"),
        (["ping", "--port", "x", "--interval-ms", "0"], "argument --interval-ms: expected"),
    ],
)
def test_numeric_options_are_range_checked(argv, expected, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["firmware", *argv])
    assert exit_.value.code == 2
    assert expected in capsys.readouterr().err


def test_ping_a_silent_mcu_says_nothing_came_back(capsys):
    master, slave = os.openpty()  # a port nobody answers on
    tty.setraw(slave)
    port = os.ttyname(slave)
    try:
        assert main(["firmware", "ping", "--port", port, "--timeout-ms", "300"]) == 1
    finally:
        os.close(master)
        os.close(slave)
    out = capsys.readouterr().out
    assert f"no MCU on {port}: no reply within 300 ms on {port} (nothing received)" in out
    assert "check the wiring, the baud rate (115200) and that the MCU firmware runs" in out
    assert "frames dropped by reason: none" in out and "connecting" not in out


def test_ping_an_mcu_of_another_protocol_version_names_both(capsys):
    with Emulator(EmulatorConfig(protocol_version=3)) as mcu:
        assert main(["firmware", "ping", "--port", mcu.port_path, "--timeout-ms", "300"]) == 1
    out = capsys.readouterr().out
    assert f"the MCU on {mcu.port_path} speaks protocol version 3, this host speaks 1" in out
    assert "frames dropped by reason: version 1" in out


def test_ping_a_noisy_line_shows_the_drops_by_reason(mcu, cable, capsys):
    done = threading.Event()

    def noise():  # a short span and one with a bad CRC, every 30 ms while ping runs
        while not done.wait(0.03):
            cable.inject_rx(b"\x01\x02\x03\x00" + bytes([0x41] * 20) + b"\x00")

    thread = threading.Thread(target=noise)
    thread.start()
    try:
        argv = ["firmware", "ping", "--port", cable.path, "--count", "20"]
        assert main(argv) == 0
    finally:
        done.set()
        thread.join()
    line = next(x for x in capsys.readouterr().out.splitlines() if "dropped by reason" in x)
    assert re.search(r"short [1-9]", line) and re.search(r"crc [1-9]", line), line
    assert "unexpected 0, reconnects 0" in line


def _emulate(path, duration_s="0.3"):
    return main(["firmware", "emulate", "--link", str(path), "--duration-s", duration_s])


def test_emulate_refuses_to_replace_a_regular_file(tmp_path, capsys):
    path = tmp_path / "ttyMCU"
    content = b"calibration data that must survive\n" + bytes(range(256))
    path.write_bytes(content)
    before = os.lstat(path)
    assert _emulate(path) == 1  # what is at the path, not the command line
    assert path.read_bytes() == content and not path.is_symlink()
    assert os.lstat(path).st_ino == before.st_ino  # the same file, not a copy
    err = capsys.readouterr().err
    assert f"link path {path}: it exists and is a regular file of {len(content)} bytes" in err
    assert "left as it was" in err
    assert sorted(os.listdir(tmp_path)) == ["ttyMCU"]  # no temporary link left behind


def test_emulate_refuses_a_folder_and_a_symlink_to_a_file(tmp_path, capsys):
    folder = tmp_path / "folder"
    folder.mkdir()
    (folder / "keep").write_text("kept")
    target = tmp_path / "data.txt"
    target.write_text("kept too")
    link = tmp_path / "ttyLink"
    link.symlink_to(target)
    assert _emulate(folder) == 1
    assert _emulate(link) == 1
    assert (folder / "keep").read_text() == "kept"
    assert os.readlink(link) == str(target) and target.read_text() == "kept too"
    err = capsys.readouterr().err
    assert "it exists and is a folder" in err
    assert f"it exists and is a symlink to {target}, which is not a pty" in err
    assert _emulate(tmp_path / "missing" / "ttyMCU") == 1
    said = f"its folder {tmp_path / 'missing'} does not exist; make it or pass another path"
    assert said in capsys.readouterr().err


def test_emulate_replaces_a_dangling_pty_link_and_removes_only_its_own(tmp_path, capsys):
    path = str(tmp_path / "ttyMCU")
    os.symlink("/dev/pts/999999", path)  # left by an emulator that was killed
    codes = []
    thread = threading.Thread(target=lambda: codes.append(_emulate(path, "1.5")))
    thread.start()
    assert wait_until(lambda: os.readlink(path) != "/dev/pts/999999")
    assert os.readlink(path).startswith("/dev/pts/")
    # Someone puts a file where the link was while the emulator runs: it must survive exit.
    replacement = tmp_path / "new"
    replacement.write_text("not the emulator's")
    os.replace(replacement, path)
    thread.join()
    assert codes == [0]
    assert Path(path).read_text() == "not the emulator's"
    assert "emulating the motor MCU" in capsys.readouterr().out
