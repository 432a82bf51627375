"""Each object's canonical state and visibility code per frame: what CVA learners act on.

Training (:class:`~cvarl.offboard.learning.encoders.CvaEncoder`) and a robot running a
function-approximation bundle (:class:`~cvarl.shared.policy.TilePolicy`) compute them with
this one class, so a policy acts on the robot as it did in training.

Per object and frame: its **visibility code** (:data:`VISIBLE`, :data:`WARMING_UP`, or,
when it is not in the image, where it was last seen this episode: the left, centre or right
third of the image, or :data:`NEVER_SEEN`: where it left the image is what a searching
robot needs to know), and while visible and warmed up its leading canonical states, which
go into the vector z (a lost object keeps its last values there). The states are the
paper's mu(t) (:meth:`~cvarl.shared.policy.ObjectState.mu`, frames up to t-1), or with
``current_frame`` :meth:`~cvarl.shared.policy.ObjectState.mu_next` (the current frame
in). The **key** is the discrete state a held action lasts for: the robot's
:class:`~cvarl.shared.policy.StatePipeline` state index when every state is kept and
``current_frame`` is off (a tabular bundle's Q-table row), else the 3-bin quantization of z
(edges -1, 1) followed by each object's code.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.bundle import Estimator
from cvarl.shared.policy import StatePipeline
from cvarl.shared.visibility import (
    LOST_CENTRE,
    LOST_LEFT,
    LOST_RIGHT,
    NEVER_SEEN,
    VISIBILITY_CODES,
    VISIBLE,
    WARMING_UP,
)

__all__ = [
    "LOST_CENTRE",
    "LOST_LEFT",
    "LOST_RIGHT",
    "NEVER_SEEN",
    "VISIBILITY_CODES",
    "VISIBLE",
    "WARMING_UP",
    "CanonicalState",
    "LostSide",
    "three_bin_key",
]

Features = Mapping[str, NDArray[np.float64]]


def three_bin_key(z: NDArray[np.float64], codes: Sequence[int], edge: float = 1.0) -> int:
    """Return the mixed-radix index of z's 3 bins (< -edge, [-edge, edge), >= edge), then codes."""
    index = 0
    for value in z:
        index = 3 * index + (0 if value < -edge else 1 if value < edge else 2)
    for code in codes:
        index = index * 8 + code
    return index


class LostSide:
    """Remembers, per object, where in the image it was last seen this episode, and when.

    Args:
        objects: Object names, in order.
        width_px: Image width; the first feature of every kind is an x coordinate in px.
    """

    def __init__(self, objects: Sequence[str], width_px: int) -> None:
        self._third_px = width_px / 3.0
        self._last = dict.fromkeys(objects, NEVER_SEEN)
        self._unseen = dict.fromkeys(objects, 0)

    def reset(self) -> None:
        """Forget where and when the objects were seen."""
        for name in self._last:
            self._last[name] = NEVER_SEEN
            self._unseen[name] = 0

    def code(self, name: str, y: NDArray[np.float64]) -> int:
        """Return ``VISIBLE`` for a visible ``y`` (remembering its side), else the lost code.

        Call it once per frame and object: it also counts the frames the object is unseen.
        """
        x = y[0]
        if x != x:  # NaN: not visible
            self._unseen[name] += 1
            return self._last[name]
        self._unseen[name] = 0
        third = int(x // self._third_px)
        self._last[name] = LOST_LEFT if third <= 0 else LOST_RIGHT if third >= 2 else LOST_CENTRE
        return VISIBLE

    def frames_unseen(self) -> tuple[int, ...]:
        """Return, per object, the frames since it was last seen (0 while it is seen).

        An object never seen this episode counts from the episode's first frame.
        """
        return tuple(self._unseen.values())


class CanonicalState:
    """Per frame, each object's leading canonical states and visibility code, and the key.

    Args:
        estimators: One per object, in state-layout order.
        width_px: Image width (for the lost-side codes).
        leading: Per object, how many leading canonical states go into z; ``None`` keeps
            all n, and the key is then the state pipeline's index.
        current_frame: z holds mu_next (the current frame in) instead of mu(t); needs
            ``leading``.

    Raises:
        ValueError: If ``current_frame`` is set without ``leading``.
    """

    def __init__(
        self,
        estimators: Sequence[Estimator],
        *,
        width_px: int,
        leading: Sequence[int] | None = None,
        current_frame: bool = False,
    ) -> None:
        if current_frame and leading is None:
            raise ValueError(
                "CanonicalState: current_frame needs leading; without it the key is the "
                "state pipeline's index, which is built from the paper's mu(t)"
            )
        self.current_frame = current_frame
        self.pipeline = StatePipeline(estimators)
        self.names = tuple(est.object for est in estimators)
        #: Whether the key is the pipeline's state index (a tabular bundle's Q-table row).
        self.keys_are_states = leading is None
        counts = leading if leading is not None else [est.n for est in estimators]
        self.dims = tuple(min(c, est.n) for c, est in zip(counts, estimators, strict=True))
        self.z = np.zeros(sum(self.dims))
        self.lost = LostSide(self.names, width_px)

    def reset(self) -> None:
        """Forget every object's history and where it was seen; z back to zeros."""
        self.pipeline.reset()
        self.lost.reset()
        self.z[:] = 0.0

    def observe(self, ys: Features) -> tuple[int, tuple[int, ...]]:
        """Update z from this frame and return (key, visibility codes in object order)."""
        values = None if self.current_frame else self.pipeline.values(ys)
        codes = []
        start = 0
        for i, (name, obj, dim) in enumerate(
            zip(self.names, self.pipeline.objects, self.dims, strict=True)
        ):
            code = self.lost.code(name, ys[name])
            if code == VISIBLE:
                if values is None:
                    mu = obj.mu_next(ys[name])
                else:  # computed by values()
                    mu = None if values[i] == obj.warming_up else obj.last_mu
                if mu is None:
                    code = WARMING_UP
                else:
                    self.z[start : start + dim] = mu[:dim]
            codes.append(code)
            start += dim
        if self.keys_are_states and values is not None:
            return self.pipeline.encode_state(values), tuple(codes)
        return three_bin_key(self.z, codes), tuple(codes)

    def push(self, u: NDArray[np.float64] | Sequence[float], ys: Features) -> None:
        """Append (u(t), y(t)) to every object's history."""
        self.pipeline.push(u, ys)
