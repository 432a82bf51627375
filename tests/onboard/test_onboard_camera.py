import threading
import time

import cv2
import numpy as np
import pytest

from cvarl.onboard.camera import (
    CameraError,
    FolderCamera,
    FrameGrabber,
    OpenCVCamera,
    SourceCamera,
    StallDetector,
    open_camera,
)
from cvarl.onboard.config import CameraConfig


def frames(n, size=(320, 240)):
    out = []
    for i in range(n):
        img = np.zeros((size[1], size[0], 3), np.uint8)
        img[:, :, 2] = 40 * i
        out.append(img)
    return out


def test_folder_camera_loops_in_name_order_and_resizes(tmp_path):
    for i, img in enumerate(frames(3)):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), img)
    (tmp_path / "notes.txt").write_text("ignored")
    config = CameraConfig(source=str(tmp_path), width_px=64, height_px=48)
    camera = open_camera(config)
    assert isinstance(camera, FolderCamera)
    with pytest.raises(CameraError, match="closed"):
        camera.read()
    with camera:
        reds = []
        for _ in range(4):
            frame, t_s = camera.read()
            assert frame.shape == (48, 64, 3) and t_s > 0
            reds.append(int(frame[0, 0, 2]))
    assert reds == [0, 40, 80, 0]


def test_empty_folder_and_missing_device(tmp_path):
    with pytest.raises(CameraError, match=r"no \.png"):
        FolderCamera(CameraConfig(source=str(tmp_path))).open()
    with pytest.raises(CameraError, match="cannot open"):
        OpenCVCamera(CameraConfig(source=str(tmp_path / "missing.avi"))).open()


def test_video_file_camera(tmp_path):
    path = str(tmp_path / "clip.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG")
    for img in frames(5):
        writer.write(img)
    writer.release()
    with OpenCVCamera(CameraConfig(source=path, width_px=320, height_px=240)) as camera:
        for _ in range(5):
            assert camera.read()[0].shape == (240, 320, 3)
        with pytest.raises(CameraError, match="no frame"):
            camera.read()


class Source:
    def __init__(self):
        self.gate = threading.Event()
        self.gate.set()
        self.n = 0

    def read(self):
        self.gate.wait()
        self.n += 1
        time.sleep(0.005)
        return frames(1)[0], float(self.n)


def test_grabber_times_out_when_the_source_hangs():
    source = Source()
    camera = SourceCamera(source, CameraConfig(width_px=320, height_px=240)).open()
    grabber = FrameGrabber(camera).start()
    try:
        first = grabber.next(1.0)
        assert first is not None and first[0].shape == (240, 320, 3)
        source.gate.clear()
        time.sleep(0.05)
        grabber.next(0.2)  # the frame in flight, if any
        start = time.monotonic()
        assert grabber.next(0.3) is None
        assert 0.25 < time.monotonic() - start < 1.0
        source.gate.set()
        assert grabber.next(1.0) is not None
    finally:
        source.gate.set()
        grabber.stop()


def test_stall_detector():
    stall = StallDetector(500)
    assert stall.stalled(0.0)
    stall.start(10.0)
    assert not stall.stalled(10.4) and stall.stalled(10.6)
    stall.frame(10.6)
    assert not stall.stalled(11.0) and stall.gap_s(11.0) == pytest.approx(0.4)


def test_recorded_sources_play_at_the_configured_rate(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), frames(1)[0])
    with FolderCamera(CameraConfig(source=str(tmp_path), fps=50.0)) as camera:
        start = time.monotonic()
        for _ in range(11):
            camera.read()
        assert 0.18 < time.monotonic() - start < 0.6  # 10 periods of 20 ms
