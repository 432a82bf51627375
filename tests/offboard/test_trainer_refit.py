"""Refits on stored data: identification as on the raw arrays, training, Ray, offline Q."""

import dataclasses

import numpy as np
import pytest
from trainer_helpers import collected_job

from cvarl.offboard.cva import identify
from cvarl.offboard.learning.encoders import TabularFeatures
from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ, Transition, learn_offline
from cvarl.offboard.trainer.dataset import robot_arrays
from cvarl.offboard.trainer.executor import LocalExecutor, RayExecutor
from cvarl.offboard.trainer.learning import RefitJob, TrainSettings, run_refit
from cvarl.offboard.trainer.progress import ProgressFile, RefitProgress, read_progress
from cvarl.offboard.trainer.store import Store
from cvarl.shared.bundle import decode_bundle
from cvarl.shared.messages import ObjectFeatures, ObsAction
from cvarl.sim.collect import collect

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def shoot_data():
    return collect(4000, seed=3, other=None)


def stored_arrays(tmp_path, data):
    """Store collected rows as one robot's stream (an episode ends with an 'out' event)."""
    ends = np.r_[data.episode[1:] != data.episode[:-1], True]
    records = []
    for t in range(len(data.u)):
        objects = {
            name: ObjectFeatures.from_array(name, data.y[name][t]) for name in ("ball", "goal")
        }
        records.append(
            ObsAction(
                robot="r1",
                boot="b1",
                seq=t,
                t_s=t / 30,
                action=int(data.actions[t]),
                u=tuple(float(v) for v in data.u[t]),
                mode="explore",
                objects=objects,
                event="out" if ends[t] else None,
            )
        )
    with Store(tmp_path / "t.db") as store:
        store.insert_batch(records[::-1])  # any arrival order
        return robot_arrays(store, "r1")


def test_a_refit_on_stored_data_finds_the_orders_identify_finds_on_the_arrays(tmp_path, shoot_data):
    arrays = stored_arrays(tmp_path, shoot_data)
    np.testing.assert_array_equal(arrays.u, shoot_data.u)
    np.testing.assert_array_equal(arrays.episode, shoot_data.episode)
    for name in ("ball", "goal"):
        np.testing.assert_array_equal(arrays.y[name], shoot_data.y[name])
        direct = identify(shoot_data.u, shoot_data.y[name], l_max=2, episode=shoot_data.episode)
        stored = identify(arrays.u, arrays.y[name], l_max=2, episode=arrays.episode)
        assert (stored.model.l, stored.model.n) == (direct.model.l, direct.model.n)
        assert stored.table == direct.table


def _job(data, **settings):
    settings = TrainSettings(
        episodes=30, eval_episodes=5, checkpoints=2, validation_episodes=3, **settings
    )
    return collected_job(data, settings, version=4)


def _check(result, job):
    bundle = decode_bundle(result.bundle)
    assert bundle.robot == "r1" and bundle.version == 4 and not bundle.signature
    assert [e.object for e in bundle.objects] == ["ball", "goal"]
    direct = identify(job.u, job.y["ball"], l_max=2, episode=job.episode).model
    assert (result.orders["ball"]["l"], result.orders["ball"]["n"]) == (direct.l, direct.n)
    assert result.orders["goal"]["n_deployed"] == min(result.orders["goal"]["n"], 2)
    assert bundle.q_table.shape == bundle.q_shape
    assert bundle.policy == job.settings.learner
    assert bundle.hold_cap_steps == job.settings.hold_cap_steps  # the robot holds as trained
    assert result.training["episodes"] == 30 and 0.0 <= result.evaluation["success"] <= 1.0


@pytest.mark.parametrize(
    ("learner", "world"), [("tiles", "batched"), ("tiles", "pymunk"), ("tabular", "pymunk")]
)
def test_a_refit_runs_in_a_local_worker_process(shoot_data, learner, world):
    executor = LocalExecutor(1)
    try:
        job = _job(shoot_data, learner=learner, world=world)
        _check(executor.submit(run_refit, job).result(timeout=240), job)
    finally:
        executor.shutdown()


def test_a_refit_runs_on_a_local_ray_instance(shoot_data):
    executor = RayExecutor("", 2)
    try:
        job = _job(shoot_data)
        _check(executor.submit(run_refit, job).result(timeout=240), job)
    finally:
        executor.shutdown()


