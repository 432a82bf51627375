"""An emulator of the motor MCU on the far end of a pty, speaking the real protocol.

It does what PROTOCOL.md asks of firmware: answers HELLO, applies DRIVE until its TTL
expires, ACKs DRIVE, HEARTBEAT and STOP, sends TELEMETRY every ``telemetry_interval_ms`` and
at once when it stops the motors itself, and applies STOP when no valid DRIVE or HEARTBEAT
arrived within ``deadman_ms`` (state DEADMAN, unless the host had stopped the motors
itself). It keeps the motors stopped while MOTOR_FAULT is set and reports LOW_BATTERY below
``low_battery_mv``. The applied command is readable from any thread, so the simulator can
drive a simulated robot with it.

For fault injection it can stall (:meth:`Emulator.stall`: it stops reading and answering
while its timers, the TTL and the deadman, go on, as a hung main loop over a hardware
timer would) and resume, be unplugged and replugged (:meth:`Emulator.unplug`: the pty and
its symlink go, the MCU runs on), and write noise to the host (:meth:`Emulator.inject`).
It records every time the motors stopped while driving (:meth:`Emulator.motor_stops`,
with the time of the last DRIVE before) and when each DRIVE arrived
(:meth:`Emulator.drives_after`). With ``EmulatorConfig.protocol_version`` other than 1 it
is an MCU of another protocol version (PROTOCOL.md section 8).

Example:
    >>> with Emulator(link_path="/tmp/ttyMCU") as mcu:  # doctest: +SKIP
    ...     with MotorLink(LinkConfig(port=mcu.port_path)) as link:
    ...         link.drive(1, 0)
    ...     mcu.applied()

From a shell: ``cvarl firmware emulate --link /tmp/ttyMCU``.
"""

from __future__ import annotations

