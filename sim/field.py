"""Field geometry: the walled octagon, the goal and the white lines, in metres.

The field (:class:`~cvarl.sim.config.FieldConfig`) is a rectangle whose four corners are cut
by 45-degree panels, so the walls form a convex octagon. The single goal sits in the wall
at x = +length/2, its mouth spanning y in [-goal_width/2, +goal_width/2]; seen from the
field (facing +x), the post at +y is the left post. Physics (walls as pymunk segments) and
the camera (floor, wall and goal polygons) both read this one description.
"""

from __future__ import annotations

import math
from typing import Any

from cvarl.sim.config import FieldConfig

__all__ = ["Field"]

_SQRT2 = math.sqrt(2.0)

Point = tuple[float, float]


class Field:
    """The static geometry of one field.

    Attributes:
        half_length_m: length / 2 (x of the goal line).
        half_width_m: width / 2.
        goal_half_width_m: goal width / 2.
        boundary: The octagon's vertices (x, y), counter-clockwise, starting at the goal end.
        walls: Wall segments ((x0, y0), (x1, y1)) with the goal mouth left open.
        goal_box: The goal's side and back segments, behind the goal line.
        goal_corners: The mouth's corners (x, y, z): upper-left, bottom-left, upper-right,
            bottom-right as seen from the field.
        lines: White floor lines (x0, y0, x1, y1).
        observed_line: The line reported as the "line" object.
    """

    def __init__(self, config: FieldConfig) -> None:
        self.config = config
        hl, hw, c = config.length_m / 2, config.width_m / 2, config.corner_m
        g = config.goal_width_m / 2
        self.half_length_m = hl
        self.half_width_m = hw
        self.goal_half_width_m = g
        self._diag = hl + hw - c
        self.boundary: tuple[Point, ...] = (
            (hl, -hw + c),
            (hl, hw - c),
            (hl - c, hw),
            (-hl + c, hw),
            (-hl, hw - c),
            (-hl, -hw + c),
            (-hl + c, -hw),
            (hl - c, -hw),
        )
        edges = [
            (self.boundary[i], self.boundary[(i + 1) % len(self.boundary)])
            for i in range(len(self.boundary))
        ]
        goal_edge = edges.pop(0)
        self.walls: tuple[tuple[Point, Point], ...] = (
            (goal_edge[0], (hl, -g)),
            ((hl, g), goal_edge[1]),
            *edges,
        )
        d = config.goal_depth_m
        self.goal_box: tuple[tuple[Point, Point], ...] = (
            ((hl, g), (hl + d, g)),
            ((hl + d, g), (hl + d, -g)),
            ((hl + d, -g), (hl, -g)),
        )
        h = config.goal_height_m
        self.goal_corners: tuple[tuple[float, float, float], ...] = (
            (hl, g, h),
            (hl, g, 0.0),
            (hl, -g, h),
            (hl, -g, 0.0),
        )
        self.lines = config.lines_m
        self.observed_line = config.lines_m[config.observed_line]

    def inside(self, x: Any, y: Any, margin_m: float = 0.0) -> Any:
        """Return whether (x, y) lies inside the walls by at least ``margin_m``.

        Floats give a bool; arrays of x and y give a boolean array, point by point.
        """
        ax, ay = abs(x), abs(y)
        return (
            (ax <= self.half_length_m - margin_m)
            & (ay <= self.half_width_m - margin_m)
            & (ax + ay <= self._diag - margin_m * _SQRT2)
        )

    def robot_may_stand(self, x: float, y: float) -> bool:
        """Return whether (x, y) lies inside the walls or the goal box (robots may cover it)."""
        return self.inside(x, y) or (
            self.half_length_m <= x <= self.half_length_m + self.config.goal_depth_m
            and abs(y) <= self.goal_half_width_m
        )

    def in_mouth(self, y: float, margin_m: float = 0.0) -> bool:
        """Return whether a lateral position y lies between the posts by ``margin_m``."""
        return abs(y) < self.goal_half_width_m - margin_m

    def scored(self, x: float, y: float, radius_m: float) -> bool:
        """Return whether a ball at (x, y) is wholly over the goal line inside the goal."""
        return x > self.half_length_m + radius_m and self.in_mouth(y)

    def touches_wall(self, x: float, y: float, radius_m: float, slack_m: float = 0.005) -> bool:
        """Return whether a ball at (x, y) touches a wall outside the goal mouth."""
        if x > 0 and self.in_mouth(y):
            return abs(y) > self.half_width_m - radius_m - slack_m
        return not self.inside(x, y, radius_m + slack_m)

    def clamp_inside(self, x: float, y: float, margin_m: float) -> tuple[float, float]:
        """Return the point nearest (x, y) that lies inside the walls by ``margin_m``."""
        lx, ly = self.half_length_m - margin_m, self.half_width_m - margin_m
        x, y = min(max(x, -lx), lx), min(max(y, -ly), ly)
        d = self._diag - margin_m * _SQRT2
        excess = abs(x) + abs(y) - d
        if excess > 0:
            x -= math.copysign(excess / 2, x)
            y -= math.copysign(excess / 2, y)
        return x, y
