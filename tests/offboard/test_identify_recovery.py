"""Order recovery of the default identify on seeded small-N systems (N = 600 rows).

16 systems of orders 1-6 with q = 3-6 outputs, two inputs in {-1, 0, 1} held 1-10 steps,
white output noise at 0.2 of each clean output's std (SNR 25). The default scoring
(held out, no AIC penalty) recovered 15 of 16 when this test was written (one order 4
taken for 6); the floor below leaves one system of slack. The broad figures are
bench/identify_recovery.py's (docs/results/identification_benchmark.md).
"""

import numpy as np

from cvarl.offboard.cva import identify
from cvarl.offboard.systems import held_random_inputs, random_system, simulate


def _case(seed: int):
    rng = np.random.default_rng([20, seed])
    order, q = 1 + seed % 6, 3 + seed % 4
    system = random_system(order, 2, q, rng)
    u = held_random_inputs(600, 2, rng, hold_steps=(1, 10))
    return order, u, simulate(system, u, rng, noise_ratio=0.2)


def test_default_identify_recovers_at_least_14_of_16_small_n_systems():
    chosen = []
    for seed in range(16):
        order, u, y = _case(seed)
        chosen.append((order, identify(u, y, l_max=8).model.n))
    hits = sum(true == n for true, n in chosen)
    assert hits >= 14, f"recovered {hits}/16 (true, chosen): {chosen}"
