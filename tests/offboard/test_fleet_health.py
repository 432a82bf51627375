"""``cvarl fleet status`` on a real agent: ack lag on the robot's own clock, then stale; why.

The agent's frames come from the simulator (ObsAction ``t_s`` is sim time from 0) while
its telemetry is stamped on the host's monotonic clock: an ack lag that set one against
the other read the host's uptime. A robot whose camera is not there at start (``cvarl
onboard`` in a process of its own, its MCU emulated on a pty), or whose MCU is not, joins
stopped, and fleet status names the part and its error until it comes.
"""

import json
import re
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from agent_rig import Rig
from trainer_helpers import wait, write_trainer_toml

from cvarl.firmware_bridge.emulator import Emulator
from cvarl.offboard.trainer.health import last_telemetry
from cvarl.offboard.trainer.ingest import Ingest
from cvarl.offboard.trainer.store import Store
from cvarl.shared.cli import main
from cvarl.shared.keys import Keys

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]
FRAMES = 90


def acked_and_reported(db, boot):
    """Every frame acked, and a telemetry of the boot stored."""
    with Store(db) as store:
        received = last_telemetry(store).get("r1")
        return store.acks().get(("r1", boot)) == FRAMES - 1 and (
            received is not None and received[1].boot == boot
        )


def telemetry_age_s(db):
    with Store(db) as store:
        return time.time() - last_telemetry(store)["r1"][0]


def status(capsys, config, *options):
    code = main(["fleet", "status", "--robot", "r1", *options, "--config", str(config)])
    return code, capsys.readouterr().out


def test_current_acks_lag_under_a_second_and_stopped_telemetry_is_stale(
    tmp_path, router, client, capsys
):
    config = write_trainer_toml(tmp_path, router[0], extra="[refit]\nreply_timeout_s = 2.0")
    db = tmp_path / "trainer.db"
    (tmp_path / "robot").mkdir()
    ingest = Ingest(client, db, keys=Keys()).start()
    robot = Rig(tmp_path / "robot", (None, None), router[0])
    try:
        assert robot.agent.run(max_frames=FRAMES) == FRAMES
        assert wait(lambda: acked_and_reported(db, robot.agent.boot), 30.0)
        code, out = status(capsys, config, "--json", "--loop-target-hz", "1")
        (r1,) = json.loads(out)["robots"]
        assert r1["state"] == "online" and r1["warnings"] == [], r1
        assert r1["ack_lag_s"] is not None and 0.0 <= r1["ack_lag_s"] < 1.0, r1
        assert code == 0, r1
        # The agent stepped its last: no telemetry comes any more, its session lives on.
        assert wait(lambda: telemetry_age_s(db) > 1.0, 10.0)
        code, out = status(capsys, config, "--json", "--stale-after-s", "1")
        (r1,) = json.loads(out)["robots"]
        assert code == 1 and r1["state"] == "stale" and not r1["online"], r1
        assert r1["offline_reason"] is None  # it still answers its queries
        code, out = status(capsys, config, "--stale-after-s", "1")
        assert code == 1 and "stale (last seen " in out and " s ago)" in out, out
    finally:
        robot.close()
        ingest.stop()


def samples(db):
    with Store(db) as store:
        return store.sample_count("r1")


def robot_toml(folder, endpoint, camera, port, keys_dir):
    """A robot config for ``cvarl onboard``: its camera a video file, its MCU on ``port``."""
    path = folder / "r1.toml"
    path.write_text(
        f'robot = "r1"\n[camera]\nsource = "{camera}"\nstall_timeout_ms = 500\n'
        f'[link]\nport = "{port}"\n[zenoh]\nconnect = ["{endpoint}"]\nretry_s = 0.2\n'
        f'[models]\ndir = "{folder / "models"}"\n'
        f'trainer_public_key = "{keys_dir / "trainer.pub"}"\n'
        f'[spool]\ndir = "{folder / "spool"}"\n[agent]\ntelemetry_hz = 5\n[snapshot]\nhz = 0\n'
    )
    return path


def write_video(path, frames=60):
    """An MJPG video of green frames, renamed into place whole."""
    part = path.with_suffix(".part.avi")
    writer = cv2.VideoWriter(str(part), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for _ in range(frames):
        writer.write(GREEN)
    writer.release()
    part.rename(path)


GREEN = np.full((480, 640, 3), (40, 140, 40), np.uint8)


class Missing:
    """The robot's camera and MCU, one of them not there when the agent starts."""

    def __init__(self, folder, part):
        self.part = folder, part
        self.mcu = Emulator(link_path=str(folder / "ttyMCU"))
        self.camera = folder / ("camera.avi" if part == "camera" else "frames")
        if part == "camera":
            self.mcu.start()  # the camera file is written later
        else:
            self.camera.mkdir()
            cv2.imwrite(str(self.camera / "0.png"), GREEN)  # a folder, looped
        #: What fleet status and the log must say: the part's own error.
        self.said = (
            f"camera: no frame for .* ms \\(OpenCVCamera\\('{self.camera}'\\): cannot open; "
            "check the device index or path"
            if part == "camera"
            else f"link: cannot open {folder / 'ttyMCU'}: .*; check the cable and the path"
        )

    def plug_in(self):
        if self.part[1] == "camera":
            write_video(self.camera)
        else:
            self.mcu.start()


@pytest.mark.timeout(90)
@pytest.mark.parametrize("part", ["camera", "link"])
def test_a_robot_missing_its_camera_or_mcu_joins_stopped_and_fleet_status_says_why(
    tmp_path, router, client, capsys, part
):
    config = write_trainer_toml(tmp_path, router[0], extra="[refit]\nreply_timeout_s = 2.0")
    db = tmp_path / "trainer.db"
    robot_dir = tmp_path / "robot"
    robot_dir.mkdir()
    missing = Missing(robot_dir, part)  # unplugged at boot
    ingest = Ingest(client, db, keys=Keys()).start()
    port = robot_dir / "ttyMCU"
    toml = robot_toml(robot_dir, router[0], missing.camera, port, tmp_path / "keys")
    log = (robot_dir / "agent.log").open("w")
    agent = subprocess.Popen(
        [sys.executable, "-m", "cvarl.shared.cli", "onboard", "--config", str(toml)],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:

        def warned():
            code, out = status(capsys, config, "--json", "--loop-target-hz", "1")
            (r1,) = json.loads(out)["robots"]
            said = [w for w in r1["warnings"] if re.match("failsafe: " + missing.said, w)]
            return (code, r1) if said else None

        assert wait(warned, 30.0), "no telemetry of the failsafe reached fleet status"
        code, r1 = warned()
        assert code == 1 and r1["state"] == "online" and r1["mode"] == "failsafe", r1
        assert r1[f"{part}_ok"] is False, r1
        code, out = status(capsys, config, "--loop-target-hz", "1")
        assert code == 1 and re.search(missing.said, out), out
        missing.plug_in()  # the agent opens it within a second and streams
        assert wait(lambda: samples(db) > 0, 20.0), "no frame was streamed"
    finally:
        agent.terminate()
        agent.wait(timeout=20)
        log.close()
        missing.mcu.stop()
        ingest.stop()
    lines = (robot_dir / "agent.log").read_text().splitlines()
    stops = [line for line in lines if re.search("failsafe STOP: " + missing.said, line)]
    assert len(stops) == 1, "\n".join(lines[-30:])  # one line per cause, not one per step
    assert any("failsafe over, driving again" in line for line in lines), "\n".join(lines[-30:])
