"""The host side of the motor link: pyserial, heartbeat, ACK tracking and reconnect.

One I/O thread owns the port. The caller's control loop calls :meth:`MotorLink.drive` once
per control step; the call only hands the command to that thread and returns its seq, so it
never blocks on the port, a reconnect or a backoff. The thread sends the newest command at
once (an older one not yet sent is superseded), a HEARTBEAT whenever nothing was sent for
``heartbeat_interval_ms``, reads ACK and TELEMETRY, and reconnects with exponential backoff
when the port errors, vanishes, or an ACK or HELLO_REPLY does not come in time. ``close()``
sends STOP. The motors' own safety is the MCU's deadman and each DRIVE's TTL (PROTOCOL.md):
if the control loop stops calling ``drive()``, the motors stop after the TTL even though
heartbeats go on.

Example:
    >>> config = LinkConfig(port="/dev/serial/by-id/usb-cvarl-mcu", control_hz=30)  # doctest: +SKIP
    >>> with MotorLink(config) as link:  # doctest: +SKIP
    ...     link.wait_connected(2.0)
    ...     seq = link.drive(1, 0)
    ...     link.stats().rtt_ms_median
"""

from __future__ import annotations

import logging
import os
import random
import select
import statistics
import threading
import time
from collections import deque

import serial

from cvarl.firmware_bridge.config import LinkConfig
from cvarl.firmware_bridge.errors import MotorLinkError
from cvarl.firmware_bridge.protocol import (
    ACK_NO_SESSION,
    FAULT_FLAG_NAMES,
    FAULT_RX_ERRORS,
    PROTOCOL_VERSION,
    STATE_DEADMAN,
    Ack,
    Drive,
    Frame,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloReply,
    Message,
    Stop,
    Telemetry,
    encode_frame,
    next_seq,
)
from cvarl.firmware_bridge.stats import LinkStats, drops_text
from cvarl.firmware_bridge.wakeup import Wakeup

__all__ = ["LinkConfig", "LinkStats", "MotorLink", "write_all"]

logger = logging.getLogger(__name__)

_COUNTERS = (
    "frames_sent",
    "drives_sent",
    "heartbeats_sent",
    "acked",
    "frames_received",
    "ack_timeouts",
    "drives_superseded",
    "drives_dropped",
    "unexpected",
    "failed_connects",
    "mcu_rx_errors",
)


def write_all(port: serial.Serial, data: bytes, timeout_s: float) -> None:
    """Write every byte of ``data``, waiting at most ``timeout_s`` for the line to take them.

    ``serial.Serial.write`` with a write timeout raises "Write timeout" when the timeout has
    passed by the time one ``os.write`` returned, even if that call wrote every byte: a
    thread kept off the CPU for the timeout (a loaded 2-core robot, the GIL) then ends a
    healthy session. This fails only when bytes are still unwritten at the deadline.

    Args:
        port: An open pyserial port (its descriptor is non-blocking on POSIX).
        data: The bytes to write.
        timeout_s: Longest wait for the line to take more bytes.

    Raises:
        serial.SerialTimeoutException: If bytes were left unwritten after ``timeout_s``.
        OSError: If the port fails.
    """
    fd = port.fileno()
    view = memoryview(data)
    deadline_s = time.monotonic() + timeout_s
    while view:
        try:
            view = view[os.write(fd, view) :]
            continue
        except BlockingIOError:
            pass
        left_s = deadline_s - time.monotonic()
        if left_s <= 0 or not select.select([], [fd], [], left_s)[1]:
            raise serial.SerialTimeoutException(
                f"write timeout: {len(view)} of {len(data)} bytes unwritten after "
                f"{timeout_s * 1000:.0f} ms (the line does not drain)"
            )


class _SessionEndedError(Exception):
    """Internal: the current session ended; the message says why."""


