import contextlib
import dataclasses
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from message_factory import obs_action, telemetry

from cvarl.shared.errors import SchemaError
from cvarl.shared.keys import Keys
from cvarl.shared.messages import (
    Ack,
    ModelQuery,
    ModelReply,
    ObjectFeatures,
    ObsAction,
    RefereeEvent,
    Telemetry,
    decode,
    encode,
    mark_resend,
)


def obs(**changes):
    return obs_action(**changes)


TELEMETRY = telemetry()

MESSAGES = [
    obs(),
    obs(reward=1.0, event="goal", state=None),
    obs(restart=True),
    TELEMETRY,
    Ack(robot="r1", boot="b0", seq=7),
    ModelQuery(op="status"),
    ModelQuery(op="push", bundle=b"\x00\x01"),
    ModelQuery(op="rollback", version=2),
    ModelReply(
        robot="r1", op="push", ok=False, reason="bad sha256", active_version=2, versions=(1, 2)
    ),
]


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip(message):
    data = encode(message)
    raw = msgpack.unpackb(data)
    assert raw["v"] == 1 and raw["type"] == message.TYPE
    assert decode(data, type(message)) == message


def test_obs_wire_layout_is_documented():
    raw = msgpack.unpackb(encode(obs()))
    assert raw["objects"] == {
        "ball": {"kind": "ball", "y": [320.5, 240.0]},
        "goal": {"kind": "goal", "y": None},
    }
    assert raw["u"] == [1.0, 1.0] and raw["seq"] == 41


#: An ObsAction as encoded before ``restart`` existed (docs/WIRE.md §4's example).
BEFORE_RESTART = msgpack.packb(
    {
        "v": 1, "type": "obs", "robot": "r1", "boot": "5f0c9a1e2b3d4c5e", "seq": 41,
        "t_s": 1712.25, "action": 1, "u": [1.0, 1.0], "mode": "greedy", "model_version": 3,
        "state": 17, "objects": {"ball": {"kind": "ball", "y": [320.5, 240.1]},
                                 "goal": {"kind": "goal", "y": None}},
        "reward": None, "event": None, "resend": False,
    }
)  # fmt: skip


def test_restart_is_sent_only_when_true_so_other_records_keep_their_bytes():
    message = decode(BEFORE_RESTART, ObsAction)
    assert message.restart is False
    assert encode(message) == BEFORE_RESTART
    flagged = msgpack.unpackb(encode(dataclasses.replace(message, restart=True)))
    assert flagged == {**msgpack.unpackb(BEFORE_RESTART), "restart": True}
    assert decode(mark_resend(encode(dataclasses.replace(message, restart=True))), ObsAction) == (
        dataclasses.replace(message, restart=True, resend=True)
    )
    with pytest.raises(SchemaError, match=r"ObsAction.restart: expected a bool"):
        decode(msgpack.packb({**msgpack.unpackb(BEFORE_RESTART), "restart": 1}), ObsAction)


def test_features_array_round_trip():
    y = np.array([1.0, np.nan])
    assert ObjectFeatures.from_array("ball", y).y is None
    feats = obs().features()
    np.testing.assert_array_equal(feats["ball"], [320.5, 240.0])
    assert np.isnan(feats["goal"]).all() and feats["goal"].shape == (8,)


def wire(message, **changes):
    raw = msgpack.unpackb(encode(message))
    raw.update(changes)
    return msgpack.packb(raw)


@pytest.mark.parametrize(
    "data,message",
    [
        (wire(obs(), v=2), "unknown schema version 2"),
        (wire(obs(), v=None), "unknown schema version"),
        (wire(obs(), type="ack"), "expected type 'obs'"),
        (wire(obs(), seq="1"), "seq: expected an int"),
        (wire(obs(), seq=True), "seq: expected an int"),
        (wire(obs(), seq=-1), ">= 0"),
        (wire(obs(), t_s=math.nan), "t_s: expected a finite number"),
        (wire(obs(), t_s=math.inf), "finite"),
        (wire(obs(), u=[1.0]), r"u: expected \[v, phi\]"),
        (wire(obs(), objects={"ball": {"kind": "ball", "y": [1.0]}}), "expected 2 numbers"),
        (wire(obs(), objects={"ball": {"kind": "ball", "y": [1.0, math.nan]}}), "finite"),
        (wire(obs(), objects={"ball": {"kind": "cat", "y": None}}), "kind"),
        (wire(obs(), objects=[1]), "objects: expected a map"),
        (wire(TELEMETRY, camera_ok=1), "camera_ok: expected a bool"),
        (wire(ModelQuery(op="status"), op="delete"), "op: expected one of"),
        (wire(ModelQuery(op="status"), op="push"), "needs a bundle"),
        (
            wire(
                ModelReply(robot="r", op="status", ok=True, reason="", active_version=None),
                versions=[0],
            ),
            "versions",
        ),
        (b"\xc1\xc1", "not msgpack"),
        (msgpack.packb([1, 2]), "expected a msgpack map"),
    ],
)
def test_decode_rejects(data, message):
    try:
        tag = msgpack.unpackb(data).get("type")
    except Exception:
        tag = None
    cls = {c.TYPE: c for c in (Telemetry, ModelQuery, ModelReply)}.get(tag, ObsAction)
    with pytest.raises(SchemaError, match=message):
        decode(data, cls)


