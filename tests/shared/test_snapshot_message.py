"""The Snapshot message: round trip and refusals (docs/WIRE.md §12)."""

import dataclasses

import cv2
import msgpack
import numpy as np
import pytest
from message_factory import obs_action

from cvarl.shared.errors import SchemaError
from cvarl.shared.messages import decode, encode
from cvarl.shared.snapshot import Snapshot

OBS = obs_action(7)
JPEG = cv2.imencode(".jpg", np.zeros((24, 32, 3), np.uint8))[1].tobytes()
SNAP = Snapshot(
    robot="r1",
    obs=OBS,
    jpeg=JPEG,
    width_px=32,
    height_px=24,
    scale=0.05,
    q=(0.0, 1.5, -2.0, 0.0, 0.0, 0.0, 0.25),
    mu={"ball": (0.5, -1.25), "goal": None},
)


def test_round_trip():
    assert decode(encode(SNAP), Snapshot) == SNAP
    bare = dataclasses.replace(SNAP, q=None, mu={})
    assert decode(encode(bare), Snapshot) == bare


def _wire(**changes):
    raw = msgpack.unpackb(encode(SNAP), raw=False)
    raw.update(changes)
    return msgpack.packb(raw, use_bin_type=True)


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        (_wire(jpeg=b"\x89PNG"), r"Snapshot.jpeg: expected a JPEG .* got 4 bytes starting 8950"),
        (_wire(scale=0.0), r"Snapshot.scale: expected 0 < scale <= 1, got 0.0"),
        (_wire(width_px=0), r"Snapshot.width_px: expected 1 .. 4096, got 0"),
        (_wire(q=[1.0, 2.0]), r"Snapshot.q: expected 7 numbers, got 2"),
        (_wire(mu={"ball": [float("nan")]}), r"Snapshot.mu\['ball'\]: expected finite"),
        (_wire(robot="r2"), r"Snapshot.obs.robot: expected the snapshot's robot 'r2', got 'r1'"),
        (_wire(obs=None), r"Snapshot.obs: expected a map of ObsAction fields"),
        (_wire(obs={"robot": "r1"}), r"ObsAction: missing field 'objects'"),
    ],
)
def test_refusals_name_the_field(payload, match):
    with pytest.raises(SchemaError, match=match):
        decode(payload, Snapshot)
