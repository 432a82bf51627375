"""Only the trainer's signed, newer bundles install: pushes through the real agent's queryable.

The robot is the real onboard agent (tests/agent_rig.py: Stream, ModelManager, the control
loop, an emulated MCU) on a router on loopback; the trainer's side is its FleetClient,
which sends what ``cvarl model push`` sends: a get on ``cvarl/robot/r1/model`` carrying a
ModelQuery (docs/WIRE.md, "Model queries"). Every refused push must name its reason, leave
the model folder (bundles and active.json) byte for byte as it was, and leave the agent
acting on the version it had. An older version comes back only by an explicit rollback to
an installed one.
"""

import dataclasses
import hashlib
import zlib

import msgpack
import numpy as np
import pytest
import zenoh
from agent_rig import Rig
from bundle_factory import random_bundle
from reliability import SCALES, record
from zenoh_helpers import free_port, wait_token, zconf

from cvarl.offboard.trainer.remote import FleetClient
from cvarl.shared.bundle import bundle_sha256, encode_bundle, generate_keypair
from cvarl.shared.keys import Keys
from cvarl.shared.messages import ModelQuery

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]

PROMISE = "a bad model bundle is refused with its reason and installs nothing"


@pytest.fixture(scope="module")
def robot(tmp_path_factory, keys):
    """The agent r1 with v1 and v2 installed (v2 active), and the trainer's client."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zconf("router", listen=[endpoint])):
        rig = Rig(tmp_path_factory.mktemp("robot"), keys, endpoint)
        try:
            with zenoh.open(zconf("client", connect=[endpoint])) as session:
                client = FleetClient(session=session, keys=Keys(), timeout_s=5.0)
                # The robot's token follows its model queryable: a push before it is seen
                # can reach the router first and end with no reply.
                assert wait_token(session, Keys().alive("r1"), 5.0)
                for version in (1, 2):
                    assert push(client, signed(keys, version)).ok
                yield rig, client
        finally:
            rig.close()


def push(client, data):
    return client.query("r1", ModelQuery(op="push", bundle=data))


def signed(keys, version, **kw):
    kw.setdefault("seed", version)
    return encode_bundle(random_bundle(key=keys[0], version=version, **kw))


def flip(data, start, end, rng, mask_max=255):
    """``data`` with one byte in ``data[start:end]`` changed (XOR with 1..``mask_max``)."""
    at = int(rng.integers(start, end))
    out = bytearray(data)
    out[at] ^= int(rng.integers(1, mask_max + 1))
    return bytes(out)


def span(data, part):
    """Where ``part`` sits in ``data`` (it must occur once)."""
    at = data.find(part)
    assert at >= 0 and data.find(part, at + 1) < 0, "the part is not unique in the bundle"
    return at, at + len(part)


def payload_flipped(keys, version, rng):
    """A byte of the Q-table's or an estimator's float data changed; nothing re-signed."""
    bundle = random_bundle(key=keys[0], version=version, seed=version)
    data = encode_bundle(bundle)
    array = [bundle.q_table, *(est.U_n for est in bundle.objects)][int(rng.integers(0, 3))]
    return flip(data, *span(data, np.ascontiguousarray(array, "<f8").tobytes()), rng)


def digest_flipped(keys, version, rng):
    """A byte of the signed manifest's sha256 changed (kept ASCII: the digest is text)."""
    bundle = random_bundle(key=keys[0], version=version, seed=version)
    data = encode_bundle(bundle)
    return flip(data, *span(data, bundle.sha256.encode()), rng, mask_max=127)


def signature_flipped(keys, version, rng):
    """A byte of the Ed25519 signature changed."""
    bundle = random_bundle(key=keys[0], version=version, seed=version)
    data = encode_bundle(bundle)
    return flip(data, *span(data, bundle.signature), rng)


def rehashed(keys, version, rng):
    """The Q-table changed and the sha256 recomputed to match it, the old signature kept."""
    bundle = random_bundle(key=keys[0], version=version, seed=version)
    raw = msgpack.unpackb(encode_bundle(bundle))
    q = bundle.q_table.copy()
    q[int(rng.integers(0, q.shape[0])), int(rng.integers(0, q.shape[1]))] += 1.0
    raw["q_table"]["data"] = np.ascontiguousarray(q, "<f8").tobytes()
    raw["sha256"] = bundle_sha256(dataclasses.replace(bundle, q_table=q))
    return msgpack.packb(raw, use_bin_type=True)


