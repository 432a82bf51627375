"""Every Zenoh key expression of cvarl, in one place.

All keys live under a configurable prefix (default ``cvarl``), so two fleets can share one
router. The whole contract is docs/WIRE.md:

| key                          | publisher          | payload                      |
|------------------------------|--------------------|------------------------------|
| ``<p>/robot/<id>/obs``       | onboard            | :class:`ObsAction`           |
| ``<p>/robot/<id>/telemetry`` | onboard            | :class:`Telemetry`           |
| ``<p>/robot/<id>/snapshot``  | onboard            | :class:`Snapshot` (the view) |
| ``<p>/robot/<id>/alive``     | onboard            | liveliness token             |
| ``<p>/robot/<id>/model``     | onboard queryable  | :class:`ModelQuery` / reply  |
| ``<p>/trainer/ack/<id>``     | trainer            | :class:`Ack`                 |
| ``<p>/trainer/alive``        | trainer            | liveliness token             |
| ``<p>/referee/<id>``         | referee (the sim)  | :class:`RefereeEvent`        |

The message classes are in :mod:`cvarl.shared.messages`. A robot id is one key chunk: no
``/``, ``*``, ``$``, ``?``, ``#`` and not empty.

Example:
    >>> Keys().obs("r1")
    'cvarl/robot/r1/obs'
    >>> Keys(prefix="lab").all_obs()
    'lab/robot/*/obs'
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEFAULT_PREFIX", "Keys", "check_chunk"]

DEFAULT_PREFIX = "cvarl"

_FORBIDDEN = frozenset("/*$?#")


def check_chunk(value: str, what: str) -> str:
    """Return ``value`` if it is a valid single key chunk, else raise ValueError.

    Args:
        value: The chunk, for example a robot id.
        what: What the value is, for the error message.

    Raises:
        ValueError: If the chunk is empty or holds one of ``/ * $ ? #``.
    """
    if not isinstance(value, str) or not value or _FORBIDDEN & set(value):
        raise ValueError(
            f"{what} {value!r}: expected a non-empty string without any of '/*$?#' "
            "(it is one Zenoh key chunk)"
        )
    return value


@dataclass(frozen=True, kw_only=True)
class Keys:
    """The key expressions of one fleet.

    Attributes:
        prefix: The leading chunk(s) of every key, for example ``cvarl`` or ``lab/cvarl``.
    """

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        for chunk in self.prefix.split("/"):
            check_chunk(chunk, "zenoh.prefix chunk")

    def robot(self, robot_id: str) -> str:
        """Return ``<prefix>/robot/<id>``, the root of one robot's keys."""
        return f"{self.prefix}/robot/{check_chunk(robot_id, 'robot id')}"

    def obs(self, robot_id: str) -> str:
        """Return the key a robot publishes its ObsAction records on."""
        return f"{self.robot(robot_id)}/obs"

    def telemetry(self, robot_id: str) -> str:
        """Return the key a robot publishes its Telemetry on."""
        return f"{self.robot(robot_id)}/telemetry"

    def snapshot(self, robot_id: str) -> str:
        """Return the key a robot publishes its camera snapshots (the operator's view) on."""
        return f"{self.robot(robot_id)}/snapshot"

    def alive(self, robot_id: str) -> str:
        """Return the key of a robot's liveliness token."""
        return f"{self.robot(robot_id)}/alive"

    def model(self, robot_id: str) -> str:
        """Return the key of a robot's model queryable (status, push, rollback)."""
        return f"{self.robot(robot_id)}/model"

    def ack(self, robot_id: str) -> str:
        """Return the key the trainer acknowledges a robot's stored records on."""
        return f"{self.prefix}/trainer/ack/{check_chunk(robot_id, 'robot id')}"

    def referee(self, robot_id: str) -> str:
        """Return the key a referee reports a robot's events (rewards) on."""
        return f"{self.prefix}/referee/{check_chunk(robot_id, 'robot id')}"

    def trainer_alive(self) -> str:
        """Return the key of the trainer's liveliness token."""
        return f"{self.prefix}/trainer/alive"

    def all_obs(self) -> str:
        """Return the key expression matching every robot's ObsAction records."""
        return f"{self.prefix}/robot/*/obs"

    def all_telemetry(self) -> str:
        """Return the key expression matching every robot's Telemetry."""
        return f"{self.prefix}/robot/*/telemetry"

    def all_snapshots(self) -> str:
        """Return the key expression matching every robot's camera snapshots."""
        return f"{self.prefix}/robot/*/snapshot"

    def all_referee(self) -> str:
        """Return the key expression matching every robot's referee events."""
        return f"{self.prefix}/referee/*"

    def all_alive(self) -> str:
        """Return the key expression matching every robot's liveliness token."""
        return f"{self.prefix}/robot/*/alive"

    def robot_of(self, key: str) -> str:
        """Return the robot id inside a robot key (``<prefix>/robot/<id>/...``).

        Raises:
            ValueError: If ``key`` is not a robot key under this prefix.
        """
        head = f"{self.prefix}/robot/"
        if not key.startswith(head):
            raise ValueError(f"key {key!r}: expected one starting with {head!r}")
        robot_id = key[len(head) :].split("/", 1)[0]
        return check_chunk(robot_id, "robot id")
