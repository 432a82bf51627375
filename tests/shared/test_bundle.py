import dataclasses

import msgpack
import numpy as np
import pytest
from bundle_factory import random_bundle, random_estimator

from cvarl.shared.bundle import (
    MAX_BUNDLE_BYTES,
    Estimator,
    bundle_sha256,
    decode_bundle,
    encode_bundle,
    generate_keypair,
    load_private_key,
    load_public_key,
    read_bundle,
    save_private_key,
    save_public_key,
    sign_bundle,
    verify_bundle,
    write_bundle,
)
from cvarl.shared.errors import BundleError


@pytest.fixture(scope="module")
def keys():
    return generate_keypair()


def test_round_trip_signed_bundle(keys, tmp_path):
    private, public = keys
    bundle = random_bundle(key=private)
    data = encode_bundle(bundle)
    back = decode_bundle(data)
    assert back == bundle
    assert encode_bundle(back) == data
    np.testing.assert_array_equal(back.q_table, bundle.q_table)
    assert back.objects[0] == bundle.objects[0]
    assert back.actions == bundle.actions and back.metrics == bundle.metrics
    verify_bundle(back, public, robot="r1")
    write_bundle(tmp_path / "m.bundle", bundle)
    assert read_bundle(tmp_path / "m.bundle") == bundle


def test_arrays_are_documented_maps(keys):
    raw = msgpack.unpackb(encode_bundle(random_bundle(key=keys[0])))
    assert raw["q_table"]["dtype"] == "<f8"
    assert raw["q_table"]["shape"] == [11 * 5, 7]
    assert raw["format"] == 2 and len(raw["signature"]) == 64
    assert raw["policy"] == {"kind": "tabular", "hold_cap_steps": 1}
    assert raw["sha256"] == bundle_sha256(decode_bundle(encode_bundle(random_bundle(key=keys[0]))))


def test_nested_list_arrays_decode(keys):
    raw = msgpack.unpackb(encode_bundle(random_bundle(key=keys[0])))
    raw["q_table"] = np.frombuffer(raw["q_table"]["data"]).reshape(55, 7).tolist()
    back = decode_bundle(msgpack.packb(raw))
    verify_bundle(back, keys[1], robot="r1")  # same content, same digest


def tamper(data, **changes):
    raw = msgpack.unpackb(data)
    raw.update(changes)
    return msgpack.packb(raw)


def test_verify_reasons(keys):
    private, public = keys
    good = random_bundle(key=private)
    other_private, _ = generate_keypair()
    bad_q = np.array(good.q_table)
    bad_q[0, 0] += 1
    cases = [
        (random_bundle(), "absent signature"),
        (decode_bundle(tamper(encode_bundle(good), task="pass")), "bad sha256"),
        (dataclasses.replace(good, q_table=bad_q), "bad sha256"),
        (random_bundle(key=other_private), "bad signature"),
        (random_bundle(key=private, robot="r2"), "wrong robot"),
        (random_bundle(key=private, q_table=np.zeros((54, 7))), "wrong shape"),
        (random_bundle(key=private, q_table=np.zeros((55, 6))), "wrong shape"),
    ]
    for bundle, reason in cases:
        with pytest.raises(BundleError, match=reason):
            verify_bundle(bundle, public, robot="r1")
    verify_bundle(random_bundle(key=private, robot="r2"), public, robot=None)


def test_signature_pins_version(keys):
    private, public = keys
    good = random_bundle(key=private, version=3)
    forged = dataclasses.replace(good, version=4)
    forged = dataclasses.replace(forged, sha256=bundle_sha256(forged))
    with pytest.raises(BundleError, match="bad signature"):
        verify_bundle(forged, public, robot="r1")


@pytest.mark.parametrize(
    "changes,message",
    [
        ({"U_n": np.zeros((2, 7))}, "U_n: expected shape"),
        ({"p_mean": np.zeros(3)}, "p_mean: expected shape"),
        ({"edges": np.array([[1.0, -1.0], [0.0, 1.0]])}, "strictly increasing"),
        ({"edges": np.zeros((1, 2))}, "edges: expected shape"),
        ({"U_n": np.full((2, 8), np.nan)}, "finite"),
        ({"q": 3}, "features"),
        ({"kind": "cat"}, "kind"),
        ({"l": 0}, "l: expected an int >= 1"),
        ({"visibility_values": 3}, "visibility_values"),
    ],
)
def test_estimator_validation(changes, message):
    est = random_estimator("ball")
    with pytest.raises(BundleError, match=message):
        dataclasses.replace(est, **changes)


