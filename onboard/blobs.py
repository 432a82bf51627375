"""Colour-blob features: a BGR frame -> the paper's per-object image features.

Per object (Uchibe et al. 1998, §4; layouts in :mod:`cvarl.shared.features`):

| kind    | colour | features, in pixels |
|---------|--------|---------------------|
| `ball`  | red    | centre (x_c, y_c) of the blob |
| `goal`  | blue   | corners UL, BL, UR, BR = argmin(x+y), argmin(x-y), argmax(x-y), argmax(x+y) |
| `line`  | white  | end points along the blob's principal axis, left then right |
| `robot` | yellow | bounding box: centre x, width, height |

Each object has an HSV box from config (OpenCV ranges: H 0..179, S and V 0..255; a box
with ``hsv_min[0] > hsv_max[0]`` wraps the hue through 0, as red needs), an optional
morphological opening, and a minimum area; the largest connected blob of the colour is the
object, and an object without one is not visible (a NaN row).

Pixel convention as in the simulator's camera: x right, y down, the centre of pixel
(column i, row j) at (i, j). The boundary pixels of a blob lie half a pixel inside the
region's outline, so the goal corners and the bounding box are moved out by half a pixel.
A ball blob that touches the image border is clipped; its centre then comes from an ellipse
fitted to the blob's outline away from the border, not from the clipped centroid, and a
ball whose centre is outside the image is not visible (the simulator's rule). The goal's
corners are read off a sub-pixel polygon (sides fitted to the boundary pixels and
intersected), so acute corners cut by the raster come back; a sliver of goal narrower than
about 15 px at the image border can still lose its tip by more than 3 px.

Speed (the naive 640 x 480 pipeline takes 7 ms, docs/DESIGN.md, "Measured pitfalls"): the
frame is first thresholded at a coarse scale (``detect_scale``); each object's
full-resolution work is done only in the region of interest around its largest coarse
blob.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from cvarl.shared.errors import ConfigError
from cvarl.shared.features import FEATURE_NAMES

__all__ = ["BlobExtractor", "BlobsConfig", "ColorConfig", "hsv_mask"]

logger = logging.getLogger(__name__)


def _check_hsv(key: str, value: tuple[int, ...]) -> None:
    limits = (179, 255, 255)
    if len(value) != 3 or not all(
        isinstance(v, int) and 0 <= v <= m for v, m in zip(value, limits, strict=False)
    ):
        raise ConfigError(
            f"{key}: expected [h, s, v] ints within 0..179, 0..255, 0..255, got {value!r}"
        )


@dataclass(frozen=True, kw_only=True)
class ColorConfig:
    """The colour and clean-up of one object.

    Attributes:
        kind: The feature kind (ball, goal, line, robot).
        hsv_min: Lower HSV corner (OpenCV ranges).
        hsv_max: Upper HSV corner; a hue below ``hsv_min``'s wraps through 0.
        open_px: Side of the square opening kernel; 0 or 1 turns the opening off.
        min_area_px: Smallest blob area that counts as the object, in full-size pixels.
    """

    kind: str
    hsv_min: tuple[int, int, int]
    hsv_max: tuple[int, int, int]
    open_px: int = 3
    min_area_px: int = 12

    def __post_init__(self) -> None:
        if self.kind not in FEATURE_NAMES:
            raise ConfigError(
                f"blobs.*.kind: expected one of {sorted(FEATURE_NAMES)}, got {self.kind!r}"
            )
        _check_hsv(f"blobs.{self.kind}.hsv_min", tuple(self.hsv_min))
        _check_hsv(f"blobs.{self.kind}.hsv_max", tuple(self.hsv_max))
        object.__setattr__(self, "hsv_min", tuple(self.hsv_min))
        object.__setattr__(self, "hsv_max", tuple(self.hsv_max))
        if self.hsv_min[1] > self.hsv_max[1] or self.hsv_min[2] > self.hsv_max[2]:
            raise ConfigError(f"blobs.{self.kind}: S and V of hsv_min must not exceed hsv_max")
        if self.open_px < 0 or self.min_area_px < 1:
            raise ConfigError(
                f"blobs.{self.kind}: expected open_px >= 0 and min_area_px >= 1, got "
                f"{self.open_px}, {self.min_area_px}"
            )


def _default(
    kind: str, lo: tuple[int, int, int], hi: tuple[int, int, int], open_px: int
) -> ColorConfig:
    return ColorConfig(kind=kind, hsv_min=lo, hsv_max=hi, open_px=open_px)


@dataclass(frozen=True, kw_only=True)
class BlobsConfig:
    """Per-object colours (defaults match the simulator's saturated colours).

    Attributes:
        objects: Object names to extract, each one of the tables below.
        ball: Red ball.
        goal: Blue goal.
        line: White field line (no opening: a far line is 1-2 px thin).
        robot: Yellow plate of another robot.
        detect_scale: Coarse-scale factor (1, 2 or 4) of the first thresholding pass.
    """

    objects: tuple[str, ...] = ("ball", "goal", "line", "robot")
    ball: ColorConfig = field(
        default_factory=lambda: _default("ball", (170, 120, 70), (10, 255, 255), 3)
    )
    goal: ColorConfig = field(
        default_factory=lambda: _default("goal", (100, 120, 70), (130, 255, 255), 3)
    )
    line: ColorConfig = field(
        default_factory=lambda: _default("line", (0, 0, 200), (179, 40, 255), 0)
    )
    robot: ColorConfig = field(
        default_factory=lambda: _default("robot", (20, 120, 70), (40, 255, 255), 3)
    )
    detect_scale: int = 4

    def __post_init__(self) -> None:
        for name in self.objects:
            if name not in ("ball", "goal", "line", "robot"):
                raise ConfigError(
                    f"blobs.objects: unknown object {name!r}; expected ball, goal, line, robot"
                )
            cfg = getattr(self, name)
            if cfg.kind != name:
                raise ConfigError(f"blobs.{name}.kind: expected {name!r}, got {cfg.kind!r}")
        if self.detect_scale not in (1, 2, 4):
            raise ConfigError(f"blobs.detect_scale: expected 1, 2 or 4, got {self.detect_scale}")

    def colors(self) -> dict[str, ColorConfig]:
        """Return the colour config of every extracted object by name."""
        return {name: getattr(self, name) for name in self.objects}


def hsv_mask(
    hsv: NDArray[np.uint8], color: ColorConfig, out: NDArray[np.uint8] | None = None
) -> NDArray[np.uint8]:
    """Threshold an HSV image by one colour box (255 inside), handling hue wrap-around."""
    lo, hi = color.hsv_min, color.hsv_max
    if lo[0] <= hi[0]:
        return cv2.inRange(hsv, lo, hi, dst=out)
    upper = cv2.inRange(hsv, lo, (179, hi[1], hi[2]))
    lower = cv2.inRange(hsv, (0, lo[1], lo[2]), hi)
    return cv2.bitwise_or(upper, lower, dst=out)


class BlobExtractor:
    """Extract each configured object's features from BGR frames.

    Args:
        config: Colours and options.
        width_px: Frame width the extractor expects.
        height_px: Frame height.
    """

    def __init__(self, config: BlobsConfig, *, width_px: int, height_px: int) -> None:
        self.config = config
        self.width_px = width_px
        self.height_px = height_px
        self.colors = config.colors()
        self._kernels = {
            name: cv2.getStructuringElement(cv2.MORPH_RECT, (c.open_px, c.open_px))
            for name, c in self.colors.items()
            if c.open_px > 1
        }
        s = config.detect_scale
        self._small_size = (width_px // s, height_px // s)
        self._nan = {
            name: np.full(len(FEATURE_NAMES[c.kind]), np.nan) for name, c in self.colors.items()
        }

    def extract(self, frame_bgr: NDArray[np.uint8]) -> dict[str, NDArray[np.float64]]:
        """Return the features of every object by name (a NaN row when not visible).

        Args:
            frame_bgr: The camera frame, shape (height_px, width_px, 3), uint8.

        Raises:
            ValueError: If the frame's shape or dtype differs from the configured one.
        """
        if frame_bgr.shape != (self.height_px, self.width_px, 3) or frame_bgr.dtype != np.uint8:
            raise ValueError(
                f"BlobExtractor: expected a ({self.height_px}, {self.width_px}, 3) uint8 BGR "
                f"frame, got {frame_bgr.shape} {frame_bgr.dtype}; check camera.width_px/height_px"
            )
        s = self.config.detect_scale
        if s > 1:
            small = cv2.resize(frame_bgr, self._small_size, interpolation=cv2.INTER_NEAREST)
            small_hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        else:
            small_hsv = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2HSV)
        out: dict[str, NDArray[np.float64]] = {}
        for name, color in self.colors.items():
            roi = self._coarse_roi(small_hsv, color, s)
            out[name] = self._nan[name] if roi is None else self._fine(frame_bgr, name, color, roi)
        return out

    def _coarse_roi(
        self, small_hsv: NDArray[np.uint8], color: ColorConfig, s: int
    ) -> tuple[int, int, int, int] | None:
        """Return the full-size (x0, y0, x1, y1) around the largest coarse blob, or None."""
        mask = hsv_mask(small_hsv, color)
        count, _labels, stats, _c = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if count <= 1:
            return None
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        x, y, w, h = (int(v) for v in stats[best, :4])
        pad = 2 * s
        return (
            max(x * s - pad, 0),
            max(y * s - pad, 0),
            min((x + w) * s + pad, self.width_px),
            min((y + h) * s + pad, self.height_px),
        )

    def _fine(
        self,
        frame_bgr: NDArray[np.uint8],
        name: str,
        color: ColorConfig,
        roi: tuple[int, int, int, int],
    ) -> NDArray[np.float64]:
        x0, y0, x1, y1 = roi
        hsv = cv2.cvtColor(frame_bgr[y0:y1, x0:x1], cv2.COLOR_BGR2HSV)
        mask = hsv_mask(hsv, color)
        kernel = self._kernels.get(name)
        if kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
        if color.kind != "ball":
            return self._by_outline(mask, name, color, x0, y0)
        count, labels, stats, _centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if count <= 1:
            return self._nan[name]
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[best, cv2.CC_STAT_AREA] < color.min_area_px:
            return self._nan[name]
        bx, by, bw, bh = (int(v) for v in stats[best, :4])
        blob = (labels[by : by + bh, bx : bx + bw] == best).astype(np.uint8)
        return self._ball(blob, x0 + bx, y0 + by)

    def _by_outline(
        self, mask: NDArray[np.uint8], name: str, color: ColorConfig, x0: int, y0: int
    ) -> NDArray[np.float64]:
        """Goal, line and robot features from the largest outer contour (no label image)."""
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not contours:
            return self._nan[name]
        # Pixel count of a blob ~ its outline polygon's area + half its perimeter.
        areas = [cv2.contourArea(c) + 0.5 * len(c) for c in contours]
        best = int(np.argmax(areas))
        if areas[best] < color.min_area_px:
            return self._nan[name]
        contour = contours[best].reshape(-1, 2)
        if color.kind == "goal":
            return self._goal(contour, x0, y0)
        if color.kind == "line":
            return self._line(contour, x0, y0)
        bx, _by, bw, bh = cv2.boundingRect(contour)
        return np.array([x0 + bx + (bw - 1) / 2.0, float(bw), float(bh)])

    def _outline(self, blob: NDArray[np.uint8]) -> NDArray[np.float64]:
        contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        return np.concatenate(contours).reshape(-1, 2).astype(np.float64)

    def _ball(self, blob: NDArray[np.uint8], ox: int, oy: int) -> NDArray[np.float64]:
        h, w = blob.shape
        touches = ox == 0 or oy == 0 or ox + w >= self.width_px or oy + h >= self.height_px
        if touches:
            pts = self._outline(blob) + np.array([ox, oy])
            inner = pts[
                (pts[:, 0] > 0)
                & (pts[:, 1] > 0)
                & (pts[:, 0] < self.width_px - 1)
                & (pts[:, 1] < self.height_px - 1)
            ]
            if len(inner) >= 5:
                (cx, cy), _axes, _angle = cv2.fitEllipse(inner.astype(np.float32))
                inside = -0.5 <= cx <= self.width_px - 0.5 and -0.5 <= cy <= self.height_px - 0.5
                return np.array([cx, cy]) if inside else self._nan["ball"]
        m = cv2.moments(blob, binaryImage=True)
        return np.array([ox + m["m10"] / m["m00"], oy + m["m01"] / m["m00"]])

    def _goal(self, contour: NDArray[np.int32], ox: int, oy: int) -> NDArray[np.float64]:
        pts = _refined_polygon(contour)
        s, d = pts[:, 0] + pts[:, 1], pts[:, 0] - pts[:, 1]
        ul, br = pts[np.argmin(s)], pts[np.argmax(s)]
        bl, ur = pts[np.argmin(d)], pts[np.argmax(d)]
        return np.concatenate((ul, bl, ur, br)) + np.tile((ox, oy), 4)

    def _line(self, contour: NDArray[np.int32], ox: int, oy: int) -> NDArray[np.float64]:
        pts = contour.astype(np.float64)
        m = cv2.moments(contour)
        if m["m00"] <= 0:  # a 1-px thin outline has no area: use its points' moments
            centre = pts.mean(axis=0)
            cov = np.cov((pts - centre).T)
            mu20, mu02, mu11 = cov[0, 0], cov[1, 1], cov[0, 1]
        else:
            centre = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
            mu20, mu02, mu11 = m["mu20"], m["mu02"], m["mu11"]
        angle = 0.5 * np.arctan2(2.0 * mu11, mu20 - mu02)
        axis = np.array([np.cos(angle), np.sin(angle)])
        t = (pts - centre) @ axis
        a = centre + axis * t.min()
        b = centre + axis * t.max()
        if a[0] > b[0]:
            a, b = b, a
        return np.array([ox + a[0], oy + a[1], ox + b[0], oy + b[1]])


def _refined_polygon(contour: NDArray[np.int32]) -> NDArray[np.float64]:
    """Return a blob's outline (its boundary pixels, (N, 2)) as sub-pixel vertices (K, 2).

    The outline is simplified (Douglas-Peucker, 1 px); a line is fitted to the boundary
    pixels of each side, moved out by half a pixel (boundary pixel centres lie inside the
    region's edge), and adjacent sides are intersected. An acute tip that the raster cuts
    off is thereby restored. A vertex whose sides are near parallel or whose intersection
    lands far from the raster vertex keeps the raster vertex, moved out by half a pixel.
    """
    pts = contour.astype(np.float64)
    centre = pts.mean(axis=0)
    approx = cv2.approxPolyDP(contour.reshape(-1, 1, 2), 1.0, True).reshape(-1, 2)
    keys = contour[:, 0].astype(np.int64) * 65536 + contour[:, 1]
    order = np.argsort(keys, kind="stable")
    found = np.searchsorted(keys[order], approx[:, 0].astype(np.int64) * 65536 + approx[:, 1])
    corners = sorted(set(order[found].tolist()))
    raster = pts[corners] + np.sign(pts[corners] - centre) * 0.5
    if len(corners) < 3:
        return raster
    lines = []
    n = len(pts)
    for k, i0 in enumerate(corners):
        i1 = corners[(k + 1) % len(corners)]
        side = pts[i0 : i1 + 1] if i1 > i0 else np.concatenate((pts[i0:], pts[: i1 + 1]))
        if len(side) > 4:
            side = side[1:-1]
        if len(side) < 2 or n < 8:
            return raster
        vx, vy, x0, y0 = cv2.fitLine(side.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        normal = np.array([-vy, vx], dtype=np.float64)
        if normal @ (np.array([x0, y0]) - centre) < 0:
            normal = -normal
        lines.append((np.array([x0, y0], dtype=np.float64) + 0.5 * normal, np.array([vx, vy])))
    out = raster.copy()
    for k in range(len(corners)):
        (p0, d0), (p1, d1) = lines[k - 1], lines[k]
        cross = d0[0] * d1[1] - d0[1] * d1[0]
        if abs(cross) < 0.05:
            continue
        t = ((p1[0] - p0[0]) * d1[1] - (p1[1] - p0[1]) * d1[0]) / cross
        vertex = p0 + t * d0
        if np.abs(vertex - raster[k]).max() < 8.0:
            out[k] = vertex
    return out
