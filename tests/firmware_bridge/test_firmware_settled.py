"""The points PROTOCOL.md once left open, one test each, over the real emulator on a pty.

HELLO gets no ACK; applied_seq 0 means "none since the last HELLO" (seq 0 is never sent,
HELLO resets it); span limits do not count the delimiter; the first seq is 1 and a repeated
seq is acted on; frames of the other direction are counted as ``unexpected``, not as a drop;
"exclusive" is an flock; LOW_BATTERY is advice below ``low_battery_mv``; MOTOR_FAULT stops
the motors and keeps DRIVE from being applied; an MCU of another version answers HELLO in
its own version so that the host can name both versions.
"""

import os
import select
import time
import tty

import pytest
import serial
from fw_helpers import RawHost, reference_crc16, trailer, wait_until

from cvarl.firmware_bridge.emulator import Emulator, EmulatorConfig
from cvarl.firmware_bridge.errors import FrameError
from cvarl.firmware_bridge.link import LinkConfig, MotorLink
from cvarl.firmware_bridge.protocol import (
    ACK_OK,
    FAULT_LOW_BATTERY,
    FAULT_MOTOR,
    MAX_FRAME_BYTES,
    STATE_DRIVING,
    STATE_STOPPED,
    Ack,
    Drive,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloReply,
    Telemetry,
    cobs_encode,
    decode_frame,
    encode_frame,
    next_seq,
)

pytestmark = pytest.mark.timeout(30)


def _ack_of(seq):
    return lambda f: isinstance(f.message, Ack) and f.message.acked_seq == seq


def _telemetry(pred=lambda t: True):
    return lambda f: isinstance(f.message, Telemetry) and pred(f.message)


def test_hello_is_answered_by_hello_reply_and_never_acked(raw_host):
    raw_host.hello()
    hello_seq = raw_host.seq
    raw_host.receive(lambda f: False, timeout_s=0.3)  # collect what comes
    assert raw_host.find(_ack_of(hello_seq)) is None
    assert raw_host.find(lambda f: isinstance(f.message, Ack)) is None


def test_applied_seq_is_zero_only_before_a_drive_of_this_session(mcu, raw_host):
    raw_host.hello()
    assert raw_host.receive(_telemetry(lambda t: t.applied_seq == 0))
    seq = raw_host.send(Drive(1, 0, 500))
    assert raw_host.receive(_telemetry(lambda t: t.applied_seq == seq))
    raw_host.hello(nonce=2)  # a new session forgets the last one's DRIVE
    assert mcu.command().seq == 0
    assert raw_host.receive(_telemetry(lambda t: t.applied_seq == 0 and t.state == STATE_STOPPED))


def test_seq_zero_is_never_sent_and_dropped_when_received(mcu, raw_host):
    assert next_seq(0) == 1 and next_seq(0xFFFE) == 0xFFFF and next_seq(0xFFFF) == 1
    with pytest.raises(ValueError, match=r"seq expected an int in 1\.\.65535, got 0"):
        encode_frame(Drive(1, 0, 100), 0)
    body = bytes([1, Drive.TYPE, 0, 0, 1, 0, 100, 0])  # a DRIVE with seq 0, valid CRC
    stuffed = cobs_encode(body)
    span = stuffed + trailer(reference_crc16(stuffed))
    with pytest.raises(FrameError, match="seq 0") as err:
        decode_frame(span)
    assert err.value.reason == "value"
    raw_host.hello()
    raw_host.write(span + b"\x00")
    assert wait_until(lambda: mcu.stats().rejected["value"] == 1)
    assert mcu.applied() == (0, 0)


def test_span_limits_do_not_count_the_delimiter():
    def reason(span):
        try:
            decode_frame(span)
        except FrameError as err:
            return err.reason
        return None

    filler = bytes([0x7F])
    assert reason(filler * MAX_FRAME_BYTES) == "crc"  # 64 bytes: long enough to be checked
    assert reason(filler * (MAX_FRAME_BYTES + 1)) == "oversize"
    assert reason(filler * 8) == "crc"  # 8 bytes: the shortest frame
    assert reason(filler * 7) == "short"
    decoder = FrameDecoder()
    decoder.feed(filler * MAX_FRAME_BYTES + b"\x00" + filler * (MAX_FRAME_BYTES + 1) + b"\x00")
    assert decoder.rejected()["crc"] == 1 and decoder.rejected()["oversize"] == 1


def test_first_seq_is_one_and_a_repeated_seq_is_acted_on(mcu, raw_host):
    raw_host.send(Hello(7))
    reply = raw_host.receive(lambda f: isinstance(f.message, HelloReply))
    assert reply.seq == 1  # the MCU's first frame since it started
    raw_host.write(encode_frame(Drive(1, 0, 500), 40))
    assert raw_host.receive(_ack_of(40)).message.status == ACK_OK
    raw_host.write(encode_frame(Drive(-1, 1, 500), 40))  # the same seq again
    raw_host.write(encode_frame(Drive(0, -1, 500), 39))  # and an older one
    assert raw_host.receive(_ack_of(39))
    assert mcu.applied() == (0, -1) and mcu.command().seq == 39
    assert sum(1 for f in raw_host.history if _ack_of(40)(f)) == 2


