"""Robot-side faults over real parts: the motors stop when commands stop, the agent recovers.

Each fault runs against the real onboard Agent and MotorLink, talking over a pty to the MCU
emulator (``robot_harness``); the agent's SIGKILL is a real ``cvarl onboard`` process.

- the serial pty unplugged and replugged (the MCU runs on, as on a battery-powered robot);
- the MCU stalled (it stops reading and answering; its TTL and deadman go on) and resumed;
- the camera stalling and returning;
- commands stopping: the control loop frozen while the link still heartbeats (quick and
  full), and ``cvarl onboard`` SIGKILLed, so the link dies too (full only: the agent takes
  seconds to start on this machine);
- the MCU silent, or of another protocol version, from the start: the agent says which;
- noise on the host-to-MCU line: counted (RX_ERRORS), and no motor stop.

Each cycle measures the time from the last DRIVE the MCU received to its motors stopped
(bound: the 250 ms deadman + one 33 ms control period; the 100 ms DRIVE TTL is what fires),
the time from the fault's end to the agent driving again, and the control-loop deadline
misses during the fault; and checks the agent kept running. Quick forms run one cycle,
full forms ten and record median and max.
"""

import os
import statistics
import time

import pytest
from harness import Harness, Robot, wait_for
from reliability import FULL, SCALES, record
from robot_harness import PERIOD_MS, STOP_BOUND_MS, RobotUnderTest

from cvarl.firmware_bridge.emulator import EmulatorConfig
from cvarl.firmware_bridge.protocol import STATE_DEADMAN, STATE_STOPPED, STATE_TTL_EXPIRED
from cvarl.shared.bundle import save_public_key

pytestmark = [pytest.mark.reliability, pytest.mark.timeout(240)]

#: The agent must drive again this soon after a fault ends (link backoff <= 1 s + HELLO).
RESUME_BOUND_MS = 3000.0
STOP_STATES = (STATE_TTL_EXPIRED, STATE_DEADMAN, STATE_STOPPED)


@pytest.fixture
def robot(tmp_path, keys):
    made = []

    def build(**kw):
        made.append(RobotUnderTest(tmp_path, keys[1], **kw))
        return made[-1]

    yield build
    for r in made:
        r.close()


def _cycle(robot, inject, restore, fault_s):
    """Run one fault; return (stop ms, resume ms, deadline misses during it)."""
    assert robot.driving_since(time.monotonic(), 5.0) is not None, robot.link.fault
    misses = robot.agent.missed_deadlines
    frames = robot.agent.frames
    fault_at = time.monotonic()
    inject()
    stop = robot.stop_after(fault_at, timeout_s=2.0)
    assert stop is not None and stop.state in STOP_STATES, robot.mcu.command()
    time.sleep(max(0.0, fault_s - (time.monotonic() - fault_at)))
    restored_at = time.monotonic()
    restore()
    first = robot.driving_since(restored_at, RESUME_BOUND_MS / 1000 + 2.0)
    assert first is not None, f"no DRIVE after the fault: {robot.link.fault}"
    assert robot.alive, robot.errors
    assert robot.agent.frames > frames
    return stop.after_ms, (first - restored_at) * 1000, robot.agent.missed_deadlines - misses


def _cycles(robot, inject, restore, scale, fault_s):
    """Run the fault once (quick) or ten times (full); return each cycle's figures."""
    return [_cycle(robot, inject, restore, fault_s) for _ in range(scale.pick(1, 10))]


def _median_max(promise, figure, values, bound, scale, unit="ms"):
    """Record the median and max of ``values`` against ``bound``; return whether max holds."""
    ok = max(values) <= bound
    for what, value in (("median", statistics.median(values)), ("max", max(values))):
        record(promise, f"{figure}, {what}", round(value, 1), unit=unit,
               limit=f"<= {bound:.0f}", ok=ok, scale=scale)  # fmt: skip
    return ok


