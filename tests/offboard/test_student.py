"""The student: its network as an ``mlp`` bundle the robot runs, and DAgger's rounds."""

import dataclasses
import json

import numpy as np
import pytest
from bundle_factory import random_estimator

from cvarl.offboard.learning.student import (
    DaggerPlayer,
    StudentFrames,
    StudentPlayer,
    fit_student,
    student_bundle,
)
from cvarl.offboard.learning.student_views import (
    BeliefView,
    CameraView,
    TrueStateView,
    belief_model,
    robot_kinematics,
)
from cvarl.onboard.models import ModelManager, ModelStore
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import decode_bundle, encode_bundle, sign_bundle, verify_bundle
from cvarl.shared.cli import main
from cvarl.shared.ego_motion import EgoMotion
from cvarl.shared.errors import BundleError
from cvarl.shared.mlp import N_CODES, mlp_fields, student_input
from cvarl.shared.policies import MlpPolicy, make_policy
from cvarl.shared.policy import EVERY_FRAME
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import make_player, play_trials
from cvarl.sim.world import features_to_arrays

CONFIG = SimConfig()
ESTIMATORS = (
    random_estimator("ball", seed=1, n=3),
    random_estimator("goal", seed=2),
    random_estimator("line", seed=3),
)
DIMS = (3, 2, 2)
FEATURES = tuple(est.q for est in ESTIMATORS)
OBSERVED = {"ball": "ball", "goal": "goal", "line": "line"}
SEEDS = (20_000_000, 20_000_001)
KINEMATICS = robot_kinematics(CONFIG)
BELIEF = belief_model(CONFIG)


def _dagger(student=None, memory=None, belief=None):
    """A DAgger shooter labelled by the hand-coded one; it drives unless ``student``."""
    teacher = make_player("hand-coded", "shooter", CONFIG)
    if belief is not None:
        view = BeliefView(ESTIMATORS, DIMS, width_px=640, model=belief)
    else:
        view = CameraView(ESTIMATORS, DIMS, width_px=640, memory=memory)
    return DaggerPlayer(teacher, view, hold=EVERY_FRAME, student=student)


def _teacher_frames(seeds=SEEDS, memory=None, belief=None):
    """Frames of the hand-coded shooter driving, labelled by itself."""
    player = _dagger(memory=memory, belief=belief)
    play_trials(make_player("hand-coded", "passer", CONFIG), player, seeds)
    return player


def _fit(frames, seed=0):
    return fit_student(frames, hidden=(16, 8), seed=seed, max_iter=60)


def _bundle(student, version=1, memory=None, belief=None):
    return student_bundle(
        robot="r2",
        task="shoot",
        version=version,
        estimators=ESTIMATORS,
        dims=DIMS,
        student=student,
        hold=EVERY_FRAME,
        width_px=640,
        memory=memory,
        belief=belief,
    )


@pytest.fixture(scope="module")
def teacher():
    return _teacher_frames()


@pytest.fixture(scope="module")
def memory_teacher():
    """Frames of the view with the robot's motion since each object was last in view."""
    return _teacher_frames(memory=KINEMATICS)


@pytest.fixture(scope="module")
def belief_teacher():
    """Frames of the view of the robot's belief of the ball and the goal."""
    return _teacher_frames(belief=BELIEF)


def test_the_student_input_is_the_states_each_objects_code_one_hot_then_its_features():
    ys = [np.array([320.0, 200.0]), np.array([np.nan, np.nan, np.nan])]
    x = student_input(np.array([0.5, -1.0, 2.0]), (0, 5), ys)
    expected = np.zeros(3 + 2 * N_CODES + 5)
    expected[:3] = (0.5, -1.0, 2.0)
    expected[3 + 0] = expected[3 + N_CODES + 5] = 1.0
    expected[3 + 2 * N_CODES : 3 + 2 * N_CODES + 2] = (320.0, 200.0)  # not visible: zeros
    np.testing.assert_array_equal(x, expected)


