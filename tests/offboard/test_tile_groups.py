import numpy as np
import pytest

from cvarl.offboard.learning.encoders import Observation, TileFeatures
from cvarl.shared.canonical_state import LOST_LEFT, VISIBLE


def observation(z, visibility=(VISIBLE, VISIBLE)):
    return Observation(0, np.asarray(z, dtype=np.float64), visibility)


def test_each_group_tiles_only_its_objects():
    tiles = TileFeatures((2, 1), n_tilings=4, width=0.5, groups=[(0, 1), (0,), (1,)])
    assert tiles.n_active == 12
    base = tiles.active(observation([0.1, 0.2, 0.3]))
    assert len(set(base.tolist())) == 12
    moved = tiles.active(observation([0.1, 0.2, 3.0]))  # only object 1 moves
    assert np.array_equal(moved[4:8], base[4:8])  # object 0's own tilings are unchanged
    assert not np.array_equal(moved[:4], base[:4])  # the joint tilings see the move
    assert not np.array_equal(moved[8:], base[8:])
    lost = tiles.active(observation([0.1, 0.2, 0.3], (VISIBLE, LOST_LEFT)))
    assert np.array_equal(lost[4:8], base[4:8])
    assert not np.array_equal(lost[8:], base[8:])


def test_default_is_one_joint_group_and_bad_groups_are_rejected():
    assert TileFeatures((2, 1), n_tilings=8).n_active == 8
    with pytest.raises(ValueError, match="groups"):
        TileFeatures((2, 1), groups=[(0, 2)])
    with pytest.raises(ValueError, match="groups"):
        TileFeatures((2, 1), groups=[()])


def test_each_width_has_its_own_tilings_of_its_own_cell_size():
    tiles = TileFeatures((1,), n_tilings=4, width=(4.0, 0.25), seed=3)
    assert tiles.n_active == 8
    base = tiles.active(observation([0.0], (VISIBLE,)))
    near = tiles.active(observation([0.3], (VISIBLE,)))  # beyond one narrow cell
    far = tiles.active(observation([9.0], (VISIBLE,)))  # beyond one wide cell
    wide, narrow = slice(0, 4), slice(4, 8)
    # A step of 0.3 is 1.2 narrow cells (every narrow tile changes) but 0.075 of a wide
    # cell: a wide tile changes only where its offset puts a boundary in between.
    assert (base[wide] == near[wide]).sum() >= 3
    assert not np.any(base[narrow] == near[narrow])
    assert not np.any(base[wide] == far[wide])
    with pytest.raises(ValueError, match="width"):
        TileFeatures((1,), width=(1.0, 0.0))