def test_decode_rejects_garbage(keys):
    data = encode_bundle(random_bundle(key=keys[0]))
    with pytest.raises(BundleError, match="not msgpack"):
        decode_bundle(b"\xc1")
    with pytest.raises(BundleError, match=f"too large: {MAX_BUNDLE_BYTES + 1} bytes"):
        decode_bundle(data + bytes(MAX_BUNDLE_BYTES + 1 - len(data)))
    with pytest.raises(BundleError, match="expected a msgpack map"):
        decode_bundle(msgpack.packb([1, 2]))
    raw = msgpack.unpackb(data)
    del raw["q_table"]
    with pytest.raises(BundleError, match="missing field"):
        decode_bundle(msgpack.packb(raw))
    with pytest.raises(BundleError, match="format"):
        decode_bundle(tamper(data, format=3))
    raw = msgpack.unpackb(data)
    raw["q_table"]["shape"] = [56, 7]
    with pytest.raises(BundleError, match="bytes"):
        decode_bundle(msgpack.packb(raw))
    raw = msgpack.unpackb(data)
    raw["objects"][0]["U_n"]["shape"] = [4, 4]
    with pytest.raises(BundleError, match="U_n: expected shape"):
        decode_bundle(msgpack.packb(raw))
    with pytest.raises(BundleError, match="version"):
        decode_bundle(tamper(data, version=0))


def test_pem_round_trip(tmp_path, keys):
    private, public = keys
    save_private_key(tmp_path / "k.pem", private)
    save_public_key(tmp_path / "k.pub", public)
    assert (tmp_path / "k.pem").stat().st_mode & 0o077 == 0
    bundle = sign_bundle(random_bundle(), load_private_key(tmp_path / "k.pem"))
    verify_bundle(bundle, load_public_key(tmp_path / "k.pub"), robot="r1")
    with pytest.raises(BundleError, match="public key"):
        load_public_key(tmp_path / "k.pem")


def test_estimator_is_immutable():
    est = random_estimator("ball")
    with pytest.raises(ValueError):
        est.U_n[0, 0] = 1.0
    assert isinstance(est, Estimator) and est.bins == 3 and est.cardinality == 11


def _deep(depth):
    value = 0.0
    for _ in range(depth):
        value = [value]
    return value


def _with_q(data, q_table):
    raw = msgpack.unpackb(data)
    raw["q_table"] = q_table
    return msgpack.packb(raw, use_bin_type=True)


# Cases the fuzz suite (tests/fuzz/test_fuzz_bundle.py) found raising a bare ValueError or
# TypeError (a crash of the robot's model thread) or decoding what cannot run.
@pytest.mark.parametrize(
    "q_table,error",
    [
        (_deep(100), "nested lists of numbers"),  # numpy: more than 64 dimensions
        ([[0.0, 1.0], [0.0]], "nested lists of numbers"),  # ragged
        ([["x", "y"]], "nested lists of numbers"),
        ({"data": b"", "dtype": "<f8", "shape": [0, 2**63]}, "bad shape"),
        ({"data": b"\0" * 8, "dtype": "<f8", "shape": [1, 1, 1]}, "bad shape"),
        ({"data": b"\0" * 8, "dtype": "<f8", "shape": [10**12, 7]}, "needs 56000000000000 bytes"),
    ],
)
def test_decode_refuses_bad_arrays_with_a_bundle_error(keys, q_table, error):
    data = encode_bundle(random_bundle(key=keys[0]))
    with pytest.raises(BundleError, match=error):
        decode_bundle(_with_q(data, q_table))


@pytest.mark.parametrize(
    "changes,error",
    [
        ({"kind": ["ball"]}, "kind: expected one of"),  # was an unhashable-type TypeError
        ({"object": _deep(2000)}, r"object: expected a non-empty string, got \[\["),
        ({"l": 2**63}, "l: expected an int >= 1 \\(64-bit\\)"),
        ({"visibility_values": True}, "visibility_values: expected 2"),
    ],
)
def test_estimator_refuses_foreign_values_with_their_field(changes, error):
    with pytest.raises(BundleError, match=error) as caught:
        dataclasses.replace(random_estimator("ball"), **changes)
    assert len(str(caught.value)) < 300


def test_bundle_refuses_estimators_of_other_than_two_inputs_and_odd_formats(keys):
    est = random_estimator("ball")
    wide = Estimator(
        **{f.name: getattr(est, f.name) for f in dataclasses.fields(est)}
        | {"m": 3, "U_n": np.zeros((2, 10)), "p_mean": np.zeros(10)}
    )
    with pytest.raises(BundleError, match="m: expected 2 inputs"):
        random_bundle(objects=(wide,))
    data = encode_bundle(random_bundle(key=keys[0]))
    with pytest.raises(BundleError, match="format True"):
        decode_bundle(tamper(data, format=True))
    with pytest.raises(BundleError, match="version: expected an int >= 1 \\(64-bit\\)"):
        decode_bundle(tamper(data, version=2**63))
