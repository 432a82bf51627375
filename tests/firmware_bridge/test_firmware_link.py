import os
import select
import statistics
import threading
import time
import tty

import pytest
import serial
from fw_helpers import PERIOD_S, wait_until

from cvarl.firmware_bridge.emulator import Emulator
from cvarl.firmware_bridge.errors import LinkConfigError, MotorLinkError
from cvarl.firmware_bridge.link import LinkConfig, MotorLink, write_all
from cvarl.firmware_bridge.protocol import (
    FAULT_LOW_BATTERY,
    FAULT_MOTOR,
    STATE_DEADMAN,
    STATE_DRIVING,
    STATE_STOPPED,
)
from cvarl.shared.actions import ACTION_TABLE

pytestmark = pytest.mark.timeout(60)

DEADMAN_S = 0.25


@pytest.fixture
def link(mcu):
    # Generous timeouts: a 2-core machine shared by others can stall a thread for 100s of ms.
    config = LinkConfig(port=mcu.port_path, ack_timeout_ms=1000, hello_timeout_ms=1000)
    with MotorLink(config) as motor_link:
        assert motor_link.wait_connected(3.0), motor_link.fault
        yield motor_link


def test_drive_is_applied_within_one_period_acked_and_in_telemetry(mcu, link):
    latencies, next_tick = [], time.monotonic()
    for step in range(30):
        v, phi = ACTION_TABLE[step % len(ACTION_TABLE)]
        sent_s = time.monotonic()
        seq = link.drive(v, phi)
        applied = mcu.wait_for(lambda c, s=seq: c.seq == s, timeout_s=1.0)
        assert applied is not None and (applied.v, applied.phi) == (v, phi)
        latencies.append(applied.since_s - sent_s)
        next_tick += PERIOD_S
        time.sleep(max(0.0, next_tick - time.monotonic()))
    latencies.sort()
    assert latencies[int(0.9 * len(latencies))] <= PERIOD_S, latencies
    assert latencies[-1] < DEADMAN_S
    assert wait_until(lambda: link.stats().acked >= 30)
    stats = link.stats()
    assert stats.drives_sent == 30 and stats.resyncs == 0 and stats.rtt_ms_median < 30
    assert wait_until(lambda: link.telemetry().applied_seq == seq)
    telemetry = link.telemetry()
    assert (telemetry.v, telemetry.phi, telemetry.state) == (v, phi, STATE_DRIVING)
    assert link.fault is None


def test_heartbeats_keep_an_idle_link_alive(mcu, link):
    link.drive(1, 0, ttl_ms=1000)
    time.sleep(0.6)  # no drive() for 2.4 deadman deadlines
    assert mcu.command().state == STATE_DRIVING
    stats = link.stats()
    assert 3 <= stats.heartbeats_sent <= 8 and stats.connected
    assert mcu.stats().deadman_trips == 0


def test_close_sends_stop(mcu):
    with MotorLink(LinkConfig(port=mcu.port_path)) as motor_link:
        assert motor_link.wait_connected(3.0)
        seq = motor_link.drive(1, 1, ttl_ms=1000)
        assert mcu.wait_for(lambda c: c.seq == seq, timeout_s=1.0)
    assert mcu.command().state == STATE_STOPPED and mcu.applied() == (0, 0)
    with pytest.raises(MotorLinkError, match="not open"):
        motor_link.drive(1, 0)


def test_deadman_fires_when_the_host_line_is_cut_and_the_link_reports_it(mcu, cable):
    config = LinkConfig(port=cable.path)
    with MotorLink(config) as motor_link:
        assert motor_link.wait_connected(3.0)
        seq = motor_link.drive(1, 0, ttl_ms=1000)
        assert mcu.wait_for(lambda c: c.seq == seq, timeout_s=1.0)
        cable.tx_cut.set()
        stopped = mcu.wait_for(lambda c: c.state == STATE_DEADMAN, timeout_s=2.0)
        assert stopped is not None and mcu.applied() == (0, 0)
        silence_s = stopped.since_s - mcu.stats().last_alive_s
        assert DEADMAN_S <= silence_s <= DEADMAN_S + PERIOD_S
        assert wait_until(lambda: not motor_link.connected, timeout_s=2.0)
        assert "no ACK" in motor_link.fault or "HELLO_REPLY" in motor_link.fault
        assert wait_until(lambda: motor_link.telemetry().state == STATE_DEADMAN, timeout_s=2.0)
        cable.tx_cut.clear()
        assert motor_link.wait_connected(5.0)
        assert motor_link.stats().reconnects >= 1 and motor_link.stats().ack_timeouts >= 1
        seq = motor_link.drive(-1, 0)
        assert mcu.wait_for(lambda c: c.seq == seq, timeout_s=1.0)


