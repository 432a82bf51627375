"""The demo report's pictures: a camera strip a person can read, the kept checkpoint, intervals.

The strip's marks must contrast with what they mark (the old ones were a red circle on the
red ball, a yellow label on the yellow plate, a white one on the white line); the learning
curve marks the checkpoint deployed; the success plot draws each fleet rate's interval.
"""

import types

import cv2
import numpy as np
import pytest

from cvarl.offboard.demo.report import (
    STRIP_COLOURS,
    _plot_curves,
    _plot_success,
    annotate_frame,
    kept_checkpoint,
)
from cvarl.offboard.plotting import pyplot
from cvarl.sim.camera import COLORS_BGR
from cvarl.sim.fleet_eval import Rate

BLACK, WHITE = (0, 0, 0), (255, 255, 255)


def _count(image, bgr, tolerance=40):
    return int((np.abs(image.astype(int) - np.asarray(bgr)).max(axis=2) <= tolerance).sum())


@pytest.mark.parametrize("kind", ["ball", "goal", "line", "robot"])
def test_each_mark_is_far_from_the_colour_of_what_it_marks(kind):
    mark, scene = np.asarray(STRIP_COLOURS[kind]), np.asarray(COLORS_BGR[kind])
    assert np.abs(mark - scene).sum() >= 200, (kind, mark, scene)


def _scene():
    """A rendered-like frame: green floor, the red ball at (100, 150), a yellow plate."""
    frame = np.zeros((240, 320, 3), np.uint8)
    frame[:] = COLORS_BGR["floor"]
    cv2.circle(frame, (100, 150), 25, COLORS_BGR["ball"], -1)
    cv2.rectangle(frame, (200, 80), (260, 160), COLORS_BGR["robot"], -1)
    return frame


def test_a_frame_gets_its_blobs_marked_and_labelled_and_its_step_written():
    frame = _scene()
    blobs = {
        "ball": np.array([100.0, 150.0]),
        "robot": np.array([230.0, 60.0, 80.0]),
        "goal": np.full(8, np.nan),  # not found: not marked
    }
    image = annotate_frame(frame, blobs, "r1 step 30")
    assert (frame == _scene()).all()  # the frame itself is left as it was
    disk = image[125:176, 75:126]  # the ball's square
    assert _count(disk, STRIP_COLOURS["ball"]) >= 30 and _count(disk, BLACK, 10) >= 30
    plate = image[75:166, 195:266]
    assert _count(plate, STRIP_COLOURS["robot"]) >= 100
    # every label, and the title, is white text on a black box
    corner = image[0:22, 0:110]
    assert _count(corner, BLACK, 10) >= 200 and _count(corner, WHITE, 60) >= 30
    assert _count(image, STRIP_COLOURS["goal"]) == 0
    text = annotate_frame(frame, {}, "r1 step 30")
    assert (text[30:] == frame[30:]).all()  # no blob: only the title is written


def test_the_kept_checkpoint_is_the_trainers_chosen_restart_and_episodes():
    curve = [
        {"restart": r, "episodes": e, "validation_success": v, "train_success": 0.1}
        for r, e, v in [(0, 100, 0.2), (0, 200, 0.5), (1, 100, 0.3), (1, 200, 0.4)]
    ]
    training = {"curve": curve, "chosen_restart": 0, "chosen_episodes": 200}
    assert kept_checkpoint(training) == curve[1]
    assert kept_checkpoint({"curve": curve, "chosen_restart": 1, "chosen_episodes": 150}) is None
    assert kept_checkpoint({}) is None


@pytest.fixture
def drawn(monkeypatch):
    """Record the Axes.plot calls' (x, y, kwargs) and the errorbar calls' (x, y, yerr)."""
    plots, errors = [], []
    Axes = pyplot().Axes
    plot, errorbar = Axes.plot, Axes.errorbar

    def spy_plot(self, *args, **kwargs):
        plots.append((list(args[0]), list(args[1]), kwargs))
        return plot(self, *args, **kwargs)

    def spy_errorbar(self, x, y, **kwargs):
        errors.append((list(x), list(y), kwargs["yerr"]))
        return errorbar(self, x, y, **kwargs)

    monkeypatch.setattr(Axes, "plot", spy_plot)
    monkeypatch.setattr(Axes, "errorbar", spy_errorbar)
    return plots, errors


def test_the_learning_curve_marks_the_kept_checkpoint(tmp_path, drawn):
    plots, _ = drawn
    curve = [
        {"restart": 0, "episodes": e, "validation_success": v, "train_success": 0.1}
        for e, v in [(100, 0.2), (200, 0.6), (300, 0.4)]
    ]
    training = {"curve": curve, "chosen_restart": 0, "chosen_episodes": 200}
    summary = types.SimpleNamespace(
        models={"r1": {"task": "pass", "version": 3, "training": training}}
    )
    _plot_curves(summary, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").stat().st_size > 5_000
    stars = [(x, y, kw) for x, y, kw in plots if kw.get("marker") == "*"]
    assert [(x, y) for x, y, _ in stars] == [([200], [0.6])]
    assert "kept checkpoint (v3" in stars[0][2]["label"]


def test_a_students_curve_is_its_rounds_own_rollouts_and_the_last_round_is_starred(tmp_path, drawn):
    plots, _ = drawn
    curve = [
        {"episodes": e, "train_success": v, "agreement": 0.5, "frames": e * 100}
        for e, v in [(20, 0.3), (40, 0.1), (60, 0.25)]
    ]
    training = {"learner": "student", "curve": curve, "chosen_episodes": 60}
    summary = types.SimpleNamespace(
        models={"r2": {"task": "shoot", "version": 2, "training": training}}
    )
    _plot_curves(summary, tmp_path / "curve.png")
    lines = [(x, y) for x, y, kw in plots if kw.get("marker") == "o"]
    assert lines == [([20, 40, 60], [0.3, 0.1, 0.25])]
    stars = [(x, y) for x, y, kw in plots if kw.get("marker") == "*"]
    assert stars == [([60], [0.25])]


def test_the_success_plot_draws_each_fleet_rate_with_its_interval(tmp_path, drawn):
    _, errors = drawn
    intervals = {
        "passed": (Rate(2, 20), Rate(9, 20)),
        "goal": (Rate(0, 20), Rate(5, 20)),
        "pass_and_shoot": (Rate(0, 20), Rate(3, 20)),
    }
    summary = types.SimpleNamespace(intervals=lambda: intervals, learned=[None] * 20)
    _plot_success(summary, tmp_path / "success.png")
    assert (tmp_path / "success.png").stat().st_size > 5_000
    (_, explored, (ex_low, ex_high)), (_, learned, (le_low, le_high)) = errors
    assert explored == pytest.approx([0.1, 0.0, 0.0]) and learned == [0.45, 0.25, 0.15]
    lo, hi = intervals["passed"][1].interval
    assert le_low[0] == pytest.approx(0.45 - lo) and le_high[0] == pytest.approx(hi - 0.45)
    assert ex_high[1] > 0 and ex_low[1] == 0  # a rate of 0 still shows how high it may be
