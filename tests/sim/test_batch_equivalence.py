"""The batched world is checked against the pymunk world on what training depends on.

- The hand-coded controller's success per task, on the same starts, within 3 points
  (issue 28). The quick form plays 300 starts; the full (slow) form 1,000. Why 3 points
  holds at 300 too: both worlds play the very same starts, so the two rates differ only
  by starts whose outcome differs, counted directly; even for two independent samples of
  300 at a rate of 0.98 the standard error of the difference is
  sqrt(2 * 0.98 * 0.02 / 300) = 1.1 points, so 3 points is 2.6 standard errors.
- Feature trajectories of 100 starts over their first 30 steps under the same actions,
  within 1e-6 px and with the same visibility. Why 1e-6 px: the kernels replay chipmunk's
  contact arithmetic and the camera's projection in the same order, so what is left is
  rounding (the largest difference seen is about 1e-12 px); a difference in the model
  (a contact resolved otherwise, a bias velocity dropped) showed up at 0.01-0.3 px.
- CVA's (l, n) per object from exploring data collected in each world, within 1.
"""

import numpy as np
import pytest

from cvarl.offboard.cva import identify
from cvarl.sim.batch_check import SUCCESS, explore, feature_trajectories, play_controller

TASKS = ("shoot", "pass")
#: Seed ranges of these checks (starts seed .. seed + n - 1).
CONTROLLER_SEED, TRAJECTORY_SEED, EXPLORE_SEED = 10_000, 20_000, 30_000
TRAJECTORY_TOL_PX = 1e-6
KINDS = ("pymunk", "batched")


def controller_figures(task, n_starts):
    ends = {kind: play_controller(kind, task, n_starts, seed=CONTROLLER_SEED) for kind in KINDS}
    success = {kind: float(np.mean([e == SUCCESS[task] for e in v])) for kind, v in ends.items()}
    differ = float(np.mean([a != b for a, b in zip(*ends.values(), strict=True)]))
    return success, differ


@pytest.mark.parametrize("task", TASKS)
def test_the_hand_coded_controller_succeeds_alike_in_both_worlds(task):
    success, differ = controller_figures(task, 300)
    assert abs(success["pymunk"] - success["batched"]) <= 0.03, success
    # The same starts end the same way in nearly every episode.
    assert differ <= 0.05, differ
    assert success["pymunk"] > 0.9  # the controller works at all in this set-up


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_the_hand_coded_controller_succeeds_alike_on_1000_starts(task):
    success, differ = controller_figures(task, 1000)
    assert abs(success["pymunk"] - success["batched"]) <= 0.03, (success, differ)


@pytest.mark.parametrize("task", TASKS)
def test_feature_trajectories_agree_under_the_same_actions(task):
    ref, got = (feature_trajectories(k, task, 100, 30, seed=TRAJECTORY_SEED) for k in KINDS)
    np.testing.assert_array_equal(np.isnan(ref), np.isnan(got))
    assert np.isfinite(ref).any(axis=(1, 2)).all()
    np.testing.assert_allclose(got, ref, atol=TRAJECTORY_TOL_PX, rtol=0)


def identified_orders(task, n_envs, n_steps, l_max):
    orders = {}
    for kind in KINDS:
        u, y, episode = explore(kind, task, n_envs, n_steps, seed=EXPLORE_SEED)
        for name, yy in y.items():
            model = identify(u, yy, l_max=l_max, episode=episode).model
            orders.setdefault(name, {})[kind] = (model.l, model.n)
    return orders


def assert_within_one(orders):
    for name, pair in orders.items():
        (l_ref, n_ref), (l_got, n_got) = pair["pymunk"], pair["batched"]
        assert abs(l_ref - l_got) <= 1 and abs(n_ref - n_got) <= 1, (name, pair)


@pytest.mark.parametrize("task", TASKS)
def test_cva_finds_the_same_orders_in_data_from_either_world(task):
    assert_within_one(identified_orders(task, 20, 500, l_max=4))


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_cva_finds_the_same_orders_at_full_scale(task):
    assert_within_one(identified_orders(task, 40, 1000, l_max=8))