def _report(name, scale, cycles):
    stops, resumes, misses = zip(*cycles, strict=True)
    promise = f"motors stop when commands stop: {name}"
    stop_ok = _median_max(promise, "last DRIVE to motors stopped", stops, STOP_BOUND_MS, scale)
    resume_ok = _median_max(promise, "fault end to driving again", resumes, RESUME_BOUND_MS, scale)
    record(promise, "control-loop deadline misses during the faults", sum(misses),
           limit="reported", scale=scale)  # fmt: skip
    record(promise, "cycles the agent recovered from", f"{len(cycles)} / {len(cycles)}",
           limit="= cycles", scale=scale)  # fmt: skip
    assert stop_ok, f"{name}: stops {stops} ms, bound {STOP_BOUND_MS:.0f} ms"
    assert resume_ok, f"{name}: resumes {resumes} ms, bound {RESUME_BOUND_MS:.0f} ms"


@pytest.mark.parametrize("scale", SCALES)
def test_serial_unplugged_and_replugged(robot, scale):
    r = robot()
    cycles = _cycles(r, r.mcu.unplug, r.mcu.replug, scale, fault_s=scale.pick(0.4, 0.8))
    assert r.link.stats().reconnects >= len(cycles)
    _report("serial pty unplugged and replugged", scale, cycles)


@pytest.mark.parametrize("scale", SCALES)
def test_mcu_stalled_and_resumed(robot, scale):
    r = robot()
    cycles = _cycles(r, r.mcu.stall, r.mcu.resume, scale, fault_s=scale.pick(0.5, 1.0))
    assert r.link.stats().ack_timeouts >= len(cycles)  # the link noticed each stall
    _report("MCU stalled and resumed", scale, cycles)


@pytest.mark.parametrize("scale", SCALES)
def test_camera_stalls_and_returns(robot, scale):
    r = robot(stall_timeout_ms=200.0)

    def stall():
        r.frames.stall()
        end_s = time.monotonic() + 2.0
        while "camera" not in (r.agent.stop_reason or "") and time.monotonic() < end_s:
            time.sleep(0.005)
        assert r.agent.mode == "failsafe" and "camera: no frame" in r.agent.stop_reason

    cycles = _cycles(r, stall, r.frames.resume, scale, fault_s=scale.pick(0.4, 0.8))
    assert r.link.stats().reconnects == 0  # a camera stall is not a link fault
    _report("camera stalled and returned", scale, cycles)


@pytest.mark.parametrize("scale", SCALES)
def test_control_loop_frozen_ttl_stops_the_motors(robot, scale):
    r = robot()
    cycles = _cycles(r, r.freeze, r.thaw, scale, fault_s=scale.pick(0.4, 0.8))
    stops = r.mcu.motor_stops()
    assert all(s.state == STATE_TTL_EXPIRED for s in stops[-len(cycles) :])  # heartbeats went on
    # The link's heartbeats keep the deadman off while frozen, unless this loaded machine
    # starves the link's thread for more than 250 ms: counted, not asserted.
    record("motors stop when commands stop: control loop frozen (heartbeats go on)",
           "deadman trips while frozen (a heartbeat gap over 250 ms)",
           r.mcu.stats().deadman_trips, limit="reported", scale=scale)  # fmt: skip
    assert all(c[1] <= 3 * PERIOD_MS + 200 for c in cycles)  # no reconnect needed
    _report("control loop frozen (heartbeats go on)", scale, cycles)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_agent_sigkilled_the_mcu_stops_the_motors(tmp_path, keys):
    harness = Harness(tmp_path)
    try:
        router = harness.inprocess_router()
        public_key = tmp_path / "trainer.pub"
        save_public_key(public_key, keys[1])
        robot = Robot(harness, "r1", router.endpoint, public_key, {})
        stops, starts = [], []
        for _ in range(10):
            started = time.monotonic()
            proc = robot.start()
            deadline = started + 120.0
            while len(robot.mcu.drives_after(started)) < 30:  # a second of steady driving
                assert proc.alive, proc.log()[-3000:]
                assert time.monotonic() < deadline, proc.log()[-3000:]
                time.sleep(0.02)
            starts.append(time.monotonic() - started)
            killed = time.monotonic()
            robot.kill()
            end_s = killed + 2.0
            stop = None
            while stop is None and time.monotonic() < end_s:
                stop = next((s for s in robot.mcu.motor_stops() if s.at_s >= killed - 0.1), None)
                time.sleep(0.005)
            assert stop is not None, robot.mcu.command()
            assert stop.state in (STATE_TTL_EXPIRED, STATE_DEADMAN)
            stops.append(stop.after_ms)
        promise = "motors stop when commands stop: cvarl onboard SIGKILLed"
        ok = _median_max(promise, "last DRIVE to motors stopped", stops, STOP_BOUND_MS, FULL)
        record(promise, "agent start to steady driving, median",
               round(statistics.median(starts), 1), unit="s", limit="reported")  # fmt: skip
        record(promise, "kills the motors stopped after", f"{len(stops)} / 10", limit="= 10")
        assert ok, stops
    finally:
        harness.close()