@pytest.mark.parametrize("classes", [(2,), (0, 4), (0, 1, 3, 6)])
def test_the_exported_network_maps_the_classes_it_saw_onto_all_seven_actions(classes):
    rng = np.random.default_rng(0)
    n_in = sum(DIMS) + len(DIMS) * N_CODES + sum(FEATURES)
    x = rng.normal(size=(2000, n_in))
    labels = np.asarray(classes)[np.argmax(x[:, : len(classes)], axis=1)]
    frames = StudentFrames(list(x), labels.tolist())
    fitted = fit_student(frames, hidden=(32,), seed=0, max_iter=200)
    picked = fitted.values(x).argmax(axis=1)
    # The bundle's network is the fitted one.
    bundled = _bundle(fitted)
    np.testing.assert_array_equal(bundled.mlp.values(x, bundled.q_table), fitted.values(x))
    assert 0.8 <= fitted.held_out_accuracy <= 1.0
    assert set(picked.tolist()) <= set(classes)  # an action never seen is never picked
    assert (picked == labels).mean() >= 0.9


def test_an_mlp_bundle_round_trips_through_sign_verify_install_and_rollback(
    teacher, memory_teacher, belief_teacher, keys, tmp_path
):
    first = _bundle(_fit(teacher.frames), 1)
    second = _bundle(_fit(memory_teacher.frames, seed=1), 2, memory=KINEMATICS)
    third = _bundle(_fit(belief_teacher.frames, seed=2), 3, belief=BELIEF)
    store = ModelStore(tmp_path, robot="r2", public_key=keys[1], observed=OBSERVED).open()
    for bundle in (first, second, third):
        data = encode_bundle(sign_bundle(bundle, keys[0]))
        again = decode_bundle(data)
        assert again == sign_bundle(bundle, keys[0]) and again.policy == "mlp"
        verify_bundle(again, keys[1], robot="r2")
        store.install(data)
    assert isinstance(ModelManager(store).policy, MlpPolicy)
    assert store.rollback().version == 2
    assert isinstance(ModelManager(store).policy, MlpPolicy)


def test_a_mis_shaped_network_is_refused_with_its_reason(teacher):
    bundle = _bundle(_fit(teacher.frames))
    true_state = fit_student(StudentFrames([np.zeros(12), np.ones(12)], [0, 1]), hidden=(4,))
    wrong_size = r"mlp\.mean and mlp\.scale: expected 39 values.*got \(12,\)"
    with pytest.raises(BundleError, match=wrong_size):
        _bundle(true_state)  # a network over another view's input does not fit the layout
    with pytest.raises(BundleError, match="kind mlp needs its network"):
        dataclasses.replace(bundle, mlp=None)
    with pytest.raises(BundleError, match=r"mlp\.features: expected an int >= 1 per object"):
        dataclasses.replace(bundle.mlp, dims=(3, 2))
    with pytest.raises(BundleError, match=r"mlp\.mean and mlp\.scale: expected"):
        dataclasses.replace(bundle.mlp, features=(1, 1, 1))
    with pytest.raises(BundleError, match="reads the belief or the memory, not both"):
        dataclasses.replace(bundle.mlp, memory=KINEMATICS, belief=BELIEF)
    with pytest.raises(BundleError, match=r"mlp\.dims"):
        dataclasses.replace(bundle, mlp=dataclasses.replace(bundle.mlp, dims=(2, 3, 2)))


