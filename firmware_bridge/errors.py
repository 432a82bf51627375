"""The exceptions of the firmware bridge.

``firmware_bridge`` imports only the standard library and pyserial (DESIGN.md), so it cannot
use ``cvarl.shared.errors``; its classes subclass the matching builtin instead, so a caller
can catch either the class here or ``ValueError`` / ``OSError``. (Its command-line module
also uses ``cvarl.shared.cli_args``, which is itself standard library only.)
"""

from __future__ import annotations

__all__ = ["FirmwareBridgeError", "FrameError", "LinkConfigError", "MotorLinkError"]


class FirmwareBridgeError(Exception):
    """Base of every error the firmware bridge raises."""


class FrameError(FirmwareBridgeError, ValueError):
    """A byte span that is not a valid frame of the protocol.

    Attributes:
        reason: A short machine-readable cause, one of :data:`FRAME_ERROR_REASONS` in
            ``protocol``: ``"short"``, ``"oversize"``, ``"crc"``, ``"cobs"``,
            ``"version"``, ``"type"``, ``"length"`` or ``"value"``.
        version: With reason ``"version"``: the version byte the frame carried.
        hello: With reason ``"version"``: the frame decoded by the version-1 layout when
            it is a HELLO or HELLO_REPLY, whose layout every version keeps (PROTOCOL.md
            section 8), else None.
    """

    def __init__(
        self, reason: str, message: str, *, version: int | None = None, hello: object = None
    ) -> None:
        super().__init__(message)
        self.reason = reason
        self.version = version
        self.hello = hello


class LinkConfigError(FirmwareBridgeError, ValueError):
    """A link or emulator configuration value is out of range."""


class MotorLinkError(FirmwareBridgeError, OSError):
    """The link to the motor MCU is used wrongly (not open, already closed)."""