import logging
import os
import re
import select
import stat
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from cvarl.firmware_bridge.config import EmulatorConfig
from cvarl.firmware_bridge.errors import LinkConfigError, MotorLinkError
from cvarl.firmware_bridge.protocol import (
    ACK_NO_SESSION,
    ACK_OK,
    FAULT_LOW_BATTERY,
    FAULT_MOTOR,
    FAULT_RX_ERRORS,
    STATE_DEADMAN,
    STATE_DRIVING,
    STATE_NAMES,
    STATE_STOPPED,
    STATE_TTL_EXPIRED,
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
from cvarl.firmware_bridge.wakeup import Wakeup

__all__ = [
    "AppliedCommand",
    "Emulator",
    "EmulatorConfig",
    "EmulatorStats",
    "MotorStop",
    "check_link_path",
]

#: A pty slave device's path: Linux (Unix 98 ptys) and macOS.
_PTY_PATH = re.compile(r"/dev/pts/\d+|/dev/ttys\d+")

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class AppliedCommand:
    """The command the emulated MCU applies to its motors.

    Attributes:
        v: Drive velocity command, -1, 0, 1.
        phi: Steering command, -1, 0, 1.
        state: One of protocol.STATE_* (why the command is what it is).
        seq: Seq of the last DRIVE applied in this link session, 0 before any.
        since_s: ``time.monotonic()`` when this command took effect.
    """

    v: int
    phi: int
    state: int
    seq: int
    since_s: float

    @property
    def state_name(self) -> str:
        """The state as a word: driving, stopped, deadman or ttl_expired."""
        return STATE_NAMES[self.state]


@dataclass(frozen=True)
class MotorStop:
    """The motors stopped while a DRIVE was applied.

    Attributes:
        at_s: ``time.monotonic()`` when they stopped.
        state: Why: protocol.STATE_STOPPED (STOP, HELLO or a motor fault), STATE_DEADMAN or
            STATE_TTL_EXPIRED.
        last_drive_s: ``time.monotonic()`` when the last DRIVE before it arrived.
    """

    at_s: float
    state: int
    last_drive_s: float

    @property
    def after_ms(self) -> float:
        """Time from the last DRIVE to the stop, in ms."""
        return (self.at_s - self.last_drive_s) * 1000


@dataclass(frozen=True)
class EmulatorStats:
    """Counters of the emulated MCU.

    Attributes:
        frames_received: Valid frames decoded.
        frames_sent: Frames written to the host.
        tx_dropped: Frames not written because nobody drained the pty or it was unplugged.
        rejected: Dropped spans by reason (protocol.FRAME_ERROR_REASONS).
        unexpected: Valid frames of an MCU-to-host type received from the host (ignored,
            not a drop reason, no RX_ERRORS).
        deadman_trips: Times the deadman stopped the motors.
        ttl_expiries: Times a DRIVE's TTL stopped the motors.
        last_alive_s: ``time.monotonic()`` of the last accepted DRIVE or HEARTBEAT.
        last_drive_s: ``time.monotonic()`` of the last DRIVE received in a session.
        stalled_discarded: Bytes that arrived while stalled, discarded on resume.
    """

    frames_received: int
    frames_sent: int
    tx_dropped: int
    rejected: dict[str, int]
    unexpected: int
    deadman_trips: int
    ttl_expiries: int
    last_alive_s: float | None
    last_drive_s: float | None
    stalled_discarded: int


def check_link_path(path: str) -> None:
    """Check that the emulator may make its symlink at ``path``.

    Free paths are fine, and so is a symlink to a pty, live or dangling (what an emulator
    makes; a dangling one is left by an emulator that was killed). Anything else is kept.

    Args:
        path: Where the symlink to the pty is to be made.

    Raises:
        LinkConfigError: If ``path`` is a regular file, a folder, a device, a fifo or a
            socket, or a symlink whose target is not a pty, or its folder is missing; the
            message says which.
    """
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise LinkConfigError(
                f"link path {path}: its folder {folder} does not exist; make it or pass "
                "another path"
            ) from None
        return
    except OSError as err:
        raise LinkConfigError(f"link path {path}: cannot inspect it ({err})") from err
    if stat.S_ISLNK(info.st_mode):
        target = os.path.join(os.path.dirname(path), os.readlink(path))
        target = os.path.normpath(target)
        if _PTY_PATH.fullmatch(target):
            return
        what = f"a symlink to {target}, which is not a pty"
    elif stat.S_ISREG(info.st_mode):
        what = f"a regular file of {info.st_size} bytes"
    elif stat.S_ISDIR(info.st_mode):
        what = "a folder"
    elif stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode):
        what = "a device"
    else:
        what = "a fifo or a socket"
    raise LinkConfigError(
        f"link path {path}: it exists and is {what}; the emulator replaces only its own "
        "symlink to a pty, so it is left as it was. Remove it yourself or pass another path"
    )


def _make_link(device_path: str, link_path: str) -> None:
    """Point ``link_path`` at ``device_path``: create it, or swap an emulator's link."""
    try:
        os.symlink(device_path, link_path)  # atomic: fails if anything appeared meanwhile
        return
    except FileExistsError:
        # An emulator's link (checked again: it may have changed since start() looked).
        # The swap below has a gap of microseconds between this check and the rename.
        check_link_path(link_path)
    temp = f"{link_path}.{os.getpid()}.tmp"
    os.symlink(device_path, temp)
    try:
        os.replace(temp, link_path)
    except OSError:
        os.unlink(temp)
        raise


