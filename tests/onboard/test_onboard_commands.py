import dataclasses
import time

import cv2
import numpy as np
import pytest

from cvarl.firmware_bridge.emulator import Emulator
from cvarl.onboard.blobs import BlobExtractor, BlobsConfig
from cvarl.onboard.calibrate import parse_sample, suggest_color
from cvarl.onboard.commands import load_config
from cvarl.onboard.config import OnboardConfig
from cvarl.onboard.spool import Spool
from cvarl.shared.bundle import save_public_key
from cvarl.shared.cli import main
from cvarl.shared.errors import ConfigError
from cvarl.shared.keys import Keys
from cvarl.shared.messages import ObsAction, decode


def test_example_robot_config_loads():
    config = load_config("deploy/robots/r1.toml")
    assert isinstance(config, OnboardConfig) and config.robot == "r1"
    assert config.blobs.ball.hsv_min == (170, 120, 70) and config.models.keep == 5


@pytest.mark.parametrize(
    "text,message",
    [
        ('robot = "r1"\n[camera]\nfps_hz = 3\n', "camera.fps_hz"),
        ('robot = "r1"\n[camera]\nfps = 0\n', "camera.fps"),
        ('robot = "a/b"\n', "robot"),
        ('robot = "r1"\n[agent]\nno_model = "dance"\n', "agent.no_model"),
        ('robot = "r1"\n[link]\nbaud = 0\n', "link.baud"),
        ('robot = "r1"\n[zenoh]\nmode = "router"\n', "zenoh.mode"),
        (
            'robot = "r1"\n[blobs.ball]\nkind = "ball"\nhsv_min = [0, 0]\nhsv_max = [1, 1, 1]\n',
            "hsv_min",
        ),
    ],
)
def test_config_errors_name_the_key(tmp_path, text, message):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(str(path))


def drawn_field():
    img = np.zeros((480, 640, 3), np.uint8)
    img[:] = (0, 160, 0)
    cv2.circle(img, (320, 240), 20, (40, 40, 200), -1)  # a dull red ball
    return img


def test_suggested_thresholds_find_the_sampled_ball():
    img = drawn_field()
    name, box = parse_sample("ball:310,230,330,250")
    assert name == "ball" and box == (310, 230, 330, 250)
    color = suggest_color(img, BlobsConfig().ball, [box])
    assert color.hsv_min[0] > color.hsv_max[0]  # red wraps through hue 0
    blobs = dataclasses.replace(BlobsConfig(objects=("ball",)), ball=color)
    got = BlobExtractor(blobs, width_px=640, height_px=480).extract(img)["ball"]
    np.testing.assert_allclose(got, (320, 240), atol=0.5)
    with pytest.raises(ConfigError, match="NAME:X,Y"):
        parse_sample("ball:1")


def test_calibrate_cli_writes_masks(tmp_path, capsys):
    image = tmp_path / "field.png"
    cv2.imwrite(str(image), drawn_field())
    out = tmp_path / "masks"
    assert (
        main(["onboard", "calibrate", str(image), "--sample", "ball:315,235", "--out", str(out)])
        == 0
    )
    printed = capsys.readouterr().out
    assert "[blobs.ball]" in printed and "x_c=320.0  y_c=240.0" in printed
    mask = cv2.imread(str(out / "ball_suggested_mask.png"), cv2.IMREAD_GRAYSCALE)
    assert mask[240, 320] == 255 and mask[10, 10] == 0
    assert (out / "goal_mask.png").exists()
    other = tmp_path / "other"
    assert (
        main(["onboard", "calibrate", str(image), "--sample", "cat:1,1", "--out", str(other)]) == 2
    )
    assert not other.exists()  # bad samples are refused before anything is written


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_onboard_cli_runs_the_agent(tmp_path, keys, router, client):
    world_mod = pytest.importorskip("cvarl.sim.world")
    world = world_mod.World(n_robots=2)
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(5):
        world.reset(robots=[(0.5 * i, 0.0, 0.0), (3.0, 1.0, 3.0)], ball=(2.0, 0.1 * i, 0.0, 0.0))
        cv2.imwrite(str(frames / f"{i:03d}.png"), world.render(0))
    save_public_key(tmp_path / "trainer.pub", keys[1])
    got = []
    sub = client.declare_subscriber(
        Keys().obs("r1"), lambda s: got.append(decode(s.payload.to_bytes(), ObsAction))
    )
    with Emulator(link_path=str(tmp_path / "ttyMCU")) as mcu:
        config = tmp_path / "robot.toml"
        config.write_text(
            f"""robot = "r1"
[camera]
source = "{frames}"
[link]
port = "{mcu.port_path}"
[zenoh]
connect = ["{router[0]}"]
[models]
dir = "{tmp_path / "models"}"
trainer_public_key = "{tmp_path / "trainer.pub"}"
[spool]
dir = "{tmp_path / "spool"}"
[agent]
max_frames = 60
seed = 3
"""
        )
        start = time.monotonic()
        assert main(["onboard", "--config", str(config)]) == 0
        assert time.monotonic() - start < 30
    deadline = time.monotonic() + 5
    while len({m.seq for m in got}) < 60 and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()
    seqs = {m.seq for m in got}
    with Spool(tmp_path / "spool") as spool:
        spooled = [s for _, s, _ in spool.pending()]
    assert spooled == list(range(60))  # no trainer acked: everything is still held
    assert seqs <= set(range(60)) and len(seqs) > 0
    assert any(m.objects["goal"].y is not None for m in got)


def test_onboard_cli_needs_config():
    assert main(["onboard"]) == 2
