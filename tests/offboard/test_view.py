"""``cvarl view`` in headless Chromium: a robot's camera and its blobs reach the browser."""

import select
import signal
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest
from agent_rig import Rig
from child_signals import default_sigint
from headless_chromium import Chromium, find_chromium
from zenoh_helpers import free_port

from cvarl.shared.keys import Keys
from cvarl.shared.messages import decode
from cvarl.shared.snapshot import Snapshot

pytest.importorskip("rerun", reason="rerun-sdk missing: install cvarl's view extra")
pytest.importorskip("cvarl.sim.render")

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(240)]
KEYS = Keys()
#: The ball's marker in the view (offboard/view/scene.py BLOB_COLORS), as BGR.
BALL_MARKER_BGR = (255, 0, 255)


def _near(image, bgr, tolerance):
    return (np.abs(image.astype(int) - np.asarray(bgr)).max(axis=2) <= tolerance).sum()


def _url(view, timeout_s):
    """Return the viewer address ``cvarl view`` prints, reading its stdout at most so long."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([view.stdout], [], [], 0.5)
        if ready:
            line = view.stdout.readline()
            if not line:
                break
            if "open http" in line:
                return line.split("open ", 1)[1].strip()
    raise AssertionError(f"cvarl view printed no address (status {view.poll()})")


def _stop(view):
    if view.poll() is None:
        view.send_signal(signal.SIGINT)
        try:
            view.wait(timeout=15)
        except subprocess.TimeoutExpired:
            view.kill()
            view.wait(timeout=10)


def test_view_draws_the_robots_camera_and_its_ball_in_a_browser(tmp_path, keys, router, client):
    chromium = find_chromium()
    if chromium is None:
        pytest.skip("chromium not found: 'make chromium' installs it (Debian, as root)")
    snapshots = []
    sub = client.declare_subscriber(
        KEYS.snapshot("r1"), lambda s: snapshots.append(decode(s.payload.to_bytes(), Snapshot))
    )
    rig = Rig(tmp_path, keys, router[0], no_model="stop")  # still: the ball stays in view
    stop = threading.Event()

    def drive():
        while not stop.is_set():
            rig.agent.step()
            time.sleep(1 / 30)

    driver = threading.Thread(target=drive, daemon=True)
    driver.start()
    command = [sys.executable, "-m", "cvarl.shared.cli", "view", "--connect", router[0]]
    command += ["--web-port", str(free_port()), "--grpc-port", str(free_port())]
    command += ["--memory-mib", "64", "--seconds", "200"]
    view = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    try:
        url = _url(view, 60.0)
        deadline = time.monotonic() + 30.0
        while not snapshots and time.monotonic() < deadline:
            time.sleep(0.2)
        assert snapshots, "the robot published no snapshot"
        snap = snapshots[-1]
        assert snap.obs.objects["ball"].y is not None, "the ball is not in r1's view"
        frame = cv2.imdecode(np.frombuffer(snap.jpeg, np.uint8), cv2.IMREAD_COLOR)
        field = np.median(frame.reshape(-1, 3), axis=0)  # the floor fills most of it
        with Chromium(chromium, url, tmp_path / "profile") as browser:
            browser.attach()
            deadline = time.monotonic() + 90.0
            while True:
                shot = browser.screenshot()
                floor = _near(shot, field, 24) / shot[..., 0].size
                marker = _near(shot, BALL_MARKER_BGR, 60)
                if (floor > 0.03 and marker >= 20) or time.monotonic() > deadline:
                    break
                time.sleep(1.0)
        cv2.imwrite(str(tmp_path / "view.png"), shot)
        assert floor > 0.03, f"the camera frame is not drawn ({floor:.1%} of the page)"
        assert marker >= 20, f"the ball's marker is not drawn ({marker} px)"
    finally:
        stop.set()
        driver.join(timeout=10)
        _stop(view)
        sub.undeclare()
        rig.close()
    assert view.returncode == 130  # Ctrl-C: "interrupted", no traceback
