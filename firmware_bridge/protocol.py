"""The serial protocol between the host and the motor MCU: pure encode and decode, no I/O.

A frame on the wire is ``COBS(body) ‖ CRC trailer (3 bytes) ‖ 0x00``. The body is
``version (u8) ‖ type (u8) ‖ seq (u16 LE) ‖ payload`` with a fixed payload layout per type.
The CRC is CRC-16/IBM-3740 (also known as CRC-16/CCITT-FALSE) over the COBS-stuffed bytes,
sent as three bytes of 7, 7 and 2 bits, each with bit 7 set, so that no byte of a frame but
its delimiter is 0x00. PROTOCOL.md is the byte-exact specification; this module implements
it and the tests check one against the other.

Why the CRC covers the stuffed bytes: a bit flipped on the wire inside a COBS code byte moves
the decoded zeros around and turns one wire error into many body errors, which a CRC over
the body misses with probability 2**-16. Over the stuffed bytes, every wire error of up to
three bits is detected (CRC-16/IBM-3740 has Hamming distance 4 below 32751 bits).

Example:
    >>> frame = encode_frame(Drive(v=1, phi=-1, ttl_ms=100), seq=7)
    >>> decode_frame(frame[:-1])
    Frame(seq=7, message=Drive(v=1, phi=-1, ttl_ms=100))

COBS and the CRC live in ``framing`` and are re-exported here.
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import ClassVar

from cvarl.firmware_bridge.errors import FrameError
from cvarl.firmware_bridge.framing import CRC_CHECK_VALUE, cobs_decode, cobs_encode, crc16, unstuff

__all__ = [
    "ACK_NO_SESSION",
    "ACK_OK",
    "CRC_CHECK_VALUE",
    "FAULT_FLAG_NAMES",
    "FAULT_LOW_BATTERY",
    "FAULT_MOTOR",
    "FAULT_RX_ERRORS",
    "FRAME_ERROR_REASONS",
    "MAX_FRAME_BYTES",
    "MAX_TTL_MS",
    "PROTOCOL_VERSION",
    "STATE_DEADMAN",
    "STATE_DRIVING",
    "STATE_NAMES",
    "STATE_STOPPED",
    "STATE_TTL_EXPIRED",
    "Ack",
    "Drive",
    "Frame",
    "FrameDecoder",
    "Heartbeat",
    "Hello",
    "HelloReply",
    "Message",
    "Stop",
    "Telemetry",
    "cobs_decode",
    "cobs_encode",
    "crc16",
    "decode_frame",
    "encode_frame",
    "next_seq",
]

PROTOCOL_VERSION = 1
#: Longest span between two delimiters a receiver accepts (stuffed body + trailer).
MAX_FRAME_BYTES = 64
#: Longest time-to-live a DRIVE may carry.
MAX_TTL_MS = 1000

ACK_OK = 0
ACK_NO_SESSION = 1

STATE_DRIVING = 0
STATE_STOPPED = 1
STATE_DEADMAN = 2
STATE_TTL_EXPIRED = 3
STATE_NAMES: dict[int, str] = {
    STATE_DRIVING: "driving",
    STATE_STOPPED: "stopped",
    STATE_DEADMAN: "deadman",
    STATE_TTL_EXPIRED: "ttl_expired",
}

FAULT_LOW_BATTERY = 0x01
FAULT_MOTOR = 0x02
FAULT_RX_ERRORS = 0x04
FAULT_FLAG_NAMES: dict[int, str] = {
    FAULT_LOW_BATTERY: "low_battery",
    FAULT_MOTOR: "motor_fault",
    FAULT_RX_ERRORS: "rx_errors",
}

FRAME_ERROR_REASONS = ("short", "oversize", "crc", "cobs", "version", "type", "length", "value")

_HEADER = "<BBH"
_TRAILER_BYTES = 3
_MIN_FRAME_BYTES = 1 + 4 + _TRAILER_BYTES  # shortest body (header only) is 4 bytes


class Message:
    """Base of the protocol's messages; each subclass is a frozen dataclass.

    Attributes:
        TYPE: The type byte on the wire.
        LAYOUT: ``struct`` format of the payload (little-endian, after the header).
    """

    __slots__ = ()
    TYPE: ClassVar[int]
    LAYOUT: ClassVar[str]


def _is_unit(value: object) -> bool:
    return type(value) is int and -1 <= value <= 1


def _check_range(cls: type, name: str, value: int, low: int, high: int) -> None:
    if type(value) is not int or not low <= value <= high:
        raise FrameError(
            "value", f"{cls.__name__}.{name}: expected an int in {low}..{high}, got {value!r}"
        )


@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Host to MCU on connect: opens a session; the MCU stops and answers HelloReply.

    Attributes:
        nonce: Random u32 the reply echoes, so a stale reply is not taken for this one.
    """

    TYPE: ClassVar[int] = 0x01
    LAYOUT: ClassVar[str] = "I"
    nonce: int

    def __post_init__(self) -> None:
        _check_range(Hello, "nonce", self.nonce, 0, 0xFFFFFFFF)