def test_noise_on_the_line_is_counted_and_survived(mcu, cable):
    with MotorLink(LinkConfig(port=cable.path)) as motor_link:
        assert motor_link.wait_connected(3.0)
        for _ in range(20):
            cable.inject_rx(b"\x00\x05\x01\x02\x03\x04\x81\x81\x81\x00")  # bad CRC
            cable.inject_rx(b"\x42" * 80 + b"\x00")  # oversize
            seq = motor_link.drive(0, 1)
            time.sleep(0.01)
        assert mcu.wait_for(lambda c: c.seq == seq, timeout_s=1.0)
        stats = motor_link.stats()
        assert stats.connected and stats.crc_errors >= 1 and stats.resyncs >= 20
        assert stats.rx_rejected["oversize"] >= 1


def test_unplug_and_replug_at_the_same_path(tmp_path):
    path = str(tmp_path / "ttyMCU")
    first = Emulator(link_path=path)
    first.start()
    second = Emulator(link_path=path)
    motor_link = MotorLink(LinkConfig(port=path))
    motor_link.open()
    assert motor_link.wait_connected(3.0)
    events = {}

    def technician():
        time.sleep(0.5)
        first.stop()  # unplug: the pty closes under the link
        events["unplugged"] = time.monotonic()
        time.sleep(0.8)
        second.start()  # a new pty appears; the symlink is swapped to it
        events["replugged"] = time.monotonic()

    helper = threading.Thread(target=technician)
    helper.start()
    calls_s, lateness_s, seen_down = [], [], None
    start = next_tick = time.monotonic()
    try:
        while time.monotonic() - start < 3.5:
            before = time.monotonic()
            lateness_s.append(before - next_tick)
            motor_link.drive(1, 0)
            calls_s.append(time.monotonic() - before)
            if seen_down is None and "unplugged" in events and not motor_link.connected:
                seen_down = (time.monotonic(), motor_link.fault)
            next_tick += PERIOD_S
            time.sleep(max(0.0, next_tick - time.monotonic()))
        helper.join()
        assert seen_down is not None, "the link never reported the unplug"
        assert seen_down[0] - events["unplugged"] < 1.0 and seen_down[1]
        assert max(calls_s) < 0.05 and statistics.median(calls_s) < 0.005
        assert statistics.median(lateness_s) < 0.01  # the loop kept its period
        assert motor_link.connected and motor_link.stats().reconnects >= 1
        applied = second.wait_for(lambda c: c.state == STATE_DRIVING, timeout_s=1.0)
        assert applied is not None and second.applied() == (1, 0)
        assert applied.since_s > events["replugged"]
    finally:
        motor_link.close()
        second.stop()
        first.stop()


def test_mcu_faults_are_reported(mcu, link):
    mcu.set_fault_flags(FAULT_LOW_BATTERY | FAULT_MOTOR)
    assert wait_until(lambda: link.fault == "MCU: low_battery, motor_fault")
    mcu.set_fault_flags(0)
    assert wait_until(lambda: link.fault is None)


def test_link_used_wrongly():
    motor_link = MotorLink(LinkConfig(port="/nonexistent/tty"))
    with pytest.raises(MotorLinkError, match="not open"):
        motor_link.drive(1, 0)
    with motor_link:
        with pytest.raises(MotorLinkError, match="open\\(\\) called twice"):
            motor_link.open()
        with pytest.raises(ValueError, match="v and phi"):
            motor_link.drive(2, 0)
        assert wait_until(lambda: "cannot open /nonexistent/tty" in (motor_link.fault or ""))
        motor_link.drive(1, 0)  # accepted while disconnected, without blocking
        assert not motor_link.connected


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"port": ""}, "link.port: expected a device path"),
        ({"baud": 0}, "link.baud: expected an int in 50..4000000"),
        ({"control_hz": 0}, "link.control_hz"),
        ({"ttl_ms": 0}, "link.ttl_ms: expected an int in 1..1000"),
        ({"reconnect_initial_ms": 500, "reconnect_max_ms": 100}, "link.reconnect_max_ms"),
    ],
)
def test_config_errors_name_the_key(kwargs, pattern):
    with pytest.raises(LinkConfigError, match=pattern):
        LinkConfig(**kwargs)


def test_default_ttl_is_three_control_periods():
    assert LinkConfig().drive_ttl_ms == 100
    assert LinkConfig(control_hz=10).drive_ttl_ms == 300
    assert LinkConfig(ttl_ms=50).drive_ttl_ms == 50


def test_write_all_succeeds_late_and_fails_only_with_bytes_left():
    master, slave = os.openpty()
    tty.setraw(slave)
    port = serial.Serial(os.ttyname(slave), 115200, timeout=0, write_timeout=1e-9)
    try:
        # pyserial's own write raises once the timeout passed, though every byte went out
        # (what a thread kept off the CPU for the timeout sees); write_all does not.
        with pytest.raises(serial.SerialTimeoutException):
            port.write(b"\x01\x02")
        write_all(port, b"\x03\x04", 1e-9)
        got = b""
        while len(got) < 4 and select.select([master], [], [], 1.0)[0]:
            got += os.read(master, 16)
        assert got == b"\x01\x02\x03\x04"
        with pytest.raises(serial.SerialTimeoutException, match=r"bytes unwritten after 50 ms"):
            for _ in range(100_000):  # nobody reads the far end: the pty buffer fills
                write_all(port, bytes(range(1, 256)), 0.05)
    finally:
        port.close()
        os.close(master)
        os.close(slave)
