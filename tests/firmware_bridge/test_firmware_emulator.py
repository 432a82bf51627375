import os
import time

import pytest
from fw_helpers import PERIOD_S, reference_crc16, trailer

from cvarl.firmware_bridge.emulator import Emulator, EmulatorConfig
from cvarl.firmware_bridge.errors import LinkConfigError
from cvarl.firmware_bridge.protocol import (
    ACK_NO_SESSION,
    ACK_OK,
    STATE_DEADMAN,
    STATE_DRIVING,
    STATE_STOPPED,
    STATE_TTL_EXPIRED,
    Ack,
    Drive,
    Heartbeat,
    Stop,
    Telemetry,
    cobs_encode,
    encode_frame,
)

pytestmark = pytest.mark.timeout(30)

DEADMAN_S = EmulatorConfig().deadman_ms / 1000


def _ack_of(seq):
    return lambda f: isinstance(f.message, Ack) and f.message.acked_seq == seq


def test_hello_opens_a_session_and_telemetry_flows(raw_host):
    reply = raw_host.hello(nonce=0xDEADBEEF)
    assert (reply.fw_major, reply.deadman_ms) == (1, 250)
    start = time.monotonic()
    count = 0
    while time.monotonic() - start < 0.5:
        if raw_host.receive(lambda f: isinstance(f.message, Telemetry), timeout_s=0.6):
            count += 1
    assert 5 <= count <= 15  # every 50 ms


def test_drive_before_hello_is_refused_and_not_applied(mcu, raw_host):
    seq = raw_host.send(Drive(1, 1, 500))
    ack = raw_host.receive(_ack_of(seq))
    assert ack.message.status == ACK_NO_SESSION
    assert mcu.applied() == (0, 0) and mcu.command().state == STATE_STOPPED


def test_drive_is_applied_and_acked(mcu, raw_host):
    raw_host.hello()
    seq = raw_host.send(Drive(1, -1, 500))
    assert raw_host.receive(_ack_of(seq)).message.status == ACK_OK
    assert mcu.applied() == (1, -1)
    assert mcu.command().seq == seq and mcu.command().state == STATE_DRIVING


def test_deadman_stops_within_deadline_plus_one_period(mcu, raw_host):
    raw_host.hello()
    raw_host.send(Drive(1, 0, 1000))
    for _ in range(8):  # heartbeats keep it driving past the deadman deadline
        time.sleep(0.05)
        raw_host.send(Heartbeat())
    assert mcu.command().state == STATE_DRIVING and mcu.applied() == (1, 0)
    stopped = mcu.wait_for(lambda c: c.state == STATE_DEADMAN, timeout_s=2.0)
    assert stopped is not None and mcu.applied() == (0, 0)
    silence_s = stopped.since_s - mcu.stats().last_alive_s
    # Never early; late by at most one period, plus headroom: the emulator is a Python
    # thread (firmware runs the deadman on a hardware timer), and on this 2-core machine
    # under a load of 15 it once woke 150 ms late (silence 403 ms).
    assert DEADMAN_S <= silence_s <= DEADMAN_S + PERIOD_S + 0.2
    assert mcu.stats().deadman_trips == 1
    tele = raw_host.receive(
        lambda f: isinstance(f.message, Telemetry) and f.message.state == STATE_DEADMAN
    )
    assert tele is not None and (tele.message.v, tele.message.phi) == (0, 0)


def test_ttl_expiry_stops_even_while_heartbeats_go_on(mcu, raw_host):
    raw_host.hello()
    seq = raw_host.send(Drive(-1, 1, 100))
    driving = mcu.wait_for(lambda c: c.seq == seq, timeout_s=1.0)
    end = time.monotonic() + 0.4
    while time.monotonic() < end:
        raw_host.send(Heartbeat())
        time.sleep(0.03)
    stopped = mcu.command()
    assert stopped.state == STATE_TTL_EXPIRED and mcu.applied() == (0, 0)
    assert 0.1 <= stopped.since_s - driving.since_s <= 0.1 + PERIOD_S
    assert mcu.stats().deadman_trips == 0 and mcu.stats().ttl_expiries == 1


def test_host_stop_then_silence_is_no_deadman_fault(mcu, raw_host):
    raw_host.hello()
    raw_host.send(Drive(1, 0, 1000))
    seq = raw_host.send(Stop())
    assert raw_host.receive(_ack_of(seq)) is not None
    time.sleep(DEADMAN_S + 0.1)
    assert mcu.command().state == STATE_STOPPED and mcu.stats().deadman_trips == 0


def _wire(body: bytes) -> bytes:
    stuffed = cobs_encode(body)
    return stuffed + trailer(reference_crc16(stuffed)) + b"\x00"


def test_bad_frames_are_counted_and_never_applied(mcu, raw_host):
    raw_host.hello()
    good = encode_frame(Drive(1, 1, 500), seq=40)
    flipped = bytearray(good)
    flipped[5] ^= 0x10
    bad = [
        bytes(flipped),  # crc
        good[:6] + b"\x00",  # truncated
        b"\x37" * 100 + b"\x00",  # oversize
        _wire(b"\x02\x02\x29\x00\x01\x01\xf4\x01"),  # version 2
        _wire(b"\x01\x09\x29\x00"),  # unknown type
        _wire(b"\x01\x02\x29\x00\x05\x01\xf4\x01"),  # v = 5
    ]
    for data in bad:
        raw_host.write(data)
    seq = raw_host.send(Heartbeat())
    assert raw_host.receive(_ack_of(seq)) is not None  # everything before it was processed
    assert mcu.applied() == (0, 0)
    rejected = mcu.stats().rejected
    assert {k: v for k, v in rejected.items() if v} == {
        "crc": 1,
        "short": 1,
        "oversize": 1,
        "version": 1,
        "type": 1,
        "value": 1,
    }

    def rx_errors(frame):
        return isinstance(frame.message, Telemetry) and frame.message.fault_flags & 0x04

    tele = raw_host.find(rx_errors) or raw_host.receive(rx_errors)
    assert tele is not None  # RX_ERRORS reported
    seq = raw_host.send(Drive(1, 1, 500))  # and it resynchronised
    assert raw_host.receive(_ack_of(seq)) is not None and mcu.applied() == (1, 1)


def test_symlink_is_made_replaced_and_removed(tmp_path):
    path = str(tmp_path / "ttyMCU")
    with Emulator(link_path=path) as first:
        assert os.readlink(path) == first.device_path and first.port_path == path
        with Emulator(link_path=path) as second:
            assert os.readlink(path) == second.device_path
        assert not os.path.lexists(path)  # the second removed its own link
    assert not os.path.lexists(path)


@pytest.mark.parametrize(
    ("key", "value"), [("deadman_ms", 0), ("telemetry_interval_ms", 1), ("battery_mv", 70000)]
)
def test_config_errors_name_the_key(key, value):
    with pytest.raises(LinkConfigError, match=f"emulator.{key}: expected an int"):
        EmulatorConfig(**{key: value})