def chain_optimum(n, gamma):
    """Q* of a chain: action 1 steps right (reward 1 on reaching the end), 0 stays put."""
    q = np.zeros((n, 2))
    for s in range(n - 1):
        q[s, 1] = gamma ** (n - 2 - s)
        q[s, 0] = gamma * q[s, 1]
    return q


def chain_step(s, a, n):
    nxt = min(s + a, n - 1)
    return nxt, float(nxt == n - 1 and s != n - 1), nxt == n - 1


def test_offline_q_from_logged_transitions_reproduces_the_online_values():
    n, gamma = 6, 0.9
    features = TabularFeatures(size=64)
    config = LearnerConfig(n_features=64, n_actions=2, gamma=gamma, alpha=0.5, epsilon=0.3)

    def x(s):
        return np.array([features.index(s)], dtype=np.intp)

    online = SparseQ(config, np.random.default_rng(0))
    log = []
    for _ in range(400):
        s = 0
        while True:
            a, _ = online.choose(x(s))
            nxt, r, done = chain_step(s, a, n)
            online.update(x(s), a, r, 1, None if done else x(nxt), greedy=True)
            log.append(Transition(x(s), a, r, 1, x(nxt), done))
            if done:
                break
            s = nxt
    offline = SparseQ(config, np.random.default_rng(1))
    learn_offline(offline, log, sweeps=60)
    rows = [x(s) for s in range(n - 1)]
    optimum = chain_optimum(n, gamma)[: n - 1]
    np.testing.assert_allclose(online.table(rows), optimum, atol=1e-3)
    np.testing.assert_allclose(offline.table(rows), online.table(rows), atol=1e-3)


def test_offline_mode_learns_from_the_stored_rewards(tmp_path, shoot_data):
    data = shoot_data
    n = len(data.u)
    ends = np.r_[data.episode[1:] != data.episode[:-1], True]
    reward = np.where(ends, 1.0, 0.0)  # the referee's reward on every episode's last row
    job = RefitJob(
        robot="r1",
        task="shoot",
        version=1,
        u=data.u,
        y=data.y,
        episode=data.episode,
        reward=reward,
        terminal=ends,
        actions=data.actions,
        settings=TrainSettings(mode="offline", eval_episodes=3, offline_sweeps=5),
    )
    result = run_refit(job)
    bundle = decode_bundle(result.bundle)
    episodes = int(data.episode.max()) + 1
    assert result.training["mode"] == "offline"
    assert result.training["transitions"] == n - episodes  # every row but each episode's last
    assert bundle.q_table.max() > 0.5 and np.count_nonzero(bundle.q_table) > episodes


def test_a_refit_reports_its_phases_and_the_episodes_trained(shoot_data, tmp_path, monkeypatch):
    reports = []
    real = ProgressFile.report

    def record(self, phase, done=0, total=0):
        reports.append((phase, done, total))
        real(self, phase, done, total)

    monkeypatch.setattr(ProgressFile, "report", record)
    path = tmp_path / "r1-v4"
    job = dataclasses.replace(_job(shoot_data), progress_path=str(path))
    run_refit(job)
    phases = [phase for phase, _, _ in reports]
    assert phases[0] == "identify" and phases[-1] == "evaluate"
    trained = [(done, total) for phase, done, total in reports if phase == "train" and total]
    assert trained[-1] == (30, 30) and len(trained) == 2  # one report per checkpoint
    assert read_progress(path) == RefitProgress("evaluate", 0, 0, read_progress(path).phase_s)


def test_progress_reads_as_a_person_would_and_a_bad_file_reads_as_none(tmp_path):
    assert RefitProgress("train", 600, 1500, 30.0).describe() == (
        "train 600/1500 episodes, ~45 s left"
    )
    assert RefitProgress("identify", 0, 0, 3.0).describe() == "identify"
    (tmp_path / "broken").write_text("{not json")
    assert read_progress(tmp_path / "broken") is None
    assert read_progress(tmp_path / "missing") is None
    with pytest.raises(ValueError, match="expected one of"):
        ProgressFile(tmp_path / "p").report("dance")


def test_restarts_train_learners_of_their_own_and_keep_the_best_validated(shoot_data):
    result = run_refit(_job(shoot_data, restarts=2))
    training = result.training
    assert training["episodes"] == 60 and training["restarts"] == 2
    best = max(point["validation_success"] for point in training["curve"])
    assert training["validation_success"] == best
    chosen = next(p for p in training["curve"] if p["validation_success"] == best)
    assert training["chosen_restart"] == chosen["restart"]
    assert {p["restart"] for p in training["curve"]} == {0, 1}
