"""Visibility codes of an object in a frame (see :mod:`cvarl.shared.canonical_state`).

An object that is not in the image is "lost" to the side of the image where it was last
seen this episode (the left, centre or right third), or was never seen.
"""

__all__ = [
    "LOST_CENTRE",
    "LOST_LEFT",
    "LOST_RIGHT",
    "NEVER_SEEN",
    "VISIBILITY_CODES",
    "VISIBLE",
    "WARMING_UP",
]

VISIBLE, WARMING_UP, NEVER_SEEN, LOST_LEFT, LOST_CENTRE, LOST_RIGHT = range(6)
#: Number of visibility codes.
VISIBILITY_CODES = LOST_RIGHT + 1
