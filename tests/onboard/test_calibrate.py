"""cvarl onboard calibrate on rendered frames: suggestions that check themselves."""

import dataclasses

import cv2
import numpy as np
import pytest

from cvarl.onboard.blobs import BlobsConfig
from cvarl.onboard.calibrate import extract_once, suggest_color
from cvarl.onboard.calibrate_check import calibrate
from cvarl.shared.cli import main

world_mod = pytest.importorskip("cvarl.sim.world")

LINE_PX = (500, 167)  # on the far line, below the goal, in the frame of field_view()
FLOOR_PX = (100, 400)


@pytest.fixture(scope="module")
def field_view():
    """A rendered frame facing the goal with the ball, the line and its true features."""
    world = world_mod.World(n_robots=2)
    world.reset(robots=[(2.0, -0.8, 0.0), (-3.0, 1.0, 3.0)], ball=(2.5, -0.7, 0.0, 0.0))
    return world.render(0), world.observe(0)


def with_cast(image, gains=(0.9, 0.97, 1.0), noise=3.0):
    """The frame under a slight warm colour cast (B, G, R gains) and sensor noise."""
    rng = np.random.default_rng(0)
    out = image.astype(np.float64) * np.array(gains) + rng.normal(0.0, noise, image.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


def point(xy):
    return [(xy[0], xy[1], xy[0], xy[1])]


def test_a_white_sample_spans_every_hue_and_keeps_the_lines_opening(field_view):
    image, _truth = field_view
    line = suggest_color(image, BlobsConfig().line, point(LINE_PX))
    assert (line.hsv_min[0], line.hsv_max[0]) == (0, 179)  # no hue band
    assert line.hsv_min[1] == 0 and line.hsv_min[2] >= 200  # white: low S, high V
    assert line.open_px == 0 and line.min_area_px == BlobsConfig().line.min_area_px


@pytest.mark.parametrize("sampled_on", ["clean", "cast"])
def test_a_line_suggestion_survives_a_colour_cast(field_view, sampled_on):
    image, truth = field_view
    cast = with_cast(image)
    line = suggest_color(
        image if sampled_on == "clean" else cast, BlobsConfig().line, point(LINE_PX)
    )
    blobs = dataclasses.replace(BlobsConfig(), line=line)
    for frame in (image, cast):
        got = extract_once(frame, blobs)["line"]
        np.testing.assert_allclose(got, truth["line"], atol=1.5)


def test_the_cli_prints_a_checked_table_and_a_labelled_summary(field_view, tmp_path, capsys):
    image, truth = field_view
    path = tmp_path / "field.png"
    cv2.imwrite(str(path), with_cast(image))
    ball = [f"--sample=ball:{round(truth['ball'][0])},{round(truth['ball'][1])}"]
    line = [f"--sample=line:{LINE_PX[0]},{LINE_PX[1]}"]
    out = tmp_path / "masks"
    assert main(["onboard", "calibrate", str(path), *ball, *line, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "[blobs.ball]" in printed and "[blobs.line]" in printed and "open_px = 0" in printed
    summary = printed[printed.index("object  thresholds") :].splitlines()
    assert summary[0].split() == ["object", "thresholds", "mask", "covers", "features", "(px)"]
    rows = {row.split()[0]: row for row in summary[1:]}
    assert set(rows) == {"ball", "goal", "line", "robot"}
    assert "suggested" in rows["ball"] and "suggested" in rows["line"] and "x_l=" in rows["line"]
    assert f"x_c={truth['ball'][0]:.1f}" in rows["ball"]
    assert (out / "line_suggested_mask.png").exists()


def test_a_sample_off_the_ball_is_explained_not_suggested(field_view, tmp_path):
    image, truth = field_view
    report = calibrate(image, BlobsConfig(), {"ball": point(FLOOR_PX)}, tmp_path)
    assert report.refused == ("ball",)
    assert "[blobs.ball]" not in report.text
    assert "of the frame, more than a third" in report.text
    assert "Sample pixels inside the ball only" in report.text
    assert str(tmp_path / "ball_suggested_mask.png") in report.text
    # The summary falls back on the configured thresholds, which still find the ball.
    row = next(r for r in report.text.splitlines() if r.startswith("ball "))
    assert "config (suggestion refused)" in row and f"x_c={truth['ball'][0]:.1f}" in row


def test_a_suggestion_that_finds_nothing_is_explained(field_view, tmp_path, capsys):
    image = field_view[0].copy()
    image[300:303, 600:603] = (255, 0, 255)  # a 9-pixel magenta speck, below min_area_px
    path = tmp_path / "field.png"
    cv2.imwrite(str(path), image)
    argv = ["onboard", "calibrate", str(path), "--sample", "ball:601,301", "--out", str(tmp_path)]
    assert main(argv) == 1
    printed = capsys.readouterr().out
    assert "[blobs.ball]" not in printed
    assert "the agent finds no ball" in printed and "min_area_px = 12" in printed
