"""The forest segmentation: its input vector, its leaves and what they can tell apart."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.ensemble import ExtraTreesClassifier

from cvarl.offboard.experiments.distill import VoteCopy
from cvarl.offboard.learning.encoders import NO_ACTION, Observation
from cvarl.offboard.segmentation import (
    LOST_FRAMES_CAP,
    ForestFeatures,
    ForestInput,
    TeacherLabels,
)
from cvarl.shared.canonical_state import LOST_LEFT, NEVER_SEEN, VISIBLE, WARMING_UP


def _obs(z: list[float], visibility: tuple[int, ...]) -> Observation:
    return Observation(0, np.asarray(z, dtype=np.float64), visibility)


def test_input_zeroes_unseen_objects_and_one_hot_encodes_visibility() -> None:
    inputs = ForestInput((2, 1))
    vector = inputs.active(_obs([0.5, -1.5, 2.0], (VISIBLE, LOST_LEFT)))
    expected = np.zeros(2 + 1 + 12)
    expected[:2] = [0.5, -1.5]  # the second object's stale 2.0 is zeroed
    expected[3 + VISIBLE] = 1.0
    expected[3 + 6 + LOST_LEFT] = 1.0
    np.testing.assert_array_equal(vector, expected)
    again = inputs.active(_obs([1.0, 1.0, 1.0], (WARMING_UP, VISIBLE)))
    assert again[:3].tolist() == [0.0, 0.0, 1.0]
    assert np.flatnonzero(again[3:]).tolist() == [WARMING_UP, 6 + VISIBLE]


def _labelled(rng: np.random.Generator, n: int) -> tuple[ForestInput, TeacherLabels]:
    """A teacher that turns left below the line z1 = 0.5 z0 and right above it."""
    inputs = ForestInput((2,))
    labels = TeacherLabels()
    for z in rng.uniform(-2.0, 2.0, size=(n, 2)):
        labels.vote(inputs.active(_obs(z.tolist(), (VISIBLE,))), int(z[1] > 0.5 * z[0]))
    return inputs, labels


def test_leaves_are_the_ones_scikit_learn_finds() -> None:
    rng = np.random.default_rng(0)
    inputs, labels = _labelled(rng, 2000)
    forest = ExtraTreesClassifier(n_estimators=7, min_samples_leaf=3, random_state=1)
    forest.fit(np.asarray(labels.vectors), np.asarray(labels.labels))
    features = ForestFeatures(forest, inputs)
    assert features.n_active == 7
    assert features.size == sum(int((e.tree_.children_left < 0).sum()) for e in forest.estimators_)
    # Leaf k of tree t is feature (leaves of trees before t) + (rank of k among t's leaves).
    offsets = np.cumsum([0] + [int((e.tree_.children_left < 0).sum()) for e in forest.estimators_])
    for z in rng.uniform(-3.0, 3.0, size=(200, 2)):
        obs = _obs(z.tolist(), (VISIBLE,))
        nodes = forest.apply(inputs.active(obs)[None])[0]
        expected = [
            offsets[t] + int(np.flatnonzero(e.tree_.children_left < 0).searchsorted(node))
            for t, (e, node) in enumerate(zip(forest.estimators_, nodes, strict=True))
        ]
        assert features.active(obs).tolist() == expected


def test_a_vote_over_the_leaves_recovers_the_teachers_boundary() -> None:
    rng = np.random.default_rng(2)
    inputs, labels = _labelled(rng, 3000)
    features = ForestFeatures.fit(inputs, labels, n_trees=20, min_samples_leaf=2, seed=0)
    copy = VoteCopy(features.size, 2, np.random.default_rng(0))
    for x, label in zip(labels.vectors, labels.labels, strict=True):
        copy.vote(features.active(_obs(x[:2].tolist(), (VISIBLE,))), label)
    test = rng.uniform(-2.0, 2.0, size=(500, 2))
    agree = [
        copy.act(features.active(_obs(z.tolist(), (VISIBLE,)))) == int(z[1] > 0.5 * z[0])
        for z in test
    ]
    assert np.mean(agree) > 0.95


def test_fit_needs_recorded_steps() -> None:
    with pytest.raises(ValueError, match="no teacher steps recorded"):
        ForestFeatures.fit(
            ForestInput((2,)), TeacherLabels(), n_trees=3, min_samples_leaf=1, seed=0
        )
    with pytest.raises(RuntimeError, match="follow the teacher"):
        TeacherLabels().act(np.zeros(3))


def test_oblique_directions_project_one_objects_z_on_unit_vectors() -> None:
    inputs = ForestInput((2, 1), oblique=0, directions=3, seed=0)
    plain = 2 + 1 + 12
    assert inputs.n_active == plain + 3
    e0 = inputs.active(_obs([1.0, 0.0, 5.0], (VISIBLE, VISIBLE)))[plain:].copy()
    e1 = inputs.active(_obs([0.0, 1.0, 5.0], (VISIBLE, VISIBLE)))[plain:].copy()
    np.testing.assert_allclose(np.hypot(e0, e1), 1.0)  # each direction is a unit vector
    vector = inputs.active(_obs([0.5, -2.0, 5.0], (VISIBLE, VISIBLE)))
    np.testing.assert_allclose(vector[plain:], 0.5 * e0 - 2.0 * e1)
    np.testing.assert_array_equal(vector[:3], [0.5, -2.0, 5.0])  # the rest is unchanged
    unseen = inputs.active(_obs([0.5, -2.0, 5.0], (LOST_LEFT, VISIBLE)))
    np.testing.assert_array_equal(unseen[plain:], 0.0)  # a zeroed z projects to zero


def test_oblique_directions_need_an_object() -> None:
    with pytest.raises(ValueError, match="oblique: expected an object index"):
        ForestInput((2,), directions=4)
    with pytest.raises(ValueError, match="oblique: expected an object index"):
        ForestInput((2,), oblique=1, directions=4)
    with pytest.raises(ValueError, match="directions: expected >= 0"):
        ForestInput((2,), oblique=0, directions=-1)


def _lost_obs(visibility: tuple[int, ...], last_action: int, unseen: int) -> Observation:
    return Observation(0, np.array([0.5, -2.0, 5.0]), visibility, last_action, (unseen, 0))


def test_lost_memory_holds_the_time_unseen_and_the_last_action_while_lost() -> None:
    inputs = ForestInput((2, 1), oblique=0, directions=3, lost_memory=0)
    before = 2 + 1 + 12 + 3  # z, visibility codes, directions
    assert inputs.n_active == before + 1 + 7
    seen = inputs.active(_lost_obs((VISIBLE, LOST_LEFT), 4, 0))
    np.testing.assert_array_equal(seen[before:], 0.0)  # only the first object's loss counts
    lost = inputs.active(_lost_obs((LOST_LEFT, VISIBLE), 4, 12))
    assert lost[before] == 12.0
    assert np.flatnonzero(lost[before + 1 :]).tolist() == [4]
    np.testing.assert_array_equal(lost[15:before], 0.0)  # the directions of a zeroed z
    long_lost = inputs.active(_lost_obs((LOST_LEFT, VISIBLE), 4, 500))
    assert long_lost[before] == LOST_FRAMES_CAP
    warming = inputs.active(_lost_obs((WARMING_UP, VISIBLE), 6, 0))  # seen, history short
    assert warming[before] == 0.0
    assert np.flatnonzero(warming[before + 1 :]).tolist() == [6]
    first = inputs.active(_lost_obs((NEVER_SEEN, NEVER_SEEN), NO_ACTION, 1))  # no action yet
    assert first[before] == 1.0
    np.testing.assert_array_equal(first[before + 1 :], 0.0)
    assert ForestInput((2, 1)).active(_lost_obs((LOST_LEFT, VISIBLE), 4, 3)).size == 15


def test_lost_memory_must_name_an_object() -> None:
    with pytest.raises(ValueError, match=r"lost_memory: expected an object index in 0\.\.1"):
        ForestInput((2, 1), lost_memory=2)


def _diagonal_copy_agreement(directions: int, seed: int) -> float:
    """Agreement of a small forest's vote copy with a teacher whose boundary is z1 = z0."""
    rng = np.random.default_rng(seed)
    inputs = ForestInput((2,), oblique=0, directions=directions, seed=seed)
    labels = TeacherLabels()
    for z in rng.uniform(-2.0, 2.0, size=(150, 2)):
        labels.vote(inputs.active(_obs(z.tolist(), (VISIBLE,))), int(z[1] > z[0]))
    features = ForestFeatures.fit(inputs, labels, n_trees=5, min_samples_leaf=5, seed=seed)
    copy = VoteCopy(features.size, 2, np.random.default_rng(0))
    for x, label in zip(labels.vectors, labels.labels, strict=True):
        copy.vote(features.active(_obs(x[:2].tolist(), (VISIBLE,))), label)
    test = rng.uniform(-2.0, 2.0, size=(1000, 2))
    return float(
        np.mean(
            [
                copy.act(features.active(_obs(z.tolist(), (VISIBLE,)))) == int(z[1] > z[0])
                for z in test
            ]
        )
    )


def test_oblique_directions_cut_a_diagonal_boundary_better_than_axes() -> None:
    axes = np.mean([_diagonal_copy_agreement(0, seed) for seed in range(5)])
    oblique = np.mean([_diagonal_copy_agreement(16, seed) for seed in range(5)])
    assert oblique > axes + 0.02, (axes, oblique)
