"""Config dataclasses of the firmware bridge: the host link's and the emulated MCU's.

Frozen, keyword-only and validated on construction; an out-of-range value raises
:class:`LinkConfigError` naming its dotted key (``link.ttl_ms``, ``emulator.deadman_ms``).
They load from TOML with ``cvarl.shared.config.load_toml`` like every config in cvarl (the
loader lives in ``shared``, which ``firmware_bridge`` does not import).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from cvarl.firmware_bridge.errors import LinkConfigError
from cvarl.firmware_bridge.protocol import MAX_TTL_MS

__all__ = ["EmulatorConfig", "LinkConfig", "check_int_fields"]

_TTL_PERIODS = 3  # default DRIVE TTL: this many control periods


def check_int_fields(config: object, section: str, bounds: Iterable[tuple[str, int, int]]) -> None:
    """Check that each named field of ``config`` is an int within its bounds.

    Args:
        config: The dataclass instance.
        section: Its dotted name in a config file, e.g. ``"link"``.
        bounds: ``(field name, lowest, highest)`` per field, checked in order.

    Raises:
        LinkConfigError: Naming the first field out of range as ``section.field``.
    """
    for name, low, high in bounds:
        value = getattr(config, name)
        if type(value) is not int or not low <= value <= high:
            raise LinkConfigError(
                f"{section}.{name}: expected an int in {low}..{high}, got {value!r}"
            )


@dataclass(frozen=True, kw_only=True)
class LinkConfig:
    """Settings of the host side of the motor link.

    Attributes:
        port: Serial device path (prefer /dev/serial/by-id/...), or a pty / symlink.
        baud: Baud rate.
        control_hz: The caller's control rate; sets the default DRIVE TTL.
        ttl_ms: Time-to-live of each DRIVE; None means 3 control periods (100 ms at 30 Hz).
        heartbeat_interval_ms: Send HEARTBEAT when nothing was sent for this long.
        ack_timeout_ms: Declare the link lost when a frame stays unacknowledged this long.
        hello_timeout_ms: Give up a connect attempt when HELLO_REPLY takes longer.
        reconnect_initial_ms: First delay before reconnecting; doubles per failed try.
        reconnect_max_ms: Longest delay between reconnect attempts.
        write_timeout_ms: pyserial write timeout.
        stop_timeout_ms: On close, wait this long for the STOP's ACK.
    """

    port: str = "/dev/ttyACM0"
    baud: int = 115200
    control_hz: float = 30.0
    ttl_ms: int | None = None
    heartbeat_interval_ms: int = 100
    ack_timeout_ms: int = 300
    hello_timeout_ms: int = 300
    reconnect_initial_ms: int = 50
    reconnect_max_ms: int = 1000
    write_timeout_ms: int = 50
    stop_timeout_ms: int = 200

    def __post_init__(self) -> None:
        if not isinstance(self.port, str) or not self.port:
            raise LinkConfigError(f"link.port: expected a device path, got {self.port!r}")
        if type(self.control_hz) not in (int, float) or not 0 < self.control_hz <= 1000:
            raise LinkConfigError(
                f"link.control_hz: expected 0 < hz <= 1000, got {self.control_hz!r}"
            )
        bounds = [
            ("baud", 50, 4_000_000),
            ("heartbeat_interval_ms", 1, 60_000),
            ("ack_timeout_ms", 1, 60_000),
            ("hello_timeout_ms", 1, 60_000),
            ("reconnect_initial_ms", 1, 60_000),
            ("write_timeout_ms", 1, 60_000),
            ("stop_timeout_ms", 0, 60_000),
        ]
        if self.ttl_ms is not None:
            bounds.append(("ttl_ms", 1, MAX_TTL_MS))
        check_int_fields(self, "link", bounds)
        check_int_fields(self, "link", [("reconnect_max_ms", self.reconnect_initial_ms, 600_000)])

    @property
    def drive_ttl_ms(self) -> int:
        """The TTL ``drive()`` sends by default, in ms."""
        if self.ttl_ms is not None:
            return self.ttl_ms
        return min(MAX_TTL_MS, math.ceil(_TTL_PERIODS * 1000 / self.control_hz))


@dataclass(frozen=True, kw_only=True)
class EmulatorConfig:
    """Settings of the emulated MCU.

    Attributes:
        deadman_ms: Stop when no valid DRIVE or HEARTBEAT arrived for this long.
        telemetry_interval_ms: Period of TELEMETRY while a session is open.
        battery_mv: Battery voltage reported in TELEMETRY (at start; ``set_battery_mv``).
        low_battery_mv: LOW_BATTERY is set while the battery is below this.
        fw_major: Firmware major version reported in HELLO_REPLY.
        fw_minor: Firmware minor version reported in HELLO_REPLY.
        protocol_version: The version byte the MCU speaks; another than 1 emulates an MCU
            of another protocol version (it drops version-1 frames, answers HELLO only).
    """

    deadman_ms: int = 250
    telemetry_interval_ms: int = 50
    battery_mv: int = 12000
    low_battery_mv: int = 10500
    fw_major: int = 1
    fw_minor: int = 0
    protocol_version: int = 1

    def __post_init__(self) -> None:
        check_int_fields(
            self,
            "emulator",
            (
                ("deadman_ms", 10, 60000),
                ("telemetry_interval_ms", 5, 60000),
                ("battery_mv", 0, 0xFFFF),
                ("low_battery_mv", 0, 0xFFFF),
                ("fw_major", 0, 0xFF),
                ("fw_minor", 0, 0xFF),
                ("protocol_version", 0, 0xFF),
            ),
        )