class MotorLink:
    """The serial link to the motor MCU.

    Use it as a context manager, or call ``open()`` and ``close()``. ``open()`` returns at
    once; the link connects (and reconnects) in the background.

    Args:
        config: Port and timing settings.
    """

    _wakeup: Wakeup  # made by open() / start()

    def __init__(self, config: LinkConfig) -> None:
        self.config = config
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closing = False
        self._seq = 0
        self._pending: tuple[Message, int, float] | None = None
        self._connected = False
        self._fault: str | None = "not open"
        self._telemetry: Telemetry | None = None
        self._telemetry_s = 0.0
        self._mcu: HelloReply | None = None
        self._sessions = 0
        self._rtts_ms: deque[float] = deque(maxlen=1000)
        self._counts = dict.fromkeys(_COUNTERS, 0)
        self._decoder = FrameDecoder()  # used by the I/O thread only
        self._rx_rejected = self._decoder.rejected()

    def __str__(self) -> str:
        return f"MotorLink({self.config.port})"

    def __enter__(self) -> MotorLink:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Start the I/O thread, which connects in the background.

        Raises:
            MotorLinkError: If the link was opened before.
        """
        if self._thread is not None:
            raise MotorLinkError(f"{self}: open() called twice; create a new MotorLink")
        self._wakeup = Wakeup()
        with self._cond:
            self._fault = "connecting"
        logger.info("%s opening: %s", self, self.config)
        self._thread = threading.Thread(target=self._run, name=f"{self}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Send STOP if connected, wait for its ACK (``stop_timeout_ms``), close the port."""
        thread = self._thread
        if thread is None or self._closing:
            return
        self._closing = True
        self._wakeup.set()
        cfg = self.config
        thread.join(timeout=(cfg.stop_timeout_ms + 2 * cfg.write_timeout_ms) / 1000 + 2.0)
        if thread.is_alive():
            logger.error("%s: I/O thread did not stop; leaving it (daemon)", self)
        else:
            self._wakeup.close()
        with self._cond:
            self._connected = False
            self._fault = "closed"
            self._cond.notify_all()
        logger.info("%s closed", self)

    @property
    def connected(self) -> bool:
        """Whether a session with the MCU is open now."""
        with self._cond:
            return self._connected

    @property
    def fault(self) -> str | None:
        """What is wrong, in words, or None when connected and the MCU reports no fault.

        RX_ERRORS is no fault here (the MCU dropped a span from the host: the next DRIVE
        replaces a lost one); it is counted in ``stats().mcu_rx_errors``. Stopping the robot
        for it would let a noisy line jerk the motors to a halt at every bad byte.
        """
        with self._cond:
            if not self._connected:
                return self._fault or "not connected"
            telemetry = self._telemetry
        if telemetry is None:
            return None
        problems = [
            name
            for bit, name in FAULT_FLAG_NAMES.items()
            if telemetry.fault_flags & bit and bit != FAULT_RX_ERRORS
        ]
        if telemetry.state == STATE_DEADMAN:
            problems.insert(0, "deadman stopped the motors (no DRIVE or HEARTBEAT in time)")
        return f"MCU: {', '.join(problems)}" if problems else None

    def wait_connected(self, timeout_s: float, *, or_failure: bool = False) -> bool:
        """Wait until a session is open.

        Args:
            timeout_s: Longest wait in s.
            or_failure: Also return as soon as a connect attempt failed; ``fault`` then
                says why (no reply, another protocol version, the port refused).

        Returns:
            Whether the link is connected.
        """
        with self._cond:
            self._cond.wait_for(
                lambda: self._connected or (or_failure and self._counts["failed_connects"] > 0),
                timeout_s,
            )
            return self._connected

    def drive(self, v: int, phi: int, ttl_ms: int | None = None) -> int:
        """Command (v, phi) for one control step; returns at once.

        Args:
            v: Drive velocity command, -1, 0 or 1.
            phi: Steering command, -1, 0 or 1 (+1 steers left).
            ttl_ms: The MCU stops after this long unless renewed; default
                ``config.drive_ttl_ms``.

        Returns:
            The frame's seq, as the MCU's ACK and TELEMETRY ``applied_seq`` will name it.

        Raises:
            ValueError: If a value is out of range.
            MotorLinkError: If the link is not open.
        """
        return self._enqueue(Drive(v, phi, self.config.drive_ttl_ms if ttl_ms is None else ttl_ms))

    def stop(self) -> int:
        """Command STOP now; returns at once with the frame's seq.

        Raises:
            MotorLinkError: If the link is not open.
        """
        return self._enqueue(Stop())

    def telemetry(self) -> Telemetry | None:
        """Return the last TELEMETRY from the MCU, or None before any."""
        with self._cond:
            return self._telemetry

    def mcu_info(self) -> HelloReply | None:
        """Return the MCU's HELLO_REPLY of the current or last link session, or None."""
        with self._cond:
            return self._mcu

    def stats(self) -> LinkStats:
        """Return a snapshot of the counters and round-trip times."""
        with self._cond:
            rtts = sorted(self._rtts_ms)
            counts = dict(self._counts)
            rejected = dict(self._rx_rejected)
            age_ms = (
                None if self._telemetry is None else (time.monotonic() - self._telemetry_s) * 1000
            )
            return LinkStats(
                connected=self._connected,
                crc_errors=rejected.get("crc", 0),
                resyncs=sum(rejected.values()),
                rx_rejected=rejected,
                reconnects=max(0, self._sessions - 1),
                rtt_ms_last=self._rtts_ms[-1] if rtts else None,
                rtt_ms_median=statistics.median(rtts) if rtts else None,
                rtt_ms_p99=rtts[min(len(rtts) - 1, int(0.99 * len(rtts)))] if rtts else None,
                telemetry_age_ms=age_ms,
                **counts,
            )

    def _enqueue(self, message: Message) -> int:
        if self._thread is None or self._closing:
            raise MotorLinkError(
                f"{self}: not open; call open() first or use 'with MotorLink(config) as link:'"
            )
        with self._cond:
            seq = self._next_seq()
            if self._pending is not None:
                self._counts["drives_superseded"] += 1
            self._pending = (message, seq, time.monotonic())
        self._wakeup.set()
        return seq

    def _next_seq(self) -> int:
        self._seq = next_seq(self._seq)
        return self._seq

    def _run(self) -> None:
        cfg = self.config
        delay_s = cfg.reconnect_initial_ms / 1000
        reported = ""
        while not self._closing:
            before = self._sessions
            reason = self._connect_and_serve()
            if self._closing:
                break
            with self._cond:
                self._connected = False
                self._fault = reason
                if self._sessions == before:
                    self._counts["failed_connects"] += 1
                self._cond.notify_all()
            if reason != reported:
                logger.warning("%s disconnected: %s", self, reason)
                reported = reason
            if self._sessions > before:
                delay_s = cfg.reconnect_initial_ms / 1000
            self._wakeup.wait(delay_s)
            if self._sessions == before:
                delay_s = min(2 * delay_s, cfg.reconnect_max_ms / 1000)

    def _connect_and_serve(self) -> str:
        cfg = self.config
        try:
            port = serial.Serial(
                cfg.port,
                cfg.baud,
                timeout=0,
                write_timeout=cfg.write_timeout_ms / 1000,
                exclusive=True,
            )
        except (OSError, ValueError) as err:
            if "exclusively lock" in str(err):
                return (
                    f"cannot open {cfg.port}: another process holds it ({err}); only one "
                    "cvarl process at a time may use the port: stop the onboard agent or "
                    "the other ping"
                )
            return (
                f"cannot open {cfg.port}: {err}; check the cable and the path, "
                f"or run 'cvarl firmware ping --port {cfg.port}'"
            )
        try:
            self._serve(port)
        except _SessionEndedError as ended:
            return str(ended)
        except OSError as err:
            return f"port error on {cfg.port}: {err}; reconnecting"
        finally:
            try:
                port.close()
            except OSError as err:
                logger.debug("%s close: %s", self, err)
        return "closed"

    def _serve(self, port: serial.Serial) -> None:
        """Run one session on an open port until it ends or the link closes."""
        cfg = self.config
        session = _Session(port, random.getrandbits(32))
        self._decoder.reset()
        with self._cond:
            session.rejected_before = dict(self._rx_rejected)
        write_all(port, b"\x00", cfg.write_timeout_ms / 1000)  # end the MCU's partial frame
        with self._cond:
            hello_seq = self._next_seq()
        self._send(session, Hello(session.nonce), hello_seq, track=False)
        hello_deadline = time.monotonic() + cfg.hello_timeout_ms / 1000
        heartbeat_s = cfg.heartbeat_interval_ms / 1000
        ack_timeout_s = cfg.ack_timeout_ms / 1000
        while not self._closing:
            now = time.monotonic()
            if not session.established and now >= hello_deadline:
                self._poll(session, 0.0)  # read what already came before giving up
            if not session.established and now >= hello_deadline:
                raise _SessionEndedError(self._no_reply_reason(session))
            if session.outstanding:
                self._check_acks(session, now, ack_timeout_s)
            if session.established:
                self._send_due(session, now, heartbeat_s)
                deadline = session.last_tx_s + heartbeat_s
            else:
                deadline = hello_deadline
            if session.outstanding:
                deadline = min(deadline, next(iter(session.outstanding.values())) + ack_timeout_s)
            self._poll(session, deadline - time.monotonic())
        if session.established:
            self._stop_on_close(session)

    def _no_reply_reason(self, session: _Session) -> str:
        """Say why no HELLO_REPLY came: silence, another protocol version, or only noise."""
        cfg = self.config
        within = f"within {cfg.hello_timeout_ms} ms on {cfg.port}"
        foreign = self._decoder.foreign_version
        if foreign is not None:
            return (
                f"the MCU on {cfg.port} speaks protocol version {foreign}, this host speaks "
                f"{PROTOCOL_VERSION}; update the firmware or cvarl so that both speak one version"
            )
        if session.rx_bytes == 0:
            return (
                f"no reply {within} (nothing received); check the wiring, the baud rate "
                f"({cfg.baud}) and that the MCU firmware runs"
            )
        with self._cond:
            now = self._rx_rejected
        dropped = drops_text({r: n - session.rejected_before.get(r, 0) for r, n in now.items()})
        return (
            f"no HELLO_REPLY {within}: {session.rx_bytes} bytes received, "
            f"{session.rx_frames} valid frames, dropped: {dropped}; check the baud rate "
            f"({cfg.baud}) and that this port is the motor MCU's"
        )

    def _check_acks(self, session: _Session, now: float, ack_timeout_s: float) -> None:
        """End the session if the oldest un-ACKed frame is older than the ACK timeout."""
        first_seq, first_s = next(iter(session.outstanding.items()))
        if now - first_s < ack_timeout_s:
            return
        self._poll(session, 0.0)  # this thread may have been late: read what already came
        if not session.outstanding:
            return
        first_seq, first_s = next(iter(session.outstanding.items()))
        if now - first_s < ack_timeout_s:
            return
        with self._cond:
            self._counts["ack_timeouts"] += 1
        if session.last_rx_s is None:
            heard = "nothing from the MCU this link session"
        else:
            heard = f"last frame from the MCU {(now - session.last_rx_s) * 1000:.0f} ms ago"
        raise _SessionEndedError(
            f"no ACK for seq {first_seq} within {self.config.ack_timeout_ms} ms ({heard}); "
            f"check the cable or run 'cvarl firmware ping --port {self.config.port}'"
        )

    def _send_due(self, session: _Session, now: float, heartbeat_s: float) -> None:
        with self._cond:
            pending, self._pending = self._pending, None
        if pending is not None:
            message, seq, _ = pending
            self._send(session, message, seq)
        elif now - session.last_tx_s >= heartbeat_s:
            with self._cond:
                seq = self._next_seq()
            self._send(session, Heartbeat(), seq)

    def _send(self, session: _Session, message: Message, seq: int, *, track: bool = True) -> None:
        frame = encode_frame(message, seq)
        sent_s = time.monotonic()
        write_all(session.port, frame, self.config.write_timeout_ms / 1000)
        session.last_tx_s = sent_s
        if track:
            session.outstanding[seq] = sent_s
        with self._cond:
            self._counts["frames_sent"] += 1
            if isinstance(message, Drive):
                self._counts["drives_sent"] += 1
            elif isinstance(message, Heartbeat):
                self._counts["heartbeats_sent"] += 1

    def _poll(self, session: _Session, timeout_s: float) -> None:
        """Wait for bytes or a wake-up, then handle every frame that arrived."""
        fd = session.port.fileno()
        ready, _, _ = select.select([fd, self._wakeup], [], [], max(0.0, timeout_s))
        if self._wakeup in ready:
            self._wakeup.drain()
        if fd not in ready:
            return
        data = session.port.read(max(1, session.port.in_waiting))
        received_s = time.monotonic()
        session.last_rx_s = received_s
        session.rx_bytes += len(data)
        resyncs = self._decoder.resyncs
        frames = self._decoder.feed(data)
        session.rx_frames += len(frames)
        with self._cond:
            if self._decoder.resyncs != resyncs:
                self._rx_rejected = self._decoder.rejected()
            self._counts["frames_received"] += len(frames)
        for frame in frames:
            self._on_frame(session, frame, received_s)

    def _on_frame(self, session: _Session, frame: Frame, received_s: float) -> None:
        message = frame.message
        if isinstance(message, Ack):
            if message.status == ACK_NO_SESSION:
                raise _SessionEndedError(
                    "MCU answered NO_SESSION (did it reboot?); opening a new session"
                )
            sent_s = session.outstanding.pop(message.acked_seq, None)
            if sent_s is None:
                return
            for older in [s for s, t in session.outstanding.items() if t <= sent_s]:
                del session.outstanding[older]  # lost on the way; this later ACK proves the link
            with self._cond:
                self._counts["acked"] += 1
                self._rtts_ms.append((received_s - sent_s) * 1000)
        elif isinstance(message, Telemetry):
            with self._cond:
                self._telemetry = message
                self._telemetry_s = received_s
                if message.fault_flags & FAULT_RX_ERRORS:
                    self._counts["mcu_rx_errors"] += 1
        elif (
            isinstance(message, HelloReply)
            and message.nonce == session.nonce
            and not session.established
        ):
            self._on_hello_reply(session, message, received_s)
        elif isinstance(message, Hello | Drive | Heartbeat | Stop):
            with self._cond:
                self._counts["unexpected"] += 1  # a host frame: an echo or a second host

    def _on_hello_reply(self, session: _Session, reply: HelloReply, received_s: float) -> None:
        cfg = self.config
        session.established = True
        with self._cond:
            self._connected = True
            self._fault = None
            self._mcu = reply
            self._telemetry = None  # the last link session's may be stale
            self._sessions += 1
            if self._pending is not None:
                message, _, queued_s = self._pending
                if isinstance(message, Drive) and received_s - queued_s > message.ttl_ms / 1000:
                    self._pending = None
                    self._counts["drives_dropped"] += 1
            self._cond.notify_all()
        logger.info(
            "%s connected: MCU firmware %d.%d, deadman %d ms",
            self,
            reply.fw_major,
            reply.fw_minor,
            reply.deadman_ms,
        )
        if 2 * cfg.heartbeat_interval_ms > reply.deadman_ms:
            logger.warning(
                "%s: heartbeat_interval_ms %d is more than half the MCU deadman (%d ms); "
                "one lost heartbeat will stop the motors",
                self,
                cfg.heartbeat_interval_ms,
                reply.deadman_ms,
            )

    def _stop_on_close(self, session: _Session) -> None:
        with self._cond:
            self._pending = None
            seq = self._next_seq()
        try:
            self._send(session, Stop(), seq)
            deadline = time.monotonic() + self.config.stop_timeout_ms / 1000
            while seq in session.outstanding and time.monotonic() < deadline:
                self._poll(session, deadline - time.monotonic())
        except (OSError, _SessionEndedError) as err:
            logger.warning("%s: STOP on close failed: %s", self, err)
            return
        if seq in session.outstanding:
            logger.warning("%s: STOP on close sent, no ACK; the MCU deadman will stop it", self)
        else:
            logger.info("%s: STOP on close acknowledged", self)


class _Session:
    """Per-connection state, owned by the I/O thread."""

    def __init__(self, port: serial.Serial, nonce: int) -> None:
        self.port = port
        self.nonce = nonce
        self.established = False
        self.last_tx_s = time.monotonic()
        self.last_rx_s: float | None = None
        self.outstanding: dict[int, float] = {}
        self.rx_bytes = 0
        self.rx_frames = 0
        self.rejected_before: dict[str, int] = {}
