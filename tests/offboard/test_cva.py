import numpy as np
import pytest

from cvarl.offboard.cva import fit_cva, identify
from cvarl.offboard.identification.canonical import canonical_analysis
from cvarl.offboard.identification.moments import Channels, lagged_moments
from cvarl.offboard.identification.windows import check_record, past_matrix, stack_rows, window_mask
from cvarl.offboard.systems import held_random_inputs, random_system, simulate
from cvarl.shared.errors import IdentificationError


def _case(seed: int, n_steps: int = 5000, noise_ratio: float = 0.01):
    """Seeded test system: order 1..8, q in {2, 4, 8}, m = 2, output noise."""
    rng = np.random.default_rng(seed)
    order, q = 1 + seed % 8, (2, 4, 8)[seed % 3]
    system = random_system(order, 2, q, rng)
    u = held_random_inputs(n_steps, 2, rng)
    return order, u, simulate(system, u, rng, noise_ratio=noise_ratio)


def test_in_sample_scoring_recovers_known_orders_in_at_least_90_percent_of_24_systems():
    hits = []
    for seed in range(24):
        order, u, y = _case(seed)
        hits.append(identify(u, y, l_max=6, scoring="in_sample").model.n == order)
    assert np.mean(hits) >= 0.9, f"order recovered in {np.mean(hits):.0%} of 24 systems"


def test_default_scoring_recovers_known_orders_in_at_least_96_percent_of_24_systems():
    hits = []
    for seed in range(24):
        order, u, y = _case(seed)
        hits.append(identify(u, y, l_max=6).model.n == order)
    assert np.mean(hits) >= 0.96, f"order recovered in {np.mean(hits):.0%} of 24 systems"


def test_out_of_fold_scoring_changes_the_scores_but_not_the_all_data_fit():
    _, u, y = _case(4)
    in_sample = fit_cva(u, y, l=3, n=3)
    out_of_fold = fit_cva(u, y, l=3, n=3, scoring="out_of_fold")
    np.testing.assert_array_equal(out_of_fold.U_n, in_sample.U_n)
    np.testing.assert_array_equal(out_of_fold.C, in_sample.C)
    assert out_of_fold.aic.keys() == in_sample.aic.keys()
    # Held-out residuals are larger than in-sample ones at the largest order.
    n_max = max(in_sample.aic)
    assert out_of_fold.aic[n_max] > in_sample.aic[n_max]


@pytest.mark.parametrize("call", [fit_cva, identify])
def test_unknown_scoring_is_rejected_naming_the_choices(call):
    _, u, y = _case(0, n_steps=500)
    with pytest.raises(IdentificationError, match=r"scoring: expected one of .*'out_of_fold'"):
        call(u, y, scoring="cross")


def test_ar1_leading_canonical_correlation_is_abs_a():
    rng = np.random.default_rng(3)
    a, n_steps = -0.7, 40_000
    e = rng.standard_normal(n_steps)
    y = np.zeros(n_steps)
    for t in range(1, n_steps):
        y[t] = a * y[t - 1] + e[t]
    u = rng.integers(-1, 2, size=(n_steps, 2)).astype(float)
    model = fit_cva(u, y, l=1, k=1, n=1)
    assert model.canonical_correlations[0] == pytest.approx(abs(a), abs=0.01)
    assert model.A[0, 0] == pytest.approx(a, abs=0.02)


def test_scaling_u_and_y_leaves_order_and_correlations_unchanged():
    order, u, y = _case(5)
    reference = fit_cva(u, y, l=3)
    rng = np.random.default_rng(0)
    su = rng.uniform(0.01, 100.0, size=u.shape[1])
    sy = rng.uniform(0.001, 1000.0, size=y.shape[1])
    scaled = fit_cva(u * su, y * sy, l=3)
    assert scaled.n == reference.n == order
    np.testing.assert_allclose(
        scaled.canonical_correlations, reference.canonical_correlations, atol=1e-8
    )
    np.testing.assert_allclose(scaled.state(u * su, y * sy), reference.state(u, y), atol=1e-6)


