"""The BLAS thread limit of the hot paths changes nothing but the speed."""

import numpy as np
import pytest

from cvarl.offboard.cva import fit_cva, identify
from cvarl.offboard.identification.threads import blas_threads_for
from cvarl.offboard.systems import held_random_inputs, random_system, simulate
from cvarl.shared.errors import IdentificationError

_MATRICES = ("U_n", "p_mean", "A", "B", "C", "D", "c_mu", "c_y", "R", "canonical_correlations")


def _data(seed: int = 3, n_steps: int = 2000):
    rng = np.random.default_rng(seed)
    system = random_system(4, 2, 6, rng)
    u = held_random_inputs(n_steps, 2, rng, hold_steps=(1, 10))
    return u, simulate(system, u, rng, noise_ratio=0.2)


def _assert_same_model(a, b):
    assert (a.l, a.n, a.k) == (b.l, b.n, b.k)
    for name in _MATRICES:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-10)
    assert a.aic.keys() == b.aic.keys()
    np.testing.assert_allclose(list(a.aic.values()), list(b.aic.values()), rtol=1e-12)


@pytest.mark.parametrize("scoring", ["in_sample", "out_of_fold"])
def test_thread_limited_identify_gives_the_same_model_as_unlimited(scoring):
    u, y = _data()
    unlimited = identify(u, y, l_max=4, scoring=scoring, blas_threads=None)
    for setting in ("auto", 1, 2):
        limited = identify(u, y, l_max=4, scoring=scoring, blas_threads=setting)
        _assert_same_model(limited.model, unlimited.model)
        assert [(r.l, r.n) for r in limited.table] == [(r.l, r.n) for r in unlimited.table]
        np.testing.assert_allclose(
            [r.aic for r in limited.table], [r.aic for r in unlimited.table], rtol=1e-12
        )


def test_thread_limited_fit_cva_gives_the_same_model_as_unlimited():
    u, y = _data(seed=5)
    _assert_same_model(fit_cva(u, y, l=4, blas_threads=1), fit_cva(u, y, l=4, blas_threads=None))


def test_auto_runs_one_thread_at_the_sizes_measured_fastest_that_way():
    assert blas_threads_for("auto", 100_000, 160) == 1
    assert blas_threads_for("auto", 10_000_000, 160) is None
    assert blas_threads_for(None, 500, 20) is None
    assert blas_threads_for(3, 500, 20) == 3


@pytest.mark.parametrize("setting", [0, -1, "many", 1.5, True])
def test_a_bad_thread_setting_is_rejected_naming_the_choices(setting):
    u, y = _data(n_steps=500)
    with pytest.raises(IdentificationError, match=r"blas_threads: expected 'auto', None or an int"):
        fit_cva(u, y, l=2, blas_threads=setting)
