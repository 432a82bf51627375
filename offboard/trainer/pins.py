"""Pins: an operator holds a robot at a version, and the trainer pushes it nothing.

A pin is a row of the store's ``pins`` table (schema version 3,
:mod:`cvarl.offboard.trainer.store`), written like a deployment: one row per pin or unpin,
never updated, so the table is the robot's history and its last row says whether it is
pinned. It lives in the store file, so a pin survives a restart of the trainer.

``cvarl model pin`` and ``cvarl model rollback`` (which pins by default) write a pin,
``cvarl model unpin`` releases it; the daemon reads :func:`current_pin` before every push
and keeps a version that passed the gate unpushed while the robot is pinned.
"""

from __future__ import annotations

from dataclasses import dataclass

from cvarl.offboard.trainer.store import Store

__all__ = ["Pin", "current_pin", "current_pins", "pin", "release_hint", "unpin"]


@dataclass(frozen=True, kw_only=True)
class Pin:
    """A robot held at a version by an operator.

    Attributes:
        robot: Robot id.
        version: The version it is held at; ``None``: held at no model.
        time_s: Wall time the pin was set.
        reason: What set it (the command and what the robot said).
    """

    robot: str
    version: int | None
    time_s: float
    reason: str


def pin(store: Store, robot: str, version: int | None, reason: str) -> Pin:
    """Pin a robot at ``version`` (replacing any pin it had); return the pin.

    ``reason`` is kept to its first 1000 characters.
    """
    row = Pin(robot=robot, version=version, time_s=store.clock(), reason=reason[:1000])
    store.db.execute(
        "INSERT INTO pins (robot, version, time_s, pinned, reason) VALUES (?, ?, ?, 1, ?)",
        (row.robot, row.version, row.time_s, row.reason),
    )
    return row


def unpin(store: Store, robot: str, reason: str) -> Pin | None:
    """Release a robot's pin; return the pin released, ``None`` if it had none."""
    held = current_pin(store, robot)
    if held is not None:
        store.db.execute(
            "INSERT INTO pins (robot, version, time_s, pinned, reason) VALUES (?, ?, ?, 0, ?)",
            (robot, held.version, store.clock(), reason[:1000]),
        )
    return held


def current_pin(store: Store, robot: str) -> Pin | None:
    """Return the robot's pin, ``None`` when it is not pinned."""
    return current_pins(store).get(robot)


def current_pins(store: Store) -> dict[str, Pin]:
    """Return every pinned robot's pin."""
    rows = store.db.execute(
        "SELECT robot, version, time_s, reason, pinned FROM pins "
        "WHERE id IN (SELECT MAX(id) FROM pins GROUP BY robot)"
    )
    return {
        robot: Pin(robot=robot, version=version, time_s=time_s, reason=reason)
        for robot, version, time_s, reason, pinned in rows
        if pinned
    }


def release_hint(robot: str) -> str:
    """Return what releases a robot's pin, for messages and logs."""
    return f"'cvarl model unpin --robot {robot}' releases it"
