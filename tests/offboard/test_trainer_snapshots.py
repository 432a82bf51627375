"""The trainer keeps the robots' camera snapshots and exports them as Foxglove images."""

import base64
import json
import time

import cv2
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from trainer_helpers import obs
from zenoh_helpers import zconf

from cvarl.offboard.trainer.export import export_mcap
from cvarl.offboard.trainer.snapshots import SnapshotRecorder, SnapshotsConfig, SnapshotStore
from cvarl.offboard.trainer.store import Store
from cvarl.shared.cli import main
from cvarl.shared.errors import ConfigError
from cvarl.shared.keys import Keys
from cvarl.shared.messages import encode
from cvarl.shared.snapshot import Snapshot

KEYS = Keys()


def _snapshot(seq, robot="r1"):
    frame = np.full((24, 32, 3), seq * 20 % 255, np.uint8)
    jpeg = cv2.imencode(".jpg", frame)[1].tobytes()
    return Snapshot(
        robot=robot, obs=obs(seq, robot=robot), jpeg=jpeg, width_px=32, height_px=24, scale=0.05
    )


def _wait(condition, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.02)
    return condition()


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_recorder_keeps_each_robots_newest_and_refuses_one_on_another_robots_key(
    tmp_path, router, client
):
    path = tmp_path / "snapshots.db"
    recorder = SnapshotRecorder(client, path, keep_per_robot=5, keys=KEYS).start()
    try:
        with zenoh.open(zconf("client", connect=[router[0]])) as robot:
            for key, snap in [
                *((KEYS.snapshot("r1"), _snapshot(q)) for q in range(7)),
                *((KEYS.snapshot("r2"), _snapshot(q, "r2")) for q in range(2)),
                (KEYS.snapshot("r2"), _snapshot(99)),  # r1's snapshot on r2's key
            ]:
                robot.put(key, encode(snap))
                time.sleep(0.01)
            assert _wait(lambda: recorder.stored + recorder.refused == 10, 10.0)
    finally:
        recorder.stop()
    assert (recorder.stored, recorder.refused) == (9, 1)
    store = SnapshotStore(path, keep_per_robot=5).open()
    try:
        assert [row.seq for row in store.rows("r1")] == [2, 3, 4, 5, 6]
        assert [row.seq for row in store.rows("r2")] == [0, 1]
        row = next(store.rows("r1"))
        assert row.jpeg == _snapshot(2).jpeg and (row.width_px, row.height_px) == (32, 24)
    finally:
        store.close()


def test_mcap_export_carries_the_snapshots_as_foxglove_compressed_images(tmp_path):
    snapshots = SnapshotStore(tmp_path / "snapshots.db", keep_per_robot=10).open()
    for q in range(3):
        snapshots.add(_snapshot(q), received_s=1000.0 + q)
    snapshots.commit()
    path = tmp_path / "r1.mcap"
    with Store(tmp_path / "t.db") as store:
        store.insert_batch([obs(q) for q in range(20)])
        written = export_mcap(store, "r1", path, object_name=None, snapshots=snapshots.rows("r1"))
    snapshots.close()
    assert written == (20, 3)
    with open(path, "rb") as f:
        images = [
            (schema, channel, message)
            for schema, channel, message in make_reader(f).iter_messages()
            if channel.topic == "/cvarl/r1/camera"
        ]
    assert len(images) == 3
    schema, channel, message = images[1]
    assert schema.name == "foxglove.CompressedImage" and schema.encoding == "jsonschema"
    assert json.loads(schema.data)["properties"]["data"]["contentEncoding"] == "base64"
    assert channel.message_encoding == "json" and message.log_time == 1001 * 10**9
    body = json.loads(message.data)
    assert body["format"] == "jpeg" and body["frame_id"] == "r1/camera"
    assert body["timestamp"] == {"sec": 1001, "nsec": 0}
    assert base64.b64decode(body["data"]) == _snapshot(1).jpeg


def test_data_export_finds_the_snapshots_beside_the_store(tmp_path, capsys):
    config = tmp_path / "trainer.toml"
    config.write_text(f'[store]\npath = "{tmp_path / "t.db"}"\n')
    with Store(tmp_path / "t.db") as store:
        store.insert_batch([obs(q) for q in range(5)])
    out = tmp_path / "r1.mcap"
    args = ["data", "export", "--robot", "r1", "--format", "mcap", "--out", str(out)]
    assert main([*args, "--config", str(config)]) == 0
    assert "5 samples and 0 camera snapshots" in capsys.readouterr().out
    snapshots = SnapshotStore(tmp_path / "snapshots.db", keep_per_robot=10).open()
    snapshots.add(_snapshot(0), received_s=5.0)
    snapshots.close()
    assert main([*args, "--config", str(config)]) == 0
    assert "5 samples and 1 camera snapshots" in capsys.readouterr().out


def test_snapshots_config_refuses_a_negative_count():
    with pytest.raises(ConfigError, match=r"snapshots.keep_per_robot: expected an int >= 0"):
        SnapshotsConfig(keep_per_robot=-1)