@pytest.mark.parametrize("variant", ["larimore", "plain"])
def test_correlations_match_qr_cca_and_states_are_white(variant):
    _, u, y = _case(11)
    l = k = 3
    model = fit_cva(u, y, l=l, k=k, variant=variant)
    record = check_record(u, y)
    rows = np.flatnonzero(window_mask(record, -l, k - 1))
    P = past_matrix(record, rows, l)
    F = stack_rows(record.y, rows, range(k))
    P, F = P - P.mean(0), F - F.mean(0)
    if variant == "larimore":
        Uf = stack_rows(record.u, rows, range(k))
        Qu, _ = np.linalg.qr(Uf - Uf.mean(0))
        P, F = P - Qu @ (Qu.T @ P), F - Qu @ (Qu.T @ F)
    Qp, _ = np.linalg.qr(P)
    Qf, _ = np.linalg.qr(F)
    independent = np.linalg.svd(Qp.T @ Qf, compute_uv=False)
    np.testing.assert_allclose(model.canonical_correlations, independent, atol=1e-8)
    mu = model.state(u, y)[rows]
    np.testing.assert_allclose(mu.T @ mu / len(rows), np.eye(model.n), atol=1e-8)
    assert canonical_analysis(P, F).correlations[0] <= 1.0


def test_episode_split_equals_nan_gap_and_excludes_boundary_windows():
    _, u, y = _case(2, n_steps=3000)
    cut, gap, l, k = 1700, 4, 2, 2
    episode = (np.arange(3000) >= cut).astype(int)
    by_episode = fit_cva(u, y, l=l, k=k, episode=episode)
    u_gap = np.concatenate([u[:cut], np.zeros((gap, 2)), u[cut:]])
    y_gap = np.concatenate([y[:cut], np.full((gap, y.shape[1]), np.nan), y[cut:]])
    by_gap = fit_cva(u_gap, y_gap, l=l, k=k)
    assert by_gap.n == by_episode.n
    np.testing.assert_allclose(by_gap.U_n, by_episode.U_n, atol=1e-10)
    np.testing.assert_allclose(by_gap.C, by_episode.C, atol=1e-10)
    assert by_gap.n_samples == by_episode.n_samples
    whole = fit_cva(u, y, l=l, k=k)
    # One long episode has exactly the l regression rows across the cut more.
    assert whole.n_samples - by_episode.n_samples == l
    mu = by_gap.state(u_gap, y_gap)
    assert np.isfinite(mu[cut]).all()  # its history, rows cut-l .. cut-1, is complete
    assert np.isnan(mu[cut + 1 : cut + gap + l]).all()
    assert np.isfinite(mu[cut + gap + l :]).all()


def test_one_step_prediction_beats_zero_order_hold_on_held_out_tail():
    for seed in range(0, 48, 3):
        _, u, y = _case(seed, n_steps=6000, noise_ratio=0.05)
        model = identify(u[:5000], y[:5000], l_max=5).model
        y_hat = model.predict(u[5000:], y[5000:])
        tail = slice(model.l, None)
        mse_model = np.mean((y_hat[tail] - y[5000:][tail]) ** 2)
        mse_hold = np.mean((y[5000:][tail.start - 1 : -1] - y[5000:][tail]) ** 2)
        assert mse_model < mse_hold, f"seed {seed}: {mse_model:.4g} >= hold {mse_hold:.4g}"


def test_identify_reports_every_pair_tried_and_paper_rule_stops_on_negative_logdet():
    order, u, y = _case(1, noise_ratio=0.01)
    result = identify(u, y, l_max=4)
    lags = sorted({row.l for row in result.table})
    assert lags[0] == 1 and result.model.l in lags
    for l in lags:
        ns = [row.n for row in result.table if row.l == l]
        assert ns == list(range(1, min(l * (2 + y.shape[1]), l * y.shape[1]) + 1))
    assert f"{result.model.l:>3} {result.model.n:>3}" in result.format_table(order)
    paper = identify(u * 1.0, y / 1000.0, l_max=4, lag_rule="paper")  # millimetres -> metres
    assert paper.model.l == 1 and paper.table[0].logdet_R < 0
    assert identify(u, y / 1000.0, l_max=4).model.l == result.model.l


