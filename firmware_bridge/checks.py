"""Range checks shared by the link's and the emulator's config dataclasses."""

from __future__ import annotations

from collections.abc import Iterable

from cvarl.firmware_bridge.errors import LinkConfigError

__all__ = ["check_int_fields"]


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