@pytest.mark.parametrize("data", [b"\xc1", b"", b"\x92\x01", b"\x81"])
def test_a_payload_not_msgpack_is_refused_saying_what_was_expected_and_got(data):
    # b"\xc1" (a byte msgpack never uses) made msgpack raise with no text: the reason
    # ended in "payload is not msgpack: ".
    refusal = _refusal(data)
    assert refusal.category == "not_msgpack"
    text = str(refusal)
    assert "payload is not msgpack (" in text and "()" not in text, text
    assert text.endswith(f"expected one msgpack map (docs/WIRE.md §3), got {len(data)} bytes "
                         f"starting {data!r}"), text  # fmt: skip


def test_missing_field():
    raw = msgpack.unpackb(encode(obs()))
    del raw["boot"]
    with pytest.raises(SchemaError, match="missing field 'boot'"):
        decode(msgpack.packb(raw), ObsAction)
    raw = msgpack.unpackb(encode(obs()))
    del raw["reward"]  # optional fields may be absent
    assert decode(msgpack.packb(raw), ObsAction).reward is None


def _refusal(data: bytes) -> SchemaError:
    with pytest.raises(SchemaError) as info:
        decode(data, ObsAction)
    return info.value


def test_a_refusal_names_its_category_apart_from_its_wording():
    raw = msgpack.unpackb(encode(obs()))
    assert _refusal(b"\xc1").category == "not_msgpack"
    assert _refusal(msgpack.packb({**raw, "v": 9})).category == "unknown_version"
    assert _refusal(msgpack.packb({k: v for k, v in raw.items() if k != "seq"})).category == (
        "missing_field"
    )
    assert _refusal(msgpack.packb({**raw, "t_s": float("inf")})).category == "not_finite"
    # The reason quotes the bad value; a boot id that reads "too large" or "missing field"
    # is still only an invalid boot (the counter was once chosen by searching the text).
    for boot in ("too large", "missing field", "not msgpack"):
        refusal = _refusal(msgpack.packb({**raw, "boot": boot}))
        assert boot in str(refusal) and refusal.category == "invalid"


def test_an_int_wider_than_64_bits_is_refused_in_a_float_field_too(tmp_path):
    # Found by the ingest fuzzer: t_s, reward, u or y = 2**64 as a msgpack int passed as
    # finite numbers, then killed the trainer's batch insert (SQLite refuses such an int).
    raw = msgpack.unpackb(encode(obs()))
    wide = [
        {**raw, "t_s": 2**64 - 1},
        {**raw, "reward": 2**63},
        {**raw, "u": [2**63, 0.0]},
        {**raw, "objects": {"ball": {"kind": "ball", "y": [2**64 - 1, 1.0]}}},
    ]
    for payload in wide:
        with pytest.raises(SchemaError, match="int wider than 64 bits"):
            decode(msgpack.packb(payload), ObsAction)
    assert decode(msgpack.packb({**raw, "t_s": 2**63 - 1}), ObsAction).t_s == 2**63 - 1


def test_construction_validates_too():
    with pytest.raises(SchemaError, match="finite"):
        obs(t_s=float("nan"))


@given(st.binary(max_size=200))
def test_arbitrary_bytes_never_crash(data):
    for cls in (ObsAction, Telemetry, Ack, ModelQuery, ModelReply):
        with contextlib.suppress(SchemaError):
            decode(data, cls)