@pytest.mark.parametrize("criterion", ["aicc", "bic"])
def test_other_criteria_choose_no_larger_order(criterion):
    _, u, y = _case(7)
    aic = fit_cva(u, y, l=3)
    other = fit_cva(u, y, l=3, criterion=criterion)
    assert other.criterion == criterion and other.n <= aic.n


def test_state_is_nan_until_history_is_complete():
    _, u, y = _case(4, n_steps=2000)
    model = fit_cva(u, y, l=3)
    mu = model.state(u, y)
    assert np.isnan(mu[:3]).all() and np.isfinite(mu[3:]).all()
    assert model.predict(u, y).shape == y.shape


_U = np.random.default_rng(0).integers(-1, 2, size=(400, 2)).astype(float)
_Y = np.random.default_rng(1).standard_normal((400, 2))
_Y_PARTIAL = _Y.copy()
_Y_PARTIAL[5, 0] = np.nan
_U_NAN = _U.copy()
_U_NAN[7, 1] = np.nan


@pytest.mark.parametrize(
    ("u", "y", "kwargs", "message"),
    [
        (_U[:30], _Y[:30], {"l": 2}, r"too few usable windows for l=2, k=2: got 27, need at least"),
        (_U[:-1], _Y, {}, r"expected the same number of rows, got 399 and 400"),
        (_U[:, :, None], _Y, {}, r"expected 2-D arrays"),
        (
            _U_NAN,
            _Y,
            {},
            r"u: expected finite inputs, got NaN or inf in 1 row\(s\), first at row 7",
        ),
        (_U, _Y_PARTIAL, {}, r"y: row 5 is partly NaN"),
        (_U, np.where(_Y > 3, np.inf, _Y), {}, r"y: expected finite features"),
        (np.ones_like(_U), _Y, {}, r"column\(s\) \[0, 1, 2, 3\] have no variance"),
        (_U, _Y, {"episode": np.zeros(3, int)}, r"episode: expected shape \(400,\)"),
        (_U, _Y, {"criterion": "hqc"}, r"criterion: expected one of"),
        (_U, _Y, {"variant": "moesp"}, r"variant: expected one of"),
        (_U, _Y, {"l": 2, "n": 9}, r"n=9: expected 1 <= n <= min\(l\(m\+q\), kq\) = 4"),
    ],
)
def test_bad_input_names_the_problem(u, y, kwargs, message):
    with pytest.raises(IdentificationError, match=message):
        fit_cva(u, y, **kwargs)
    with pytest.raises(ValueError):
        fit_cva(u, y, **kwargs)


def test_lagged_moments_equal_the_moments_of_explicit_windows():
    rng = np.random.default_rng(4)
    u = rng.integers(-1, 2, size=(700, 2)).astype(float)
    y = 300.0 + rng.standard_normal((700, 3)).cumsum(axis=0)  # large means, as in pixels
    y[[50, 51, 300, 420]] = np.nan
    episode = (np.arange(700) >= 500).astype(int)
    record = check_record(u, y, episode)
    channels = Channels.of(record)
    for first, last in [(-3, 2), (-1, 0), (-4, 0), (0, 0)]:
        rows = np.flatnonzero(window_mask(record, first, last))
        moments = lagged_moments(channels, rows, first, last)
        x = np.concatenate([u, y], axis=1)
        h = stack_rows((x - channels.offset) / channels.scale, rows, range(first, last + 1))
        np.testing.assert_allclose(moments.mean, h.mean(axis=0), atol=1e-12)
        np.testing.assert_allclose(moments.cov, np.cov(h.T, bias=True), atol=1e-11)
        assert moments.n_rows == rows.size


def test_constant_non_integer_input_is_reported_as_constant():
    u = np.full((400, 2), 0.1)
    u[:, 1] = np.random.default_rng(0).integers(-1, 2, size=400)
    with pytest.raises(IdentificationError, match=r"column\(s\) \[0, 2\] have no variance"):
        fit_cva(u, np.random.default_rng(1).standard_normal((400, 2)))
