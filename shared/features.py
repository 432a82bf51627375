"""The image features of each observed object: the contract between camera and learner.

The paper's features (Uchibe et al. 1998, §4 and Figure 4), in pixels of the onboard camera
image (x to the right, y down, origin at the top-left corner):

| kind    | q | features |
|---------|---|----------|
| `ball`  | 2 | centre of the ball image (x_c, y_c) |
| `goal`  | 8 | the goal's four image corners, upper-left, bottom-left, upper-right, bottom-right |
| `line`  | 4 | the two end points of a field line, left then right |
| `robot` | 3 | the other robot's coloured plate: centre x, width, height |

The paper names the plate's centre, width and height but counts 3 features. We keep the
centre's x (the bearing) and drop its y: for a plate at a fixed height on a flat floor the
centre's y and the plate's height both encode the distance, while the width and height
together also carry the other robot's heading (the plate's aspect ratio).

A not-visible object has every feature NaN; the simulator and the blob extractor both
produce exactly these vectors, so a model fitted in simulation runs on the robot.
"""

from __future__ import annotations

from types import MappingProxyType

__all__ = ["FEATURE_NAMES", "feature_count"]

FEATURE_NAMES: MappingProxyType[str, tuple[str, ...]] = MappingProxyType(
    {
        "ball": ("x_c", "y_c"),
        "goal": ("x_ul", "y_ul", "x_bl", "y_bl", "x_ur", "y_ur", "x_br", "y_br"),
        "line": ("x_l", "y_l", "x_r", "y_r"),
        "robot": ("x_c", "width", "height"),
    }
)


def feature_count(kind: str) -> int:
    """Return q, the number of image features of an object kind.

    Raises:
        KeyError: If ``kind`` is not one of ball, goal, line, robot.
    """
    try:
        return len(FEATURE_NAMES[kind])
    except KeyError:
        raise KeyError(f"object kind {kind!r}: expected one of {sorted(FEATURE_NAMES)}") from None