@dataclass(frozen=True, slots=True)
class Drive(Message):
    """Host to MCU: apply (v, phi) for ``ttl_ms``, then stop unless renewed.

    Attributes:
        v: Drive velocity command, one of -1, 0, 1 (shared.actions).
        phi: Steering command, one of -1, 0, 1; +1 steers left.
        ttl_ms: Time-to-live in ms, 1..MAX_TTL_MS.
    """

    TYPE: ClassVar[int] = 0x02
    LAYOUT: ClassVar[str] = "bbH"
    v: int
    phi: int
    ttl_ms: int

    def __post_init__(self) -> None:
        if not _is_unit(self.v) or not _is_unit(self.phi):
            raise FrameError(
                "value", f"Drive: expected v and phi in -1, 0, 1, got v={self.v!r} phi={self.phi!r}"
            )
        ttl_ms = self.ttl_ms
        if type(ttl_ms) is not int or not 1 <= ttl_ms <= MAX_TTL_MS:
            _check_range(Drive, "ttl_ms", ttl_ms, 1, MAX_TTL_MS)


@dataclass(frozen=True, slots=True)
class Heartbeat(Message):
    """Host to MCU: the host is alive; resets the MCU's deadman, changes no command."""

    TYPE: ClassVar[int] = 0x03
    LAYOUT: ClassVar[str] = ""


@dataclass(frozen=True, slots=True)
class Stop(Message):
    """Host to MCU: stop the motors now."""

    TYPE: ClassVar[int] = 0x04
    LAYOUT: ClassVar[str] = ""


@dataclass(frozen=True, slots=True)
class HelloReply(Message):
    """MCU to host: answer to Hello; the session is open.

    Attributes:
        nonce: The Hello's nonce.
        fw_major: Firmware major version.
        fw_minor: Firmware minor version.
        deadman_ms: The MCU's deadman deadline in ms.
    """

    TYPE: ClassVar[int] = 0x81
    LAYOUT: ClassVar[str] = "IBBH"
    nonce: int
    fw_major: int
    fw_minor: int
    deadman_ms: int

    def __post_init__(self) -> None:
        _check_range(HelloReply, "nonce", self.nonce, 0, 0xFFFFFFFF)
        _check_range(HelloReply, "fw_major", self.fw_major, 0, 0xFF)
        _check_range(HelloReply, "fw_minor", self.fw_minor, 0, 0xFF)
        _check_range(HelloReply, "deadman_ms", self.deadman_ms, 1, 0xFFFF)