def test_keys():
    keys = Keys()
    assert keys.obs("r1") == "cvarl/robot/r1/obs"
    assert keys.telemetry("r1") == "cvarl/robot/r1/telemetry"
    assert keys.alive("r1") == "cvarl/robot/r1/alive"
    assert keys.model("r1") == "cvarl/robot/r1/model"
    assert keys.ack("r1") == "cvarl/trainer/ack/r1"
    assert Keys(prefix="lab/x").all_obs() == "lab/x/robot/*/obs"
    assert keys.robot_of("cvarl/robot/r7/obs") == "r7"
    for bad in ("", "a/b", "r*", "r$"):
        with pytest.raises(ValueError, match="key chunk"):
            keys.obs(bad)
    with pytest.raises(ValueError, match="prefix"):
        Keys(prefix="a//b")
    with pytest.raises(ValueError, match="starting with"):
        keys.robot_of("other/robot/r1/obs")


def _deep(depth):
    value = None
    for _ in range(depth):
        value = [value]
    return value


REFEREE = RefereeEvent(robot="r1", event="goal", reward=1.0, reset=True, t_s=2.0)


# Cases the fuzz suite (tests/fuzz/test_fuzz_zenoh.py) found accepted or mis-worded.
@pytest.mark.parametrize(
    "message,changes,error",
    [
        (obs(), {"seq": 2**63}, "seq: expected a signed 64-bit int"),  # killed the ingest
        (obs(), {"v": True}, "unknown schema version True"),
        (obs(), {"v": 1.0}, "unknown schema version 1.0"),
        (obs(), {"objects": {"ball": {"kind": ["ball"], "y": None}}}, r"kind: expected one of"),
        (obs(), {"objects": {"": {"kind": "ball", "y": None}}}, "objects: an object name is empty"),
        (obs(), {"boot": "a/b"}, "boot: expected 1 to 64 letters"),
        (obs(), {"boot": "x" * 65}, "boot: expected 1 to 64 letters"),
        (obs(), {"action": 7}, r"action: expected an index 0..6"),
        (obs(), {"state": -1}, "state: expected >= 0"),
        (obs(), {"mode": "dance"}, "mode: expected one of"),
        (obs(), {"event": "x" * 70_000}, "event: expected one of"),
        (obs(), {"u": _deep(600)}, r"u: expected \[v, phi\], got \(\[\[\[...\]\]\],\)"),
        (TELEMETRY, {"frames": -1}, "frames: expected >= 0"),
        (TELEMETRY, {"loop_hz": -30.0}, "loop_hz: expected >= 0"),
        (TELEMETRY, {"mode": "x"}, "mode: expected one of"),
        (TELEMETRY, {"spool_first_seq": -1}, "spool_first_seq: expected >= 0"),
        (TELEMETRY, {"model_version": 2**64 - 1}, "signed 64-bit"),
        (Ack(robot="r1", boot="b0", seq=7), {"boot": ""}, "boot: expected 1 to 64"),
        (Ack(robot="r1", boot="b0", seq=7), {"seq": 2**63}, "signed 64-bit"),
        (ModelQuery(op="status"), {"version": 0}, "version: expected >= 1"),
        (MESSAGES[-1], {"active_version": 0}, "active_version: expected >= 1"),
        (MESSAGES[-1], {"op": "delete"}, "op: expected one of"),
        (REFEREE, {"reward": 1e308}, "reward: expected -1000000.0 .. 1000000.0"),
        (REFEREE, {"event": "x" * 70_000}, r"event: expected one of .*\.\.\."),
    ],
)
def test_decode_refuses_with_the_field_named(message, changes, error):
    with pytest.raises(SchemaError, match=error) as caught:
        decode(wire(message, **changes), type(message))
    assert len(str(caught.value)) < 300  # a received value is quoted short


def test_referee_event_round_trips():
    assert decode(encode(REFEREE), RefereeEvent) == REFEREE


@pytest.mark.parametrize("name", ["seq", "action", "model_version"])
def test_a_negative_counter_is_refused_by_its_own_name_and_value_alone(name):
    # The fuzzer drew model_version = -2**63 beside a valid seq and action: the reason
    # named all three, so its oracle could not tell which one was wrong.
    raw = msgpack.unpackb(encode(obs()))
    raw[name] = -(2**63)
    reason = str(_refusal(msgpack.packb(raw)))
    assert reason == f"ObsAction.{name}: expected >= 0, got {-(2**63)}"
