"""Table 2's batched representations give each env what the single encoder gives it."""

from __future__ import annotations

import numpy as np
import pytest

from cvarl.offboard.experiments.table2_setup import build_representation, identify_task
from cvarl.offboard.learning.batch_encoders import batch_representation
from cvarl.offboard.learning.encoders import OracleEncoder, RawEncoder, TabularFeatures
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.shared.visibility import VISIBLE
from cvarl.sim.batch_check import explore

N_ENVS, N_STEPS, WIDTH_PX = 5, 300, 320
TILES = {"state_map": "tiles", "tile_width": 2.0, "n_tilings": 4}


@pytest.fixture(scope="module")
def models():
    return identify_task("shoot", n_samples=1500, seed=0)


@pytest.fixture(scope="module")
def stream():
    """Exploring streams of the batched Shoot task: actions, features, episodes."""
    u, y, episode = explore("batched", "shoot", N_ENVS, N_STEPS, seed=5)
    index = {row: k for k, row in enumerate(ACTION_TABLE)}
    return np.array([index[(int(v), int(phi))] for v, phi in u]), y, episode


@pytest.mark.parametrize("rep", ["cva", "current", "cva_paper", "current_3bin"])
def test_batched_rows_and_keys_equal_the_single_encoders_frame_by_frame(models, stream, rep):
    actions, y, episode = stream
    singles = [
        build_representation(rep, models, width_px=WIDTH_PX, seed=3, learner=dict(TILES))[:2]
        for _ in range(N_ENVS)
    ]
    batch = batch_representation(*singles[0], width_px=WIDTH_PX, n_envs=N_ENVS)
    codes_seen = set()
    for t in range(N_STEPS):
        r = np.arange(N_ENVS) * N_STEPS + t
        new = np.arange(N_ENVS) if t == 0 else np.flatnonzero(episode[r] != episode[r - 1])
        ys = {name: v[r] for name, v in y.items() if name in models.objects}
        batch.reset(new)
        for i in new:
            singles[i][0].reset()
        z, codes, keys = batch.observe(ys)
        rows = batch.rows(z, codes, keys)
        for i, (encoder, features) in enumerate(singles):
            frame = {name: v[i] for name, v in ys.items()}
            obs = encoder.observe(frame, {})
            assert keys[i] == obs.key, f"step {t}, env {i}"
            assert rows[i].tolist() == features.active(obs).tolist(), f"step {t}, env {i}"
            codes_seen.update(obs.visibility)
            encoder.push(int(actions[r[i]]), frame)
        batch.push(actions[r], ys)
    if rep != "cva_paper":  # the paper's key has no codes
        assert VISIBLE in codes_seen and len(codes_seen) >= 3


def test_representations_without_a_batched_form_are_refused_by_name(models):
    with pytest.raises(ConfigError, match="no batched form of OracleEncoder"):
        batch_representation(OracleEncoder("shoot"), TabularFeatures(), width_px=320, n_envs=2)
    window = RawEncoder(models.objects, models.mean, models.std, width_px=320, window=2)
    with pytest.raises(ConfigError, match="window of 2 frames"):
        batch_representation(window, TabularFeatures(), width_px=320, n_envs=2)
