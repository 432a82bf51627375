"""Whether a robot is online, stale or offline, and what is wrong with it.

``cvarl fleet status`` (:mod:`cvarl.offboard.trainer.fleet_status`) calls a robot

- ``offline`` when it holds no liveliness token or gave no valid reply to a status query;
- ``stale`` when it answered but its last telemetry is older than
  :attr:`HealthRules.stale_after_s` (or it never sent any): its loop, camera or link may
  have stopped while its Zenoh session lives on;
- ``online`` otherwise;

and warns, from its last telemetry, of the failsafe holding it stopped, a stalled camera, a
faulted motor link, and a loop rate below :attr:`HealthRules.min_loop_share` of
:attr:`HealthRules.loop_target_hz`. A robot that is not online, or has a warning, fails the
command (exit 1).
"""

from __future__ import annotations

from dataclasses import dataclass

from cvarl.shared.errors import ConfigError
from cvarl.shared.messages import Telemetry

__all__ = ["HealthRules", "health_warnings", "robot_state"]


@dataclass(frozen=True, kw_only=True)
class HealthRules:
    """What counts as fresh and fast enough.

    Attributes:
        stale_after_s: Telemetry older than this makes an answering robot ``stale`` (a
            robot sends it twice a second by default, ``agent.telemetry_hz``).
        loop_target_hz: The robots' control rate (their ``camera.fps``, 30 by default).
        min_loop_share: A loop rate below this share of the target is warned of.
    """

    stale_after_s: float = 10.0
    loop_target_hz: float = 30.0
    min_loop_share: float = 0.8

    def __post_init__(self) -> None:
        if self.stale_after_s <= 0 or self.loop_target_hz <= 0:
            raise ConfigError(
                f"health: stale_after_s {self.stale_after_s} and loop_target_hz "
                f"{self.loop_target_hz}: expected both > 0"
            )
        if not 0 < self.min_loop_share <= 1:
            raise ConfigError(
                f"health: min_loop_share: expected in (0, 1], got {self.min_loop_share}"
            )


def robot_state(answered: bool, telemetry_age_s: float | None, rules: HealthRules) -> str:
    """Return ``online``, ``stale`` or ``offline`` (see the module docstring).

    Args:
        answered: It holds its token and answered its status query.
        telemetry_age_s: Seconds since its last telemetry came, ``None`` if none ever did.
        rules: The freshness rule.
    """
    if not answered:
        return "offline"
    if telemetry_age_s is None or telemetry_age_s > rules.stale_after_s:
        return "stale"
    return "online"


def health_warnings(telemetry: Telemetry | None, rules: HealthRules) -> tuple[str, ...]:
    """Return what the robot's last telemetry says is wrong, one cause a line.

    A stalled camera or faulted link that the failsafe's reason already names is not
    repeated.
    """
    if telemetry is None:
        return ()
    found = []
    reason = telemetry.stop_reason or ""
    if telemetry.mode == "failsafe":
        found.append(f"failsafe: {reason or 'no reason given'}")
    if not telemetry.camera_ok and not reason.startswith("camera"):
        found.append("camera stalled")
    if not telemetry.link_ok and not reason.startswith("link"):
        found.append("link fault")
    floor_hz = rules.min_loop_share * rules.loop_target_hz
    if telemetry.loop_hz < floor_hz:
        found.append(
            f"loop {telemetry.loop_hz:.1f} Hz, below {100 * rules.min_loop_share:.0f}% of "
            f"its {rules.loop_target_hz:g} Hz target"
        )
    return tuple(found)