@dataclass(frozen=True, slots=True)
class Ack(Message):
    """MCU to host: a DRIVE, HEARTBEAT or STOP arrived.

    Attributes:
        acked_seq: The seq of the frame acknowledged.
        status: ACK_OK, or ACK_NO_SESSION when no Hello opened a session (MCU rebooted).
    """

    TYPE: ClassVar[int] = 0x82
    LAYOUT: ClassVar[str] = "HB"
    acked_seq: int
    status: int

    def __post_init__(self) -> None:
        if type(self.acked_seq) is int and 0 <= self.acked_seq <= 0xFFFF and self.status in (0, 1):
            return
        _check_range(Ack, "acked_seq", self.acked_seq, 0, 0xFFFF)
        _check_range(Ack, "status", self.status, ACK_OK, ACK_NO_SESSION)


@dataclass(frozen=True, slots=True)
class Telemetry(Message):
    """MCU to host, periodically and on every stop the MCU decides itself.

    Attributes:
        v: Applied drive velocity command, -1, 0, 1.
        phi: Applied steering command, -1, 0, 1.
        state: Why the command is what it is: STATE_DRIVING, STATE_STOPPED (by STOP, Hello
            or boot), STATE_DEADMAN or STATE_TTL_EXPIRED.
        fault_flags: OR of FAULT_* bits.
        battery_mv: Battery voltage in mV.
        uptime_ms: Time since the MCU booted in ms, wrapping at 2**32.
        applied_seq: Seq of the last DRIVE applied in this link session (0: none yet).
    """

    TYPE: ClassVar[int] = 0x83
    LAYOUT: ClassVar[str] = "bbBBHIH"
    v: int
    phi: int
    state: int
    fault_flags: int
    battery_mv: int
    uptime_ms: int
    applied_seq: int

    def __post_init__(self) -> None:
        if (
            _is_unit(self.v)
            and _is_unit(self.phi)
            and type(self.state) is int
            and STATE_DRIVING <= self.state <= STATE_TTL_EXPIRED
            and type(self.uptime_ms) is int
            and 0 <= self.uptime_ms <= 0xFFFFFFFF
            and all(type(x) is int for x in (self.fault_flags, self.battery_mv, self.applied_seq))
            and 0 <= self.fault_flags <= 0xFF
            and 0 <= self.battery_mv <= 0xFFFF
            and 0 <= self.applied_seq <= 0xFFFF
        ):
            return  # the common case, checked in one expression (the parser's hot path)
        if not _is_unit(self.v) or not _is_unit(self.phi):
            raise FrameError(
                "value",
                f"Telemetry: expected v and phi in -1, 0, 1, got v={self.v!r} phi={self.phi!r}",
            )
        _check_range(Telemetry, "state", self.state, STATE_DRIVING, STATE_TTL_EXPIRED)
        _check_range(Telemetry, "fault_flags", self.fault_flags, 0, 0xFF)
        _check_range(Telemetry, "battery_mv", self.battery_mv, 0, 0xFFFF)
        _check_range(Telemetry, "uptime_ms", self.uptime_ms, 0, 0xFFFFFFFF)
        _check_range(Telemetry, "applied_seq", self.applied_seq, 0, 0xFFFF)


@dataclass(frozen=True, slots=True)
class Frame:
    """A decoded frame: the sender's sequence number and the message.

    Attributes:
        seq: The sender's u16 sequence number.
        message: The message.
    """

    seq: int
    message: Message


_MESSAGE_TYPES: tuple[type[Message], ...] = (
    Hello,
    Drive,
    Heartbeat,
    Stop,
    HelloReply,
    Ack,
    Telemetry,
)
_BY_TYPE: dict[int, tuple[type[Message], struct.Struct]] = {
    cls.TYPE: (cls, struct.Struct(_HEADER + cls.LAYOUT)) for cls in _MESSAGE_TYPES
}
_FIELD_NAMES: dict[type[Message], tuple[str, ...]] = {
    cls: tuple(f.name for f in fields(cls))
    for cls in _MESSAGE_TYPES  # type: ignore[arg-type]
}


def next_seq(seq: int) -> int:
    """Return the seq after ``seq``: +1, wrapping 0xFFFF -> 0x0001 (0 is never sent).

    Args:
        seq: The last seq sent, or 0 before the first frame.
    """
    return seq % 0xFFFF + 1