@pytest.mark.parametrize("view", ["camera", "memory", "belief"])
def test_the_robots_decisions_match_the_trainers_to_1e_9_on_recorded_frames(
    view, teacher, memory_teacher, belief_teacher
):
    memory = view == "memory"
    inputs = {"memory": KINEMATICS if memory else None}
    inputs["belief"] = BELIEF if view == "belief" else None
    frames = {"camera": teacher, "memory": memory_teacher, "belief": belief_teacher}[view]
    student = _fit(frames.frames)
    bundle = decode_bundle(encode_bundle(_bundle(student, **inputs)))
    assert ("memory" in mlp_fields(bundle.mlp)) == memory  # none: the map as before
    assert bundle.mlp.belief == inputs["belief"]
    trainer = _dagger(student=student, **inputs)
    recorded = []  # (the robot's features, the action applied) per frame

    def record(trial, world, commands, calls):
        if commands is not None:
            ys = features_to_arrays(world.observe_tuples(1, trainer.view.objects))
            recorded.append((ys, commands[1]))

    play_trials(make_player("hand-coded", "passer", CONFIG), trainer, SEEDS[:1], on_frame=record)
    assert len(recorded) == len(trainer.frames.x) > 50
    trained = student.values(np.asarray(trainer.frames.x))
    if memory:  # the robot's motion is in the input and changes along the trial
        moved = np.asarray(trainer.frames.x)[:, -6 * len(DIMS) :]
        assert np.ptp(moved, axis=0).max() > 0.1
    # The robot replays the frames with its own code: its history, view and network.
    robot = make_policy(bundle)
    for (ys, applied), expected in zip(recorded, trained, strict=True):
        assert robot.act(ys) == applied == int(np.argmax(expected))
        np.testing.assert_allclose(robot.insight().q, expected, rtol=0, atol=1e-9)
        robot.push(applied, ys)


def test_a_dagger_round_scores_the_student_on_its_own_rollouts(teacher):
    player = _dagger(student=_fit(teacher.frames))
    results = play_trials(make_player("hand-coded", "passer", CONFIG), player, SEEDS)
    # Every frame of the student's own trials is a decision, labelled by the teacher there.
    assert player.decisions == len(player.frames.labels) == sum(r.steps for r in results)
    assert teacher.agreed == teacher.decisions  # the teacher agrees with itself
    assert 0 < player.agreed < player.decisions  # the student does not, on its own states


