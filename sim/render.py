"""Rendering what a robot's camera sees, and a frame source that serves those frames.

:func:`render_frame` draws a BGR uint8 frame with the colours of
:data:`cvarl.sim.camera.COLORS_BGR`: sky, then the green floor, the grey walls, the white
lines, the blue goal mouth, and the other robots (yellow boxes) and the red ball from far to
near. Polygons are clipped in 3-D at the near plane, then to the image, and filled with
sub-pixel vertex precision and no anti-aliasing, so every pixel carries one clean colour.
The ball is drawn as the ellipse centred on the projection of its centre with semi-axes
``fx * r / depth`` and ``fy * r / depth`` (the small perspective shift of a sphere's image
near the border is ignored), so the red blob's centroid is the ball feature.

:class:`SimFrameSource` wraps a :class:`~cvarl.sim.world.World` as a camera: ``read()``
returns ``(frame_bgr, t_s)`` and :meth:`SimFrameSource.features` the projected ground-truth
features of that same frame.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from cvarl.sim.camera import COLORS_BGR, Camera

if TYPE_CHECKING:
    from cvarl.sim.world import World

__all__ = ["SimFrameSource", "blank_frame", "render_frame"]

_SHIFT = 4
_SCALE = 1 << _SHIFT
_PAD_PX = 8.0


def _fill(img: NDArray[np.uint8], poly: Sequence[tuple[float, float]], color: tuple) -> None:
    if len(poly) >= 3:
        # Pixel centres are at integer coordinates, as in the features.
        pts = np.round(np.asarray(poly) * _SCALE).astype(np.int32)
        cv2.fillPoly(img, [pts], color, cv2.LINE_8, _SHIFT)


def blank_frame(camera: Camera) -> NDArray[np.uint8]:
    """Return a frame of the camera's size filled with the sky colour."""
    cfg = camera.config
    img = np.empty((cfg.height_px, cfg.width_px, 3), dtype=np.uint8)
    img[:] = COLORS_BGR["sky"]
    return img


def render_frame(
    camera: Camera,
    *,
    ball: tuple[float, float, float],
    robots: Sequence[tuple[float, float, float, float, float, float]] = (),
    background: NDArray[np.uint8] | None = None,
) -> NDArray[np.uint8]:
    """Render the camera's view of the field, the ball and some robots.

    Args:
        camera: A posed camera (:meth:`Camera.set_pose` already called).
        ball: (x_m, y_m, radius_m) of the ball.
        robots: Boxes (x_m, y_m, heading_rad, half_length_m, half_width_m, height_m) to draw.
        background: A :func:`blank_frame` to start from (copied, not changed); filling a
            frame with a colour costs more than copying one, so callers keep one.

    Returns:
        A BGR uint8 image of shape (height_px, width_px, 3).
    """
    field = camera.field
    img = (background if background is not None else blank_frame(camera)).copy()
    _fill(
        img,
        camera.image_polygon([(x, y, 0.0) for x, y in field.boundary], _PAD_PX),
        COLORS_BGR["floor"],
    )
    wall_h = field.config.wall_height_m
    for (x0, y0), (x1, y1) in field.walls:
        quad = ((x0, y0, 0.0), (x1, y1, 0.0), (x1, y1, wall_h), (x0, y0, wall_h))
        _fill(img, camera.image_polygon(quad, _PAD_PX), COLORS_BGR["wall"])
    half_w = field.config.line_width_m / 2
    for x0, y0, x1, y1 in field.lines:
        dx, dy = x1 - x0, y1 - y0
        n = max((dx * dx + dy * dy) ** 0.5, 1e-12)
        ox, oy = -dy / n * half_w, dx / n * half_w
        strip = (
            (x0 + ox, y0 + oy, 0.0),
            (x1 + ox, y1 + oy, 0.0),
            (x1 - ox, y1 - oy, 0.0),
            (x0 - ox, y0 - oy, 0.0),
        )
        _fill(img, camera.image_polygon(strip, _PAD_PX), COLORS_BGR["line"])
    ul, bl, ur, br = field.goal_corners
    _fill(img, camera.image_polygon((ul, bl, br, ur), _PAD_PX), COLORS_BGR["goal"])
    items: list[tuple[float, Callable[[], None]]] = []
    for box in robots:
        depth = camera.to_camera(box[0], box[1], box[5] / 2)[2]
        items.append(
            (depth, lambda box=box: _fill(img, camera.box_polygon(*box), COLORS_BGR["robot"]))
        )
    bx, by, r = ball
    br_, bd, bf = camera.to_camera(bx, by, r)
    if bf > camera.config.near_m:
        items.append((bf, lambda: _draw_ball(img, camera, br_, bd, bf, r)))
    for _, draw in sorted(items, key=lambda item: -item[0]):
        draw()
    return img


def _draw_ball(
    img: NDArray[np.uint8], camera: Camera, r_m: float, d_m: float, f_m: float, radius_m: float
) -> None:
    u = camera.cx + camera.fx * r_m / f_m
    v = camera.cy + camera.fy * d_m / f_m
    ax, ay = camera.fx * radius_m / f_m, camera.fy * radius_m / f_m
    limit = 4.0 * (camera.config.width_px + camera.config.height_px)
    if abs(u) > limit or abs(v) > limit or ax > limit:
        return
    center = (round(u * _SCALE), round(v * _SCALE))
    axes = (max(round(ax * _SCALE), 1), max(round(ay * _SCALE), 1))
    cv2.ellipse(img, center, axes, 0.0, 0.0, 360.0, COLORS_BGR["ball"], -1, cv2.LINE_8, _SHIFT)


class SimFrameSource:
    """A camera backed by the simulator: frames of one robot's view and their true features.

    Each :meth:`read` first advances the world by one control step with the commands from
    ``commands`` (none: everyone stops), then renders.

    Args:
        world: A reset world.
        robot_id: Whose camera.
        commands: Called before each step with the world; returns robot id -> action index.
    """

    def __init__(
        self,
        world: World,
        robot_id: int = 0,
        commands: Callable[[World], dict[int, int]] | None = None,
    ) -> None:
        self.world = world
        self.robot_id = robot_id
        self._commands = commands
        self._t_s = 0.0
        self._dt_s = 1.0 / world.config.physics.control_hz

    def read(self) -> tuple[NDArray[np.uint8], float]:
        """Step the world once and return (frame_bgr, t_s), t_s the simulated time."""
        commands = self._commands(self.world) if self._commands is not None else {}
        self.world.step(commands)
        self._t_s += self._dt_s
        return self.world.render(self.robot_id), self._t_s

    def features(self) -> dict[str, NDArray[np.float64]]:
        """Return the projected ground-truth features of the frame last read (NaN = not visible)."""
        return self.world.observe(self.robot_id)