def encode_frame(message: Message, seq: int, *, version: int = PROTOCOL_VERSION) -> bytes:
    """Encode one message as a complete wire frame, delimiter included.

    Args:
        message: Any protocol message.
        seq: The sender's sequence number, 1..65535 (0 is reserved: "none").
        version: The version byte; another than PROTOCOL_VERSION only to emulate an MCU of
            another version (the layouts stay version 1's).

    Returns:
        The bytes to write.

    Raises:
        ValueError: If ``seq`` or ``version`` is out of range or ``message`` is not a
            protocol message.
    """
    entry = _BY_TYPE.get(getattr(message, "TYPE", -1))
    if entry is None or not isinstance(message, entry[0]):
        raise ValueError(f"encode_frame: expected a protocol message, got {message!r}")
    if type(seq) is not int or not 1 <= seq <= 0xFFFF:
        raise ValueError(f"encode_frame: seq expected an int in 1..65535, got {seq!r}")
    if type(version) is not int or not 0 <= version <= 0xFF:
        raise ValueError(f"encode_frame: version expected an int in 0..255, got {version!r}")
    cls, layout = entry
    values = [getattr(message, name) for name in _FIELD_NAMES[cls]]
    stuffed = cobs_encode(layout.pack(version, cls.TYPE, seq, *values))
    crc = crc16(stuffed)
    trailer = bytes((0x80 | (crc & 0x7F), 0x80 | ((crc >> 7) & 0x7F), 0x80 | (crc >> 14)))
    return stuffed + trailer + b"\x00"


def decode_frame(span: bytes, *, version: int = PROTOCOL_VERSION) -> Frame:
    """Decode the bytes between two delimiters.

    Checks, in this order: length, trailer form and CRC, COBS, version, type, payload
    length, field values (seq 0 included: it is reserved).

    Args:
        span: The bytes of one frame, without the 0x00 delimiter.
        version: The protocol version the receiver speaks.

    Returns:
        The frame.

    Raises:
        FrameError: Naming the first check that failed in ``reason``.
    """
    n = len(span)
    if n > MAX_FRAME_BYTES:
        raise FrameError("oversize", f"frame of {n} bytes: expected at most {MAX_FRAME_BYTES}")
    if n < _MIN_FRAME_BYTES:
        raise FrameError("short", f"frame of {n} bytes: expected at least {_MIN_FRAME_BYTES}")
    stuffed = span[:-3]
    crc = binascii.crc_hqx(stuffed, 0xFFFF)
    if (
        span[-3] != 0x80 | (crc & 0x7F)
        or span[-2] != 0x80 | ((crc >> 7) & 0x7F)
        or span[-1] != 0x80 | (crc >> 14)
    ):
        raise _crc_error(span[-3:], crc)
    body = unstuff(stuffed)
    if len(body) < 4:
        raise FrameError("short", f"body of {len(body)} bytes: expected a 4-byte header")
    if body[0] != version:
        raise FrameError(
            "version",
            f"protocol version {body[0]}: expected {version}; update the firmware or the host",
            version=body[0],
            hello=_foreign_hello(body),
        )
    entry = _BY_TYPE.get(body[1])
    if entry is None:
        raise FrameError("type", f"message type {body[1]:#04x}: not defined in version 1")
    cls, layout = entry
    if len(body) != layout.size:
        raise FrameError(
            "length", f"{cls.__name__} body of {len(body)} bytes: expected {layout.size}"
        )
    values = layout.unpack(body)
    if values[2] == 0:
        raise FrameError("value", f"{cls.__name__} with seq 0: expected 1..65535 (0 is reserved)")
    return Frame(seq=values[2], message=cls(*values[3:]))