#: kind -> (how to make the n-th bundle of that kind, the reasons the robot may give).
#: ``version`` is above every version installed, so only the defect can refuse it. A
#: flipped float byte may make the number NaN or infinite, refused before the digest.
KINDS = {
    "unsigned": (
        lambda k, v, rng: encode_bundle(random_bundle(version=v)),
        ("absent signature",),
    ),
    "payload byte flipped": (payload_flipped, ("bad sha256", "expected finite numbers")),
    "manifest sha256 byte flipped": (digest_flipped, ("bad sha256",)),
    "signature byte flipped": (signature_flipped, ("bad signature",)),
    "payload changed, sha256 recomputed": (rehashed, ("bad signature",)),
    "signed by another key": (
        lambda k, v, rng: signed((generate_keypair()[0], None), v),
        ("bad signature",),
    ),
    "another robot's bundle": (lambda k, v, rng: signed(k, v, robot="r2"), ("wrong robot",)),
}


def snapshot(rig):
    """Name -> sha256 of every file in the model folder, and the agent's active version."""
    folder = rig.models.store.directory
    files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}
    return files, rig.models.active_version, rig.agent.step().model_version


def refuse_all(rig, client, bundles, reasons):
    """Push each bundle; return (refused naming one of ``reasons``, other replies, changes)."""
    before = snapshot(rig)
    refused, wrong, changed = 0, [], 0
    for data in bundles:
        reply = push(client, data)
        if not reply.ok and any(reason in reply.reason for reason in reasons):
            refused += 1
        else:
            wrong.append((reply.ok, reply.reason))
        changed += snapshot(rig) != before
    return refused, wrong, changed


@pytest.mark.reliability
@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("scale", SCALES)
def test_a_bad_bundle_pushed_to_the_agent_is_refused_naming_why(robot, keys, kind, scale):
    rig, client = robot
    make, reasons = KINDS[kind]
    n = scale.pick(5, 100)
    rng = np.random.default_rng(zlib.crc32(kind.encode()))
    above = rig.models.store.highest + 1
    bundles = [make(keys, above + i, rng) for i in range(n)]
    rejected_before = rig.models.rejected
    refused, wrong, changed = refuse_all(rig, client, bundles, reasons)
    named = " or ".join(f"'{reason}'" for reason in reasons)
    record(PROMISE, f"{kind}: refused naming {named}", f"{refused}/{n}", limit=f"= {n}/{n}",
           ok=refused == n, scale=scale)  # fmt: skip
    record(PROMISE, f"{kind}: pushes that changed the model folder or the active model",
           changed, limit="= 0", ok=changed == 0, scale=scale)  # fmt: skip
    assert wrong == [] and refused == n
    assert changed == 0
    assert rig.models.rejected - rejected_before == n  # counted, and the agent kept running


@pytest.mark.reliability
@pytest.mark.parametrize("scale", SCALES)
def test_an_older_version_is_refused_unless_an_explicit_rollback(robot, keys, scale):
    rig, client = robot
    store = rig.models.store
    base = store.highest
    for version in (base + 1, base + 2):
        assert push(client, signed(keys, version)).ok
    highest = base + 2
    # Replays of every version up to the highest, installed or not, some re-signed with new
    # content (a genuine older bundle is still older).
    n = scale.pick(6, 60)
    rng = np.random.default_rng(7)
    replays = []
    for i in range(n):
        version = int(rng.integers(1, highest + 1))
        replays.append(signed(keys, version, seed=1000 + i) if i % 2 else signed(keys, version))
    refused, wrong, changed = refuse_all(rig, client, replays, ("older version",))
    record(PROMISE, "older version pushed: refused ('older version')", f"{refused}/{n}",
           limit=f"= {n}/{n}", ok=refused == n, scale=scale)  # fmt: skip
    assert wrong == [] and refused == n and changed == 0

    # The way back is an explicit rollback to an installed version; it keeps `highest`,
    # so the version rolled away from cannot be pushed again either.
    reply = client.query("r1", ModelQuery(op="rollback", version=base + 1))
    assert reply.ok and reply.active_version == base + 1, reply.reason
    assert rig.agent.step().model_version == base + 1 and store.highest == highest
    for version in (base + 1, highest):
        again = push(client, signed(keys, version))
        assert not again.ok and "older version" in again.reason
    missing = client.query("r1", ModelQuery(op="rollback", version=highest + 5))
    assert not missing.ok and "not installed" in missing.reason
    assert rig.agent.step().model_version == base + 1
    newer = push(client, signed(keys, highest + 1))
    assert newer.ok and rig.agent.step().model_version == highest + 1
    record(PROMISE, "older version accepted as an explicit rollback to an installed one",
           "yes", limit="only then", scale=scale)  # fmt: skip
