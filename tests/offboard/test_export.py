import numpy as np

from cvarl.offboard.cva import fit_cva
from cvarl.offboard.identification.export import estimator_from_model
from cvarl.offboard.systems import held_random_inputs, random_system, simulate
from cvarl.shared.bundle import decode_bundle, encode_bundle, make_bundle
from cvarl.shared.policy import ObjectState


def _ball_model():
    rng = np.random.default_rng(8)
    u = held_random_inputs(3000, 2, rng)
    y = 100.0 * simulate(random_system(3, 2, 2, rng), u, rng, noise_ratio=0.02) + 320.0
    y[1000:1005] = np.nan  # the ball left the image for five frames
    return fit_cva(u, y, l=2), u, y


def test_pipeline_gives_the_batch_states_step_by_step():
    model, u, y = _ball_model()
    batch = model.state(u, y)
    obj = ObjectState(estimator_from_model(model, object_name="ball"))
    checked = 0
    for t in range(len(u)):
        if np.isfinite(batch[t]).all():
            np.testing.assert_allclose(obj.mu(), batch[t], rtol=1e-9, atol=1e-9)
            checked += 1
        obj.push(u[t], y[t])
    assert checked == len(u) - 2 - (5 + 2 - 1)  # windows touching rows 1000..1004


def test_model_round_trips_through_a_bundle():
    model, _, _ = _ball_model()
    est = estimator_from_model(model, object_name="ball")
    n_states = 3**model.n + 2
    bundle = make_bundle(
        version=1, robot="r1", task="shoot", objects=[est], q_table=np.zeros((n_states, 7))
    )
    back = decode_bundle(encode_bundle(bundle)).objects[0]
    np.testing.assert_array_equal(back.U_n, model.U_n)
    np.testing.assert_array_equal(back.p_mean, model.p_mean)
    assert (back.l, back.n, back.q) == (model.l, model.n, model.q)
    np.testing.assert_array_equal(back.edges, np.tile([-1.0, 1.0], (model.n, 1)))