def test_the_hosts_first_frame_is_seq_one_and_its_hello_is_not_tracked():
    master, slave = os.openpty()  # a port nobody answers on: the host only sends HELLOs
    tty.setraw(slave)
    try:
        with MotorLink(LinkConfig(port=os.ttyname(slave), hello_timeout_ms=150)) as link:
            decoder, frames = FrameDecoder(), []
            end_s = time.monotonic() + 3.0
            while len(frames) < 2 and time.monotonic() < end_s:
                if select.select([master], [], [], 0.05)[0]:
                    frames += decoder.feed(os.read(master, 256))
            assert [(f.seq, type(f.message)) for f in frames[:2]] == [(1, Hello), (2, Hello)]
            assert link.stats().ack_timeouts == 0  # an unanswered HELLO is no missing ACK
    finally:
        os.close(master)
        os.close(slave)


def test_frames_of_the_other_direction_are_unexpected_not_dropped(mcu, raw_host):
    raw_host.hello()
    raw_host.send(Telemetry(1, 1, STATE_DRIVING, 0, 12000, 5, 3))
    raw_host.send(Ack(3, ACK_OK))
    raw_host.send(HelloReply(1, 1, 0, 250))
    assert wait_until(lambda: mcu.stats().unexpected == 3)
    stats = mcu.stats()
    assert sum(stats.rejected.values()) == 0 and mcu.applied() == (0, 0)
    assert raw_host.receive(_telemetry(), timeout_s=0.3)
    assert all(f.message.fault_flags == 0 for f in raw_host.history if _telemetry()(f))
    assert raw_host.find(lambda f: isinstance(f.message, Ack)) is None


def test_the_host_counts_echoed_host_frames_as_unexpected():
    # A line that echoes every byte back (a loopback plug, a misconfigured adapter).
    master, slave = os.openpty()
    tty.setraw(slave)
    config = LinkConfig(port=os.ttyname(slave), hello_timeout_ms=200)
    try:
        with MotorLink(config) as link:

            def echoed():
                if select.select([master], [], [], 0.01)[0]:
                    os.write(master, os.read(master, 256))
                return link.stats().unexpected >= 1

            assert wait_until(echoed)
            assert link.stats().resyncs == 0 and not link.connected
    finally:
        os.close(master)
        os.close(slave)


def test_exclusive_is_an_flock_and_a_second_opener_is_told(mcu):
    config = LinkConfig(port=mcu.port_path, hello_timeout_ms=1000)
    with MotorLink(config) as link:
        assert link.wait_connected(3.0)
        with pytest.raises(serial.SerialException, match="Could not exclusively lock port"):
            serial.Serial(mcu.port_path, 115200, exclusive=True)
        with MotorLink(config) as second:  # what 'cvarl firmware ping' prints as its reason
            assert not second.wait_connected(3.0, or_failure=True)
            assert f"cannot open {mcu.port_path}: another process holds it" in second.fault
            assert "stop the onboard agent or the other ping" in second.fault
        assert link.connected


def test_low_battery_is_advice_below_the_threshold(mcu, raw_host):
    raw_host.hello()
    mcu.set_battery_mv(EmulatorConfig().low_battery_mv - 1)
    assert raw_host.receive(_telemetry(lambda t: t.fault_flags & FAULT_LOW_BATTERY))
    seq = raw_host.send(Drive(1, 0, 500))
    assert raw_host.receive(_ack_of(seq)).message.status == ACK_OK
    assert mcu.applied() == (1, 0)  # still driving
    mcu.set_battery_mv(EmulatorConfig().low_battery_mv)
    assert raw_host.receive(_telemetry(lambda t: not t.fault_flags & FAULT_LOW_BATTERY))


def test_motor_fault_stops_and_drive_is_acked_but_not_applied(mcu, raw_host):
    raw_host.hello()
    first = raw_host.send(Drive(1, 1, 1000))
    assert raw_host.receive(_ack_of(first))
    set_s = time.monotonic()
    mcu.set_fault_flags(FAULT_MOTOR)
    stopped = raw_host.receive(
        _telemetry(lambda t: t.fault_flags & FAULT_MOTOR and t.state == STATE_STOPPED)
    )
    assert stopped and (stopped.message.v, stopped.message.phi) == (0, 0)
    assert time.monotonic() - set_s < 0.2  # at once, not at the next period
    seq = raw_host.send(Drive(-1, 0, 1000))
    assert raw_host.receive(_ack_of(seq)).message.status == ACK_OK
    assert mcu.applied() == (0, 0) and mcu.command().seq == first  # applied_seq stays
    mcu.set_fault_flags(0)
    raw_host.send(Heartbeat())
    assert raw_host.receive(_telemetry(lambda t: t.fault_flags == 0))
    assert mcu.applied() == (0, 0)  # stays stopped until the next DRIVE
    seq = raw_host.send(Drive(-1, 0, 1000))
    assert raw_host.receive(_ack_of(seq)) and mcu.applied() == (-1, 0)


def test_an_mcu_of_another_version_answers_hello_in_its_own(tmp_path):
    with Emulator(EmulatorConfig(protocol_version=2)) as mcu:
        host = RawHost(mcu.port_path)
        try:
            host.send(Hello(5))
            host.receive(lambda f: False, timeout_s=0.3)
            assert host.history == []  # its reply is version 2: dropped by a version-1 host
            assert host.decoder.rejected()["version"] == 1 and host.decoder.foreign_version == 2
            assert mcu.stats().rejected["version"] == 1
            assert mcu.command().state == STATE_STOPPED  # no session opened
        finally:
            host.close()