def test_agent_explains_a_silent_mcu_then_recovers(robot, caplog):
    caplog.set_level("WARNING")
    r = robot(mcu_silent=True)
    time.sleep(0.8)  # HELLOs go unanswered
    assert r.agent.mode == "failsafe" and not r.link.connected
    text = caplog.text
    assert f"no reply within 300 ms on {r.tty} (nothing received)" in text, text[-2000:]
    assert "failsafe STOP: link: no" in text
    resumed = time.monotonic()
    r.mcu.resume()
    assert r.driving_since(resumed, RESUME_BOUND_MS / 1000 + 2.0) is not None
    assert r.alive


def test_agent_explains_an_mcu_of_another_protocol_version(robot, caplog):
    caplog.set_level("WARNING")
    r = robot(mcu_config=EmulatorConfig(protocol_version=2))
    end_s = time.monotonic() + 3.0
    while "speaks protocol version 2" not in (r.agent.stop_reason or ""):
        assert time.monotonic() < end_s, r.agent.stop_reason
        time.sleep(0.01)
    assert r.agent.mode == "failsafe" and r.mcu.drives_after(0.0) == []
    assert (
        f"failsafe STOP: link: the MCU on {r.tty} speaks protocol version 2, this host speaks 1"
        in caplog.text
    )


def test_agent_logs_frames_the_link_dropped_by_reason(robot, caplog):
    caplog.set_level("WARNING")
    r = robot()
    assert r.driving_since(time.monotonic(), 5.0) is not None
    r.mcu.inject(b"\x01\x02\x00" + bytes([0x41] * 20) + b"\x00")  # short, crc
    end_s = time.monotonic() + 2.0
    while "link dropped" not in caplog.text and time.monotonic() < end_s:
        time.sleep(0.01)
    assert "link dropped 2 frames from the MCU since the last report" in caplog.text
    assert "(2 since start: short 1, crc 1)" in caplog.text


@pytest.mark.parametrize("scale", SCALES)
def test_noise_to_the_mcu_is_counted_and_stops_nothing(robot, scale):
    r = robot()
    started = time.monotonic()
    assert r.driving_since(started, 5.0) is not None, r.link.fault
    bursts = scale.pick(10, 200)
    line = os.open(r.tty, os.O_WRONLY | os.O_NOCTTY)  # a second writer: the flock is advisory
    try:
        noise_at = time.monotonic()
        for _ in range(bursts):
            os.write(line, b"\x00\x11\x22\x33\x00")  # a short span between two delimiters
            time.sleep(0.02)
    finally:
        os.close(line)
    assert wait_for(lambda: r.link.stats().mcu_rx_errors >= 1, 2.0)
    dropped = sum(r.mcu.stats().rejected.values())
    stops = [s for s in r.mcu.motor_stops() if s.at_s >= noise_at]
    # The agent STOPping (state STOPPED) would be the noise's doing; a TTL expiry is the
    # control loop more than 100 ms late on this loaded machine: counted, not asserted.
    commanded = [s for s in stops if s.state == STATE_STOPPED]
    late = [s for s in stops if s.state == STATE_TTL_EXPIRED]
    promise = "noise on the line stops nothing: host to MCU"
    record(promise, "noise bursts sent / spans the MCU dropped", f"{bursts} / {dropped}",
           limit=">= bursts", ok=dropped >= bursts, scale=scale)  # fmt: skip
    record(promise, "STOPs the agent sent during the noise", len(commanded), limit="= 0",
           ok=not commanded, scale=scale)  # fmt: skip
    record(promise, "TTL expiries during the noise (control loop > 100 ms late)", len(late),
           limit="reported", scale=scale)  # fmt: skip
    assert dropped >= bursts and not commanded and r.alive, stops
    assert r.link.stats().reconnects == 0 and r.agent.mode != "failsafe"