def _foreign_hello(body: bytearray) -> Frame | None:
    """Decode a HELLO or HELLO_REPLY of another version by the layout all versions keep."""
    entry = _BY_TYPE.get(body[1])
    if entry is None or entry[0] not in (Hello, HelloReply) or len(body) != entry[1].size:
        return None
    values = entry[1].unpack(body)
    try:
        return Frame(seq=values[2], message=entry[0](*values[3:]))
    except FrameError:
        return None


def _crc_error(trailer: bytes, computed: int) -> FrameError:
    t0, t1, t2 = trailer
    if not (t0 & 0x80 and t1 & 0x80 and t2 & 0xFC == 0x80):
        return FrameError(
            "crc", f"CRC trailer {t0:02x} {t1:02x} {t2:02x}: expected 1xxxxxxx 1xxxxxxx 100000xx"
        )
    sent = (t0 & 0x7F) | ((t1 & 0x7F) << 7) | ((t2 & 0x03) << 14)
    return FrameError("crc", f"CRC mismatch: frame says {sent:#06x}, bytes give {computed:#06x}")


class FrameDecoder:
    """Split a byte stream into frames, dropping and counting every bad span.

    Feed it whatever the port returns; it never raises on input bytes. A bad span (any
    :data:`FRAME_ERROR_REASONS`) is dropped and decoding resumes after the next 0x00; a span
    growing past MAX_FRAME_BYTES is dropped as it grows, counted once as ``"oversize"``.

    Args:
        version: The protocol version this receiver speaks.
        on_foreign_hello: Called with each HELLO or HELLO_REPLY of another version (dropped
            and counted as ``"version"`` all the same), so an MCU can answer it in its own
            version and a host can name the MCU's version (PROTOCOL.md section 8).

    Attributes:
        foreign_version: The version byte of the last frame dropped as ``"version"``, or
            None before any.
    """

    def __init__(
        self,
        *,
        version: int = PROTOCOL_VERSION,
        on_foreign_hello: Callable[[int, Frame], None] | None = None,
    ) -> None:
        self._version = version
        self._on_foreign_hello = on_foreign_hello
        self._tail = b""
        self._discarding = False
        self._frames = 0
        self._rejected = dict.fromkeys(FRAME_ERROR_REASONS, 0)
        self.foreign_version: int | None = None

    def feed(self, data: bytes) -> list[Frame]:
        """Consume bytes and return the frames they complete, in order.

        Args:
            data: Any bytes from the stream.

        Returns:
            The valid frames whose delimiter was in ``data``.
        """
        if not data:
            return []
        parts = (self._tail + bytes(data)).split(b"\x00")
        tail = parts.pop()
        frames: list[Frame] = []
        for part in parts:
            if self._discarding:
                self._discarding = False  # the end of an oversize span, already counted
                continue
            if not part:
                continue  # back-to-back delimiters are allowed, e.g. a flush on connect
            try:
                frames.append(decode_frame(part, version=self._version))
            except FrameError as err:
                self._rejected[err.reason] += 1
                if err.version is not None:
                    self._on_version(err)
        if len(tail) > MAX_FRAME_BYTES:
            if not self._discarding:
                self._rejected["oversize"] += 1
                self._discarding = True
            tail = b""
        self._tail = tail
        self._frames += len(frames)
        return frames

    def _on_version(self, err: FrameError) -> None:
        self.foreign_version = err.version
        if isinstance(err.hello, Frame) and self._on_foreign_hello is not None:
            self._on_foreign_hello(err.version, err.hello)

    def reset(self) -> None:
        """Forget a partial frame and the foreign version, e.g. after reopening the port.

        The counters stay.
        """
        self._tail = b""
        self._discarding = False
        self.foreign_version = None

    @property
    def frames(self) -> int:
        """Valid frames decoded so far."""
        return self._frames

    @property
    def resyncs(self) -> int:
        """Spans dropped so far (the decoder resynchronised at the next delimiter)."""
        return sum(self._rejected.values())

    def rejected(self) -> dict[str, int]:
        """Return dropped spans so far by reason (a copy, every reason present)."""
        return dict(self._rejected)