class Emulator:
    """The MCU side of the protocol, running on its own thread behind a pty.

    Args:
        config: MCU settings; defaults to :class:`EmulatorConfig()`.
        link_path: If given, a symlink made at this path to the pty on ``start()`` and
            removed on ``stop()`` if it still points at this emulator's pty. Only a
            symlink to a pty (live, or dangling: one an emulator left behind) is replaced,
            atomically; ``start()`` refuses anything else found there (see
            :func:`check_link_path`), so it never destroys a file.
    """

    _wakeup: Wakeup  # made by open() / start()

    def __init__(self, config: EmulatorConfig | None = None, *, link_path: str | None = None):
        self.config = config or EmulatorConfig()
        self.link_path = link_path
        self._cond = threading.Condition()
        self._command = AppliedCommand(0, 0, STATE_STOPPED, 0, time.monotonic())
        self._fault_flags = 0
        self._battery_mv = self.config.battery_mv
        self._thread: threading.Thread | None = None
        self._stopping = False
        self._stalled = False
        self._plug_request: tuple[bool, threading.Event] | None = None
        self._master = self._slave = -1
        self._device_path = ""
        self._decoder = FrameDecoder(
            version=self.config.protocol_version, on_foreign_hello=self._on_foreign_hello
        )
        self._stops: deque[MotorStop] = deque(maxlen=1000)
        self._drive_times: deque[float] = deque(maxlen=1000)
        self._reset_counters()

    def _reset_counters(self) -> None:
        self._session = False
        self._tx_seq = 0
        self._drive_seq = 0
        self._last_alive: float | None = None
        self._last_drive: float | None = None
        self._stalled_discarded = 0
        self._silent = False
        self._expiry_s = 0.0
        self._frames_sent = 0
        self._tx_dropped = 0
        self._unexpected = 0
        self._deadman_trips = 0
        self._ttl_expiries = 0
        self._resyncs_reported = 0
        self._boot_s = time.monotonic()

    def __str__(self) -> str:
        return f"Emulator({self.port_path or 'not started'})"

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def device_path(self) -> str:
        """The pty's slave device, e.g. ``/dev/pts/7`` ("" before ``start()``)."""
        return self._device_path

    @property
    def port_path(self) -> str:
        """The path a host opens: ``link_path`` if given, else ``device_path``."""
        if not self._device_path:
            return ""
        return self.link_path or self._device_path

    def start(self) -> None:
        """Create the pty, make the symlink and start answering.

        Raises:
            MotorLinkError: If already started.
            LinkConfigError: If ``link_path`` holds something other than a symlink to a
                pty (a file, a folder, a device, a symlink elsewhere); it is left as it was.
        """
        if self._thread is not None:
            raise MotorLinkError(f"{self}: start() called twice; create a new Emulator")
        if self.link_path:
            check_link_path(self.link_path)
        self._open_pty()
        self._wakeup = Wakeup()
        self._reset_counters()
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name=f"emulator {self}", daemon=True)
        self._thread.start()
        logger.info("%s started on %s", self, self._device_path)

    def stop(self) -> None:
        """Stop answering and close the pty: to the host this is an unplugged cable."""
        thread = self._thread
        if thread is None or self._stopping:
            return
        self._stopping = True
        self._wakeup.set()
        thread.join(timeout=5.0)
        self._close_pty()
        self._wakeup.close()
        logger.info("%s stopped", self)

    def unplug(self) -> None:
        """Close the pty and remove the symlink (the cable pulled out, as a by-id path goes).

        The MCU runs on: its TTL and deadman stop the motors, as on a battery-powered robot.

        Raises:
            MotorLinkError: If not started, or the emulator's thread did not answer.
        """
        self._replug(False)

    def replug(self) -> None:
        """Make a new pty and point ``link_path`` at it (the cable put back).

        Raises:
            MotorLinkError: If not started, or the emulator's thread did not answer.
        """
        self._replug(True)

    def _replug(self, plugged: bool) -> None:
        if self._thread is None or self._stopping:
            raise MotorLinkError(f"{self}: not running; call start() first")
        done = threading.Event()
        with self._cond:
            self._plug_request = (plugged, done)
        self._wakeup.set()
        if not done.wait(5.0):
            raise MotorLinkError(f"{self}: the emulator thread did not answer a (un)plug")
        logger.info("%s %s", self, "plugged in" if plugged else "unplugged")

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing, before any host opens it
        os.set_blocking(master, False)
        device_path = os.ttyname(slave)
        if self.link_path:
            try:
                _make_link(device_path, self.link_path)
            except (OSError, LinkConfigError):
                os.close(master)
                os.close(slave)
                raise
        self._master, self._slave, self._device_path = master, slave, device_path

    def _close_pty(self) -> None:
        if self._master < 0:
            return
        link = self.link_path
        if link and os.path.islink(link) and os.readlink(link) == self._device_path:
            os.unlink(link)
        with self._cond:  # inject() writes from other threads under the lock
            os.close(self._master)
            os.close(self._slave)
            self._master = self._slave = -1

    def _serve_plug_request(self) -> None:
        with self._cond:
            request, self._plug_request = self._plug_request, None
        if request is None:
            return
        plugged, done = request
        try:
            if plugged and self._master < 0:
                self._open_pty()
            elif not plugged:
                self._close_pty()
                self._decoder.reset()
        except (OSError, LinkConfigError) as err:
            logger.error("%s: replug failed: %s", self, err)
        done.set()

    def applied(self) -> tuple[int, int]:
        """Return the applied (v, phi); safe from any thread."""
        with self._cond:
            return self._command.v, self._command.phi

    def command(self) -> AppliedCommand:
        """Return the applied command with its state, seq and time; safe from any thread."""
        with self._cond:
            return self._command

    def wait_for(
        self, predicate: Callable[[AppliedCommand], bool], timeout_s: float
    ) -> AppliedCommand | None:
        """Wait until the applied command satisfies ``predicate``.

        Args:
            predicate: Called with each new :class:`AppliedCommand`, under a lock.
            timeout_s: Longest wait in s.

        Returns:
            The first command satisfying it, or None on timeout.
        """
        with self._cond:
            if self._cond.wait_for(lambda: predicate(self._command), timeout_s):
                return self._command
            return None

    def set_fault_flags(self, flags: int) -> None:
        """Set the FAULT_* bits reported in TELEMETRY (emulates a driver or battery fault).

        Args:
            flags: OR of protocol.FAULT_* bits, 0..255.
        """
        if type(flags) is not int or not 0 <= flags <= 0xFF:
            raise ValueError(f"{self}: fault flags expected an int in 0..255, got {flags!r}")
        with self._cond:
            self._fault_flags = flags
        if self._thread is not None:
            self._wakeup.set()  # a motor fault stops the motors at once, on the MCU's thread

    def set_battery_mv(self, battery_mv: int) -> None:
        """Set the battery voltage reported in TELEMETRY (LOW_BATTERY below the threshold).

        Args:
            battery_mv: The voltage in mV, 0..65535.
        """
        if type(battery_mv) is not int or not 0 <= battery_mv <= 0xFFFF:
            raise ValueError(f"{self}: battery_mv expected an int in 0..65535, got {battery_mv!r}")
        with self._cond:
            self._battery_mv = battery_mv

    def stall(self) -> None:
        """Stop reading and answering (a hung main loop); the TTL and deadman go on."""
        self._set_stalled(True)

    def resume(self) -> None:
        """Answer again; bytes that came while stalled are discarded (a UART overrun)."""
        self._set_stalled(False)

    def _set_stalled(self, stalled: bool) -> None:
        with self._cond:
            self._stalled = stalled
        if self._thread is not None:
            self._wakeup.set()
        logger.info("%s %s", self, "stalled" if stalled else "resumed")

    def inject(self, data: bytes) -> None:
        """Write raw bytes to the host, as noise on the MCU-to-host line would arrive.

        Args:
            data: Any bytes; frames around them stay whole if the bytes end with 0x00.

        Raises:
            MotorLinkError: If not started or unplugged.
        """
        with self._cond:  # not interleaved with a frame of the emulator's thread
            if self._master < 0:
                raise MotorLinkError(f"{self}: not plugged in; nothing to write to")
            os.write(self._master, data)

    def drives_after(self, t_s: float) -> list[float]:
        """Return when each DRIVE after ``t_s`` arrived (of the last 1000), oldest first.

        Args:
            t_s: A ``time.monotonic()`` time.
        """
        with self._cond:
            return [d for d in self._drive_times if d > t_s]

    def motor_stops(self) -> list[MotorStop]:
        """Return each time the motors stopped while driving (the last 1000), oldest first."""
        with self._cond:
            return list(self._stops)

    def stats(self) -> EmulatorStats:
        """Return a snapshot of the counters."""
        with self._cond:
            return EmulatorStats(
                frames_received=self._decoder.frames,
                frames_sent=self._frames_sent,
                tx_dropped=self._tx_dropped,
                rejected=self._decoder.rejected(),
                unexpected=self._unexpected,
                deadman_trips=self._deadman_trips,
                ttl_expiries=self._ttl_expiries,
                last_alive_s=self._last_alive,
                last_drive_s=self._last_drive,
                stalled_discarded=self._stalled_discarded,
            )

    def _run(self) -> None:
        next_telemetry_s = 0.0
        was_stalled = False
        while not self._stopping:
            self._serve_plug_request()
            now = time.monotonic()
            if self._expire(now) or self._motor_fault_stop(now):
                next_telemetry_s = now  # report a stop the MCU decided at once
            with self._cond:
                stalled = self._stalled
            if was_stalled and not stalled:
                self._discard_input()
            was_stalled = stalled
            if self._session and now >= next_telemetry_s and not stalled:
                self._send_telemetry(now)
                next_telemetry_s = now + self.config.telemetry_interval_ms / 1000
            deadline = self._next_deadline(next_telemetry_s)
            timeout_s = None if deadline is None else max(0.0, deadline - time.monotonic())
            deaf = stalled or self._master < 0
            readers = [self._wakeup] if deaf else [self._master, self._wakeup]
            ready, _, _ = select.select(readers, [], [], timeout_s)
            if self._wakeup in ready:
                self._wakeup.drain()
            if self._master in ready:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    continue
                except OSError as err:  # EIO while no slave is open
                    logger.debug("%s read: %s", self, err)
                    time.sleep(0.01)
                    continue
                received_s = time.monotonic()
                for frame in self._decoder.feed(data):
                    if self._handle(frame, received_s):
                        next_telemetry_s = received_s

    def _discard_input(self) -> None:
        while self._master >= 0:
            try:
                data = os.read(self._master, 4096)
            except OSError:  # BlockingIOError when empty, EIO while no slave is open
                break
            if not data:
                break
            self._stalled_discarded += len(data)
        self._decoder.reset()

    def _motor_fault_stop(self, now: float) -> bool:
        """Stop the motors if MOTOR_FAULT is set while driving; return True if it did."""
        with self._cond:
            faulted = bool(self._fault_flags & FAULT_MOTOR)
        if not faulted or self._command.state != STATE_DRIVING:
            return False
        self._apply(0, 0, STATE_STOPPED, now)
        logger.warning("%s motor driver fault: stopped; DRIVE is not applied until it clears", self)
        return True

    def _on_foreign_hello(self, version: int, frame: Frame) -> None:
        """Answer a HELLO of another version in this MCU's own (PROTOCOL.md section 8)."""
        if isinstance(frame.message, Hello):
            logger.warning(
                "%s HELLO of protocol version %d, this MCU speaks %d: answering in %d",
                self,
                version,
                self.config.protocol_version,
                self.config.protocol_version,
            )
            self._send_hello_reply(frame.message.nonce)

    def _next_deadline(self, next_telemetry_s: float) -> float | None:
        deadlines = []
        if self._session:
            deadlines.append(next_telemetry_s)
        if self._last_alive is not None and not self._silent:
            deadlines.append(self._last_alive + self.config.deadman_ms / 1000)
        if self._command.state == STATE_DRIVING:
            deadlines.append(self._expiry_s)
        return min(deadlines) if deadlines else None

    def _expire(self, now: float) -> bool:
        """Apply a TTL expiry or the deadman if due; return True if either stopped."""
        alive_until = (
            None
            if self._last_alive is None or self._silent
            else self._last_alive + self.config.deadman_ms / 1000
        )
        driving = self._command.state == STATE_DRIVING
        if (
            driving
            and now >= self._expiry_s
            and (alive_until is None or self._expiry_s <= alive_until)
        ):
            self._ttl_expiries += 1
            self._apply(0, 0, STATE_TTL_EXPIRED, now)
            logger.info("%s DRIVE seq %d expired after its TTL: stopped", self, self._drive_seq)
            return True
        if alive_until is not None and now >= alive_until:
            self._silent = True
            if self._command.state == STATE_STOPPED:
                return False  # the host stopped the motors itself: silence is no fault
            self._deadman_trips += 1
            self._apply(0, 0, STATE_DEADMAN, now)
            logger.warning(
                "%s deadman: no DRIVE or HEARTBEAT for %d ms: stopped",
                self,
                self.config.deadman_ms,
            )
            return True
        return False

    def _apply(self, v: int, phi: int, state: int, now: float) -> None:
        with self._cond:
            before = self._command
            if before.state == STATE_DRIVING and state != STATE_DRIVING and self._last_drive:
                self._stops.append(MotorStop(now, state, self._last_drive))
            self._command = AppliedCommand(v, phi, state, self._drive_seq, now)
            self._cond.notify_all()

    def _handle(self, frame: Frame, now: float) -> bool:
        """Act on one frame from the host; return True if telemetry should go at once."""
        message = frame.message
        if isinstance(message, Hello):
            self._session = True
            self._last_alive = None
            self._silent = False
            self._drive_seq = 0  # applied_seq names a DRIVE since the last HELLO only
            self._apply(0, 0, STATE_STOPPED, now)
            self._send_hello_reply(message.nonce)
            logger.info("%s session opened by HELLO", self)
            return True
        if isinstance(message, Stop):
            self._apply(0, 0, STATE_STOPPED, now)
        elif isinstance(message, Drive | Heartbeat):
            if not self._session:
                self._send(Ack(frame.seq, ACK_NO_SESSION))
                return False
            self._last_alive = now
            self._silent = False
            with self._cond:
                faulted = bool(self._fault_flags & FAULT_MOTOR)
            if isinstance(message, Drive):
                self._last_drive = now
                with self._cond:
                    self._drive_times.append(now)
            if isinstance(message, Drive) and not faulted:
                self._drive_seq = frame.seq
                self._expiry_s = now + message.ttl_ms / 1000
                self._apply(message.v, message.phi, STATE_DRIVING, now)
        else:
            self._unexpected += 1
            return False
        self._send(Ack(frame.seq, ACK_OK if self._session else ACK_NO_SESSION))
        return False

    def _send_hello_reply(self, nonce: int) -> None:
        cfg = self.config
        self._send(HelloReply(nonce, cfg.fw_major, cfg.fw_minor, cfg.deadman_ms))

    def _send_telemetry(self, now: float) -> None:
        resyncs = self._decoder.resyncs
        with self._cond:
            command = self._command
            flags = self._fault_flags
            battery_mv = self._battery_mv
        if battery_mv < self.config.low_battery_mv:
            flags |= FAULT_LOW_BATTERY
        if resyncs != self._resyncs_reported:
            flags |= FAULT_RX_ERRORS
            self._resyncs_reported = resyncs
        self._send(
            Telemetry(
                v=command.v,
                phi=command.phi,
                state=command.state,
                fault_flags=flags,
                battery_mv=battery_mv,
                uptime_ms=int((now - self._boot_s) * 1000) & 0xFFFFFFFF,
                applied_seq=command.seq,
            )
        )

    def _send(self, message: Message) -> None:
        self._tx_seq = next_seq(self._tx_seq)
        frame = encode_frame(message, self._tx_seq, version=self.config.protocol_version)
        with self._cond:
            if self._master < 0:
                self._tx_dropped += 1  # unplugged
                return
            try:
                os.write(self._master, frame)
                self._frames_sent += 1
            except BlockingIOError:
                self._tx_dropped += 1  # nobody drains the pty: drop, as a UART would
