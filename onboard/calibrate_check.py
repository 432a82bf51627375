"""Checking colour suggestions before an operator pastes them, and calibrate's report.

A suggestion is printed as a ``[blobs.<object>]`` table only when it would work in the
agent: its mask covers at most a third of the frame (:data:`MAX_COVER`; more means the
sample was on the floor or a wall, not on the object), and the agent's own extractor
(:class:`~cvarl.onboard.blobs.BlobExtractor`, coarse pass, opening and minimum area
included) finds the object with it. Otherwise the report explains what went wrong and
what to do instead. It ends with a labelled summary: per object, the thresholds used,
the share of the frame its mask covers, and the features extracted, by name.

Example:
    report = calibrate(image, BlobsConfig(), {"ball": [(310, 230, 330, 250)]}, "masks")
    print(report.text)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from cvarl.onboard.blobs import BlobsConfig, ColorConfig, hsv_mask
from cvarl.onboard.calibrate import extract_once, suggest_color, to_toml, write_masks
from cvarl.shared.features import FEATURE_NAMES

__all__ = ["MAX_COVER", "Report", "calibrate", "coverage", "refusal"]

#: A suggested mask covering more of the frame than this is refused.
MAX_COVER = 1 / 3


@dataclass(frozen=True)
class Report:
    """What ``cvarl onboard calibrate`` prints.

    Attributes:
        text: The masks written, each suggestion's table or why it was refused, and the
            summary.
        refused: Names of the objects whose suggestion was refused.
    """

    text: str
    refused: tuple[str, ...]


def coverage(hsv: NDArray[np.uint8], color: ColorConfig) -> float:
    """Return the share (0..1) of the frame's pixels inside a colour's HSV box."""
    return float(np.count_nonzero(hsv_mask(hsv, color))) / (hsv.shape[0] * hsv.shape[1])


def refusal(
    name: str, color: ColorConfig, cover: float, features: NDArray[np.float64], mask: Path
) -> str | None:
    """Return why a suggested colour must not be used, and what to do; None when usable.

    Args:
        name: The object's name.
        color: The suggested colour.
        cover: Share of the frame inside its HSV box (:func:`coverage`).
        features: What the agent's extractor found with it (a NaN row: nothing).
        mask: The suggested mask's file, for the operator to look at.
    """
    box = f"HSV {list(color.hsv_min)}..{list(color.hsv_max)}"
    if cover > MAX_COVER:
        return (
            f"{name}: no suggestion: the thresholds from its sample ({box}) cover "
            f"{100 * cover:.0f}% of the frame, more than a third, so the sample is probably "
            f"not on the {name} but on what fills the image (floor, wall). Sample pixels "
            f"inside the {name} only (--sample {name}:X,Y at its centre, or a box within "
            f"it) and look at {mask}"
        )
    if np.isnan(features).any():
        return (
            f"{name}: no suggestion: with the thresholds from its sample ({box}) the agent "
            f"finds no {name} (no blob of at least min_area_px = {color.min_area_px} px "
            f"after an opening of open_px = {color.open_px}). Sample more of the {name} (a "
            f"box across it), or lower blobs.{name}.min_area_px or open_px in the robot's "
            f"config; look at {mask}"
        )
    return None


def calibrate(
    image_bgr: NDArray[np.uint8],
    blobs: BlobsConfig,
    samples: Mapping[str, list[tuple[int, int, int, int]]],
    out_dir: str | Path,
) -> Report:
    """Write the masks, suggest and check thresholds for the sampled objects, summarise.

    Writes ``<out>/<name>_mask.png`` per object under the configured thresholds and
    ``<out>/<name>_suggested_mask.png`` per sampled object.

    Args:
        image_bgr: The photo, BGR uint8 of shape (H, W, 3).
        blobs: The robot's blob config (the configured thresholds).
        samples: Object name -> inclusive pixel boxes on it.
        out_dir: Folder for the mask PNGs.
    """
    colors = blobs.colors()
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    lines = [
        f"{n}: mask written to {p}" for n, p in write_masks(image_bgr, colors, out_dir).items()
    ]
    used = {name: (color, "config") for name, color in colors.items()}
    refused = []
    for name, boxes in samples.items():
        color = suggest_color(image_bgr, colors[name], boxes)
        mask = write_masks(image_bgr, {f"{name}_suggested": color}, out_dir)[f"{name}_suggested"]
        found = extract_once(image_bgr, dataclasses.replace(blobs, **{name: color}))[name]
        why = refusal(name, color, coverage(hsv, color), found, mask)
        if why is None:
            lines.append(to_toml(name, color))
            used[name] = (color, "suggested")
        else:
            lines.append(why + "\n")
            refused.append(name)
            used[name] = (colors[name], "config (suggestion refused)")
    accepted = {n: c for n, (c, source) in used.items() if source == "suggested"}
    features = extract_once(image_bgr, dataclasses.replace(blobs, **accepted))
    lines.append(_summary(hsv, used, features))
    return Report(text="\n".join(lines), refused=tuple(refused))


def _summary(
    hsv: NDArray[np.uint8],
    used: Mapping[str, tuple[ColorConfig, str]],
    features: Mapping[str, NDArray[np.float64]],
) -> str:
    rows = [("object", "thresholds", "mask covers", "features (px)")]
    for name, (color, source) in used.items():
        y = features[name]
        found = (
            "not visible"
            if np.isnan(y).any()
            else "  ".join(
                f"{k}={v:.1f}" for k, v in zip(FEATURE_NAMES[color.kind], y, strict=True)
            )
        )
        rows.append((name, source, f"{100 * coverage(hsv, color):.1f}% of frame", found))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(r[:3], widths, strict=True)) + "  " + r[3]
        for r in rows
    )
