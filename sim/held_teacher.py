"""A hand-coded controller held by a robot's action rule: what a copy of it can at best do.

A student that copies a teacher acts on the robot's own features under the robot's action
rule (:class:`~cvarl.shared.policy.HeldChoice`): it decides only when the rule lets it, and
an action it chose lasts while the rule holds it. :class:`HeldTeacherPartner` plays the
teacher that way: the controller decides on true state at exactly the frames the rule
makes a decision, and its action is held in between, the rule's key computed from the
robot's camera features through the robot's own models (:class:`~cvarl.shared.
canonical_state.CanonicalState`, as a ``tiles`` bundle computes it). What it scores is
the most a perfect copy under that rule could score; the rule that keeps most of the free
teacher's skill is the one to deploy.

Keys (:data:`RULE_KEYS`): ``three_bin`` (the 3-bin quantization of the canonical states
and the visibility codes, a ``tiles`` bundle's key today), ``tiles`` (the set of active
tile rows: any tile boundary crossed re-decides), ``none`` (no key: the ``fixed`` rule or
every frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import Estimator
from cvarl.shared.canonical_state import CanonicalState
from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import HeldChoice, HoldConfig
from cvarl.shared.tiles import TileCoder, TileSpec
from cvarl.sim.behaviors import Behavior
from cvarl.sim.world import World, features_to_arrays

__all__ = ["RULE_KEYS", "ActionRule", "HeldTeacherPartner"]

RULE_KEYS = ("three_bin", "tiles", "none")


@dataclass(frozen=True)
class ActionRule:
    """One candidate action rule: how long a decision lasts, and the key it lasts for.

    Attributes:
        name: Its label in tables.
        hold: The hold (its ``rule`` and ``cap_steps``).
        key: One of :data:`RULE_KEYS`.
    """

    name: str
    hold: HoldConfig
    key: str = "none"

    def __post_init__(self) -> None:
        if self.key not in RULE_KEYS:
            raise ConfigError(f"ActionRule.key: expected one of {RULE_KEYS}, got {self.key!r}")
        if self.key == "none" and self.hold.enabled and self.hold.rule == "state":
            raise ConfigError(
                f"ActionRule {self.name}: the state rule needs a key (three_bin or tiles)"
            )


class HeldTeacherPartner:
    """A controller deciding on true state only where the robot's action rule decides.

    Args:
        behavior: The hand-coded controller.
        rule: The action rule.
        estimators: The robot's models, one per object it observes (for the key).
        width_px: The camera's image width (the lost-side codes).
        tiles: The tile coding of the ``tiles`` key; ``None`` for the other keys.

    Raises:
        ConfigError: If the ``tiles`` key has no tile coding.
    """

    def __init__(
        self,
        behavior: Behavior,
        rule: ActionRule,
        estimators: Sequence[Estimator],
        *,
        width_px: int,
        tiles: TileSpec | None = None,
    ) -> None:
        if rule.key == "tiles" and tiles is None:
            raise ConfigError(f"ActionRule {rule.name}: the tiles key needs a tile coding")
        self.behavior = behavior
        self.rule = rule
        self.objects = tuple(est.object for est in estimators)
        self.state = CanonicalState(
            estimators,
            width_px=width_px,
            leading=[est.n for est in estimators],
            current_frame=True,
        )
        self._coder = TileCoder(tiles) if rule.key == "tiles" else None
        self._choice = HeldChoice(rule.hold)
        #: Decisions and frames since construction (how often the controller was asked).
        self.decisions = 0
        self.frames = 0

    def reset(self, seed: int) -> None:
        """Start a trial: the controller, the rule and the features' history."""
        self.behavior.reset(seed)
        self._choice.reset()
        self.state.reset()

    def act(self, world: World, robot: int) -> int:
        """Return the held action, or the controller's on true state at a decision."""
        key = 0
        if self.rule.key != "none":
            ys = features_to_arrays(world.observe_tuples(robot, self.objects))
            key, codes = self.state.observe(ys)
            if self._coder is not None:
                key = hash(self._coder.active(self.state.z, codes).tobytes())
        truth = world.truth(robot)
        action = self._choice.act(key, lambda: self._decide(truth))
        self.behavior.executed(action)
        if self.rule.key != "none":
            self.state.push(ACTION_TABLE[action], ys)
        self.frames += 1
        return action

    def _decide(self, truth: dict[str, object]) -> int:
        self.decisions += 1
        return self.behavior.act(truth)