@pytest.mark.parametrize("view", ["camera", "memory", "belief", "truth"])
def test_the_quick_experiment_runs_rounds_and_scores_the_student(view, tmp_path, capsys):
    out = tmp_path / "student"
    assert main(["experiment", "student", "--quick", "--view", view, "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert [r["driver"] for r in results["rounds"]] == ["teacher", "student"]
    assert results["rounds"][1]["own_rollouts"]["trials"] == 3
    assert results["rounds"][1]["frames"] > results["rounds"][0]["frames"]
    # Each round's fit is scored on checkpoint trials; the best one is the student scored.
    checkpoints = [r["checkpoint"]["successes"] for r in results["rounds"]]
    assert [r["checkpoint"]["trials"] for r in results["rounds"]] == [4, 4]
    assert checkpoints[results["kept_round"]] == max(checkpoints)
    assert set(results["scores"]) == {"student", "hand-coded"}
    # Only the camera views' students deploy; the memory view's bundle carries its kinematics.
    if view != "truth":
        bundle = decode_bundle((out / "student.bundle").read_bytes())
        assert bundle.policy == "mlp"
        assert bundle.mlp.memory == (KINEMATICS if view == "memory" else None)
        assert bundle.mlp.belief == (BELIEF if view == "belief" else None)
    else:
        assert not (out / "student.bundle").exists()
    assert "agrees (own rollouts)" in capsys.readouterr().out


class _KnownWorld:
    """A world whose true state is given (the view reads nothing else)."""

    def __init__(self, pose, ball, other):
        self.state = {
            "pose": pose,
            "ball": ball,
            "other": other,
            "goal": {"x_m": 4.0, "y_left_m": 0.5, "y_right_m": -0.3},
        }

    def truth(self, robot):
        return self.state


def test_the_true_state_view_puts_each_object_in_the_robots_frame():
    # The robot at (1, 2) facing +y (90 degrees): ahead is +y, its left is -x.
    world = _KnownWorld(pose=(1.0, 2.0, np.pi / 2), ball=(1.0, 3.0, 0.5, 0.0), other=None)
    key, x = TrueStateView(["ball", "goal", "robot"]).observe(world, 0)
    expected = [
        1.0, 0.0,  # the ball 1 m ahead
        0.0, -0.5,  # rolling along +x: to the robot's right
        -1.9, -3.0,  # the goal mouth's centre (4, 0.1): 1.9 m behind, 3 m to the right
        0.0, 0.0,  # no other robot
        1.0, 2.0, 0.0, 1.0,  # its own pose: x, y, cos, sin of the heading
    ]  # fmt: skip
    assert key == 0
    np.testing.assert_allclose(x, expected, atol=1e-12)
    world.state["other"] = (0.0, 2.0, 0.0)  # 1 m to the robot's left
    view = TrueStateView(["robot", "goal"])  # the task's objects only, in its order
    np.testing.assert_allclose(view.observe(world, 0)[1][:4], (0, 1, -1.9, -3), atol=1e-12)
    with pytest.raises(ValueError, match=r"objects \['line'\] have no true state"):
        TrueStateView(["ball", "line"])


def test_a_true_state_student_drives_from_its_network_alone():
    teacher = make_player("hand-coded", "shooter", CONFIG)
    labelled = DaggerPlayer(teacher, TrueStateView(["ball", "goal"]), hold=EVERY_FRAME)
    play_trials(make_player("hand-coded", "passer", CONFIG), labelled, SEEDS[:1])
    student = fit_student(labelled.frames, hidden=(16,), max_iter=60)
    driver = StudentPlayer(TrueStateView(["ball", "goal"]), student, hold=EVERY_FRAME)
    chosen = []

    def record(trial, world, commands, calls):
        if commands is not None:
            chosen.append((driver.view.observe(world, 1)[1], commands[1]))

    play_trials(make_player("hand-coded", "passer", CONFIG), driver, SEEDS[:1], on_frame=record)
    assert len(chosen) > 50
    assert all(student.act(x) == applied for x, applied in chosen)


def test_pairs_replayed_at_activation_leave_the_robots_motion_at_zero(memory_teacher):
    """The buffer's pairs update the history only: the motion counts from the first frame."""
    bundle = _bundle(_fit(memory_teacher.frames), memory=KINEMATICS)
    recorded = []

    def record(trial, world, commands, calls):
        if commands is not None:
            recorded.append((features_to_arrays(world.observe_tuples(1, OBSERVED)), commands[1]))

    play_trials(make_player("hand-coded", "passer", CONFIG), _dagger(), SEEDS[:1], on_frame=record)
    buffer, (frame, _) = recorded[40:72], recorded[72]
    moved = EgoMotion(1, KINEMATICS)
    for _, action in buffer:
        moved.moved(ACTION_TABLE[action])
    assert np.abs(moved.features([1])[1:4]).max() > 0.05  # the replayed drive moved the robot
    activated, history_only = make_policy(bundle), make_policy(bundle)
    for ys, action in buffer:
        activated.push(action, ys)  # as the agent replays its buffer into a new policy
        history_only.state.push(ACTION_TABLE[action], ys)
    activated.act(frame)
    history_only.act(frame)
    np.testing.assert_array_equal(activated.insight().q, history_only.insight().q)


@pytest.mark.parametrize("option", [["--teacher", "sighted"], ["--view", "belief"]])
def test_the_shooters_own_teacher_and_view_are_refused_for_the_passer(option, tmp_path, capsys):
    out = tmp_path / "student"
    assert main(["experiment", "student", "--role", "passer", *option, "--out", str(out)]) == 2
    assert "shooter" in capsys.readouterr().err
    assert not out.exists()  # refused before anything ran
