"""Adaptive state segmentation: the leaves of a forest fitted to a teacher's actions.

The paper quantizes every canonical state into 3 bins and names adaptive segmentation
(Asada's state segmentation, the Parti-game algorithm) as its future work. Here the
continuous state z of a representation (CVA's canonical states mu(t), or a baseline's
normalised observation) is segmented by a forest of extremely randomized trees (Geurts,
Ernst & Wehenkel 2006) fitted to the hand-coded controller's action at every step of
episodes it drives: the trees split z where the controller's choice changes, finely where
it changes often and coarsely where it does not. Each tree's leaf is one discrete state;
the forest gives one active feature per tree, like the tilings of tile coding, and the
learner (:class:`~cvarl.offboard.learning.qlearning.SparseQ`) learns Q over them. The controller
only shapes the cells: what to do in each is learned.

The forest's input is z with the coordinates of objects that are not visible (or warming
up) zeroed, followed by each object's visibility code one-hot, so "lost to the left" and
"warming up" get their own branches. One object's z can also enter along fixed random
unit directions (``ForestInput(..., oblique=i, directions=k)``), so that the trees can
split it obliquely, not only along its axes: a split on one axis of z cuts a quantity
that one identification puts on that axis and another spreads over two.

While one object is not visible (``ForestInput(..., lost_memory=i)``), the input also holds
what the robot still knows of it: the frames since it was last seen (capped at
:data:`LOST_FRAMES_CAP`) and the robot's last action, one-hot. CVA's past vector holds
the robot's commands beside the object's features; while the features are missing, the
commands and the time are what is left of how the robot got where it is (a controller
going round a ball that has left the image goes on with the turn it began, for as long as
the turn takes).

Leaves are found by walking every tree at once over flat node arrays, one vectorised
step per level: about 70 us a step for 30 trees of up to 41 levels (13,768 leaves),
where scikit-learn's ``predict`` took about 3 ms a call in the probes (50 trees), too
slow for a step of the control loop.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from sklearn.ensemble import ExtraTreesClassifier

from cvarl.offboard.learning.encoders import NO_ACTION, Observation
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.canonical_state import VISIBILITY_CODES, VISIBLE

__all__ = [
    "LOST_FRAMES_CAP",
    "VISIBILITY_CODES",
    "ForestFeatures",
    "ForestInput",
    "TeacherLabels",
]

#: The lost-memory input counts unseen frames up to this (1 s at 30 Hz), then stays.
LOST_FRAMES_CAP = 30


class ForestInput:
    """The forest's input vector of an observation (see the module docstring).

    It has the feature-map interface so that the distillation episodes
    (:func:`~cvarl.offboard.experiments.distill.run_copy_episode`) can record it.

    Args:
        dims: Dimension of z per object.
        oblique: Index of the object whose z also enters along random directions.
        directions: How many directions (0: none).
        seed: Seeds the directions.
        lost_memory: Index of the object while whose absence (any code but ``VISIBLE``)
            the frames since it was seen and the last action enter; ``None``: never.

    Raises:
        ValueError: If ``directions`` < 0, or > 0 without a valid ``oblique`` index, or
            ``lost_memory`` is not an object index.
    """

    def __init__(
        self,
        dims: Sequence[int],
        *,
        oblique: int | None = None,
        directions: int = 0,
        seed: int = 0,
        lost_memory: int | None = None,
    ) -> None:
        self.dims = tuple(dims)
        self._starts = np.concatenate([[0], np.cumsum(self.dims)]).astype(int).tolist()
        self._n_plain = sum(self.dims) + VISIBILITY_CODES * len(self.dims)
        self._directions: NDArray[np.float64] | None = None
        if directions < 0:
            raise ValueError(f"directions: expected >= 0, got {directions}")
        if directions > 0:
            if oblique is None or not 0 <= oblique < len(self.dims):
                raise ValueError(
                    f"oblique: expected an object index in 0..{len(self.dims) - 1} with "
                    f"directions > 0, got {oblique!r}"
                )
            vectors = np.random.default_rng(seed).normal(size=(directions, self.dims[oblique]))
            self._directions = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
            self._oblique = slice(self._starts[oblique], self._starts[oblique + 1])
        if lost_memory is not None and not 0 <= lost_memory < len(self.dims):
            raise ValueError(
                f"lost_memory: expected an object index in 0..{len(self.dims) - 1} or None, "
                f"got {lost_memory!r}"
            )
        self._lost_memory = lost_memory
        self._n_projected = self._n_plain + directions
        memory = 1 + len(ACTION_TABLE) if lost_memory is not None else 0
        self.n_active = self._n_projected + memory
        self._out = np.zeros(self.n_active)
        # a view: the projection writes into it
        self._projected = self._out[self._n_plain : self._n_projected]

    def active(self, obs: Observation) -> NDArray[np.float64]:
        """Return z (zeroed where unseen), visibility, directions and the lost memory.

        The lost memory is the frames since the object named by ``lost_memory`` was seen
        (capped) and the last action one-hot while it is not visible, and zero while it
        is. The vector is reused from call to call: copy it to keep it.
        """
        out = self._out
        n_z = self._starts[-1]
        out[:n_z] = obs.z
        out[n_z:] = 0.0
        for i, code in enumerate(obs.visibility):
            if code != VISIBLE:
                out[self._starts[i] : self._starts[i + 1]] = 0.0
            out[n_z + VISIBILITY_CODES * i + code] = 1.0
        if self._directions is not None:
            np.dot(self._directions, out[self._oblique], out=self._projected)
        lost = self._lost_memory
        if lost is not None and obs.visibility[lost] != VISIBLE:
            memory = self._n_projected
            out[memory] = min(obs.frames_unseen[lost], LOST_FRAMES_CAP)
            if obs.last_action != NO_ACTION:
                out[memory + 1 + obs.last_action] = 1.0
        return out


class TeacherLabels:
    """Records (input vector, teacher action) pairs of teacher-driven episodes.

    It stands in for a copy in the distillation episodes, which follow the teacher and
    pass every step's input and label to :meth:`vote`.
    """

    def __init__(self) -> None:
        self.vectors: list[NDArray[np.float64]] = []
        self.labels: list[int] = []

    def vote(self, x: NDArray[np.float64], action: int) -> None:
        """Record one step's input vector and the teacher's action."""
        self.vectors.append(x.copy())
        self.labels.append(action)

    def act(self, x: NDArray[np.float64]) -> int:
        """Never called: the recording episodes follow the teacher."""
        raise RuntimeError("TeacherLabels records a teacher's actions; follow the teacher")


class ForestFeatures:
    """One active feature per tree: the leaf its input falls into.

    Args:
        forest: A fitted scikit-learn tree ensemble (its ``estimators_``).
        inputs: How observations become the forest's input vectors.
        n_labels: The teacher's labels it was fitted to.
    """

    def __init__(
        self, forest: ExtraTreesClassifier, inputs: ForestInput, n_labels: int = 0
    ) -> None:
        self.n_labels = n_labels
        trees = [estimator.tree_ for estimator in forest.estimators_]
        counts = [tree.node_count for tree in trees]
        first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
        self._left = _flat_children([t.children_left for t in trees], first)
        self._right = _flat_children([t.children_right for t in trees], first)
        self._feature = np.concatenate([np.maximum(t.feature, 0) for t in trees])
        self._threshold = np.concatenate([t.threshold for t in trees])
        is_leaf = np.concatenate([t.children_left < 0 for t in trees])
        self._is_leaf = is_leaf
        self._leaf_index = np.full(is_leaf.size, -1, dtype=np.intp)
        self._leaf_index[is_leaf] = np.arange(int(is_leaf.sum()))
        self._roots = first
        self.depth = max(tree.max_depth for tree in trees)
        self.size = int(is_leaf.sum())
        self.n_active = len(trees)
        self.inputs = inputs
        self._x = np.zeros(inputs.n_active, dtype=np.float32)

    @classmethod
    def fit(
        cls,
        inputs: ForestInput,
        labels: TeacherLabels,
        *,
        n_trees: int,
        min_samples_leaf: int,
        seed: int,
    ) -> ForestFeatures:
        """Fit the segmentation to recorded teacher actions.

        Args:
            inputs: The representation's forest input.
            labels: Input vectors and the teacher's action at each.
            n_trees: Trees (active features per state).
            min_samples_leaf: Fewest recorded steps per leaf (the finest cell).
            seed: Seeds the random splits.

        Raises:
            ValueError: If nothing was recorded or the settings are out of range.
        """
        if not labels.labels:
            raise ValueError("labels: no teacher steps recorded; run teacher episodes first")
        if n_trees < 1 or min_samples_leaf < 1:
            raise ValueError(
                f"n_trees / min_samples_leaf: expected >= 1, got {n_trees}, {min_samples_leaf}"
            )
        forest = ExtraTreesClassifier(
            n_estimators=n_trees, min_samples_leaf=min_samples_leaf, random_state=seed, n_jobs=1
        )
        forest.fit(np.asarray(labels.vectors), np.asarray(labels.labels))
        return cls(forest, inputs, len(labels.labels))

    def active(self, obs: Observation) -> NDArray[np.intp]:
        """Return the index of the leaf each tree puts the observation in."""
        return self.leaves(self.inputs.active(obs))

    def leaves(self, vector: NDArray[np.float64]) -> NDArray[np.intp]:
        """Return the index of the leaf each tree puts a forest input vector in."""
        # As scikit-learn does: the input in float32, compared with float64 thresholds.
        x = self._x
        x[:] = vector
        node = self._roots
        # The deepest tree sets the bound, but one input's deepest path is about half as
        # deep (20 of 41 levels, measured): stop once every tree has reached its leaf.
        for _ in range(self.depth):
            go_left = x[self._feature[node]] <= self._threshold[node]
            node = np.where(go_left, self._left[node], self._right[node])
            if self._is_leaf[node].all():
                break
        return self._leaf_index[node]


def _flat_children(children: list[NDArray[np.intp]], first: NDArray[np.intp]) -> NDArray[np.intp]:
    """Concatenate each tree's child table, offset by its first node in the flat arrays.

    A leaf (child -1) gets itself as its child, so every walk can take the deepest tree's
    depth and the leaves stay put.
    """
    return np.concatenate(
        [
            np.where(child >= 0, child + start, np.arange(child.size) + start)
            for child, start in zip(children, first, strict=True)
        ]
    )
