"""``cvarl sim view``: an episode as an MP4 or a PNG strip, from above and from each camera.

Each frame is a row: the field from above (walls, goal, robots as boxes with their heading,
the ball), then what each robot's camera sees. A ``.mp4`` path writes every step (OpenCV's
``mp4v`` codec) at the control rate; a ``.png`` path writes one row every ``every`` steps,
stacked.

Example:
    cvarl sim view --env cvarl/Pass-v0 --policy passer --seed 3 --out pass.mp4
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from cvarl.shared.errors import ConfigError
from cvarl.sim.world import World

__all__ = ["draw_top_view", "record_episode", "write_episode"]

_PX_PER_M = 80
_ROBOT_COLOURS = ((0, 200, 255), (255, 120, 0), (200, 0, 200))


def draw_top_view(world: World, height_px: int) -> NDArray[np.uint8]:
    """Draw the field from above, scaled to ``height_px`` rows (BGR)."""
    field = world.field
    margin = 0.6
    width_m = 2 * field.half_length_m + 2 * margin
    height_m = 2 * field.half_width_m + 2 * margin
    scale = _PX_PER_M
    image = np.full((int(height_m * scale), int(width_m * scale), 3), (40, 120, 40), np.uint8)

    def px(x: float, y: float) -> tuple[int, int]:
        return int((x + width_m / 2) * scale), int((height_m / 2 - y) * scale)

    for a, b in (*field.walls, *field.goal_box):
        cv2.line(image, px(*a), px(*b), (200, 200, 200), 3)
    gx = field.half_length_m
    cv2.line(
        image, px(gx, -field.goal_half_width_m), px(gx, field.goal_half_width_m), (255, 80, 0), 4
    )
    half_l, half_w = world._half_l, world._half_w
    for rid in range(world.n_robots):
        x, y, heading = world.robot_pose(rid)
        c, s = math.cos(heading), math.sin(heading)
        corners = [
            px(x + c * dx - s * dy, y + s * dx + c * dy)
            for dx, dy in (
                (half_l, half_w),
                (-half_l, half_w),
                (-half_l, -half_w),
                (half_l, -half_w),
            )
        ]
        colour = _ROBOT_COLOURS[rid % len(_ROBOT_COLOURS)]
        cv2.fillPoly(image, [np.array(corners, np.int32)], colour)
        cv2.line(image, px(x, y), px(x + 0.4 * c, y + 0.4 * s), (0, 0, 0), 2)
        cv2.putText(image, str(rid), px(x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 2)
    bx, by, _, _ = world.ball_state()
    cv2.circle(image, px(bx, by), max(int(world._radius * scale), 3), (0, 0, 255), -1)
    ratio = height_px / image.shape[0]
    return cv2.resize(image, None, fx=ratio, fy=ratio, interpolation=cv2.INTER_AREA)


def _row(world: World) -> NDArray[np.uint8]:
    cameras = [world.render(rid) for rid in range(world.n_robots)]
    top = draw_top_view(world, cameras[0].shape[0])
    return np.hstack([top, *cameras])


def record_episode(env: Any, policy: Any, seed: int) -> tuple[list[NDArray[np.uint8]], str]:
    """Play one episode of a scripted policy; return each step's row and the end event."""
    _, info = env.reset(seed=seed)
    policy.reset(seed)
    world = env.unwrapped.world
    rows = [_row(world)]
    while True:
        _, _, terminated, truncated, info = env.step(policy.act(info))
        rows.append(_row(world))
        if terminated or truncated:
            return rows, str(info.get("event"))


def write_episode(rows: list[NDArray[np.uint8]], path: Path, *, fps: float, every: int) -> None:
    """Write rows as an MP4 (every row) or a PNG strip (one row per ``every`` steps).

    Raises:
        ConfigError: If the suffix is neither ``.mp4`` nor ``.png``, or OpenCV cannot write.
    """
    suffix = path.suffix.lower()
    if suffix == ".mp4":
        height, width = rows[0].shape[:2]
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not writer.isOpened():
            raise ConfigError(f"--out {path}: OpenCV cannot write an MP4 here")
        for row in rows:
            writer.write(row)
        writer.release()
        return
    if suffix != ".png":
        raise ConfigError(f"--out {path}: expected a .mp4 or .png path")
    picked = rows[::every]
    strip = np.vstack(picked)
    scale = min(1.0, 1600 / strip.shape[1])
    strip = cv2.resize(strip, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    if not cv2.imwrite(str(path), strip):
        raise ConfigError(f"--out {path}: OpenCV could not write it")
