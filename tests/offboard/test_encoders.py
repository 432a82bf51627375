"""Encoders start every episode clean: nothing seen in the last one leaks into z."""

from __future__ import annotations

import numpy as np
import pytest

from cvarl.offboard.encoders import NEVER_SEEN, VISIBLE, CvaEncoder, RawEncoder
from cvarl.offboard.experiments.table2_setup import identify_task


@pytest.fixture(scope="module")
def shoot_models():
    return identify_task("shoot", n_samples=1500, seed=0)


def _encoders(models):
    objects = models.objects
    return [
        CvaEncoder([models.aic[o] for o in objects], width_px=640, leading=[4, 2]),
        RawEncoder(objects, models.mean, models.std, width_px=640, window=1),
    ]


def test_reset_forgets_the_last_episodes_states(shoot_models):
    mean, std = shoot_models.mean, shoot_models.std
    seen = {name: mean[name] + 3.0 * std[name] for name in shoot_models.objects}
    unseen = {name: np.full_like(y, np.nan) for name, y in seen.items()}
    for encoder in _encoders(shoot_models):
        for _ in range(4):  # long enough for every lag to warm up
            obs = encoder.observe(seen, {})
            encoder.push(0, seen)
        assert obs.visibility == (VISIBLE, VISIBLE)
        assert np.abs(obs.z).max() > 0.5
        encoder.reset()
        obs = encoder.observe(unseen, {})
        assert obs.visibility == (NEVER_SEEN, NEVER_SEEN)
        np.testing.assert_array_equal(obs.z, 0.0)
