"""Bad msgpack payloads for the fuzz suites: valid messages mutated, and how to judge them.

:func:`batches` is a hypothesis strategy of lists of :class:`Case`: each a valid wire map
mutated by :func:`mutate` (a field set to a wrong type, NaN/inf, a huge or negative
number or a deeply nested array, a missing field, extra fields, a bad object, a wrong
version or type tag), then sent as is, truncated, bit-flipped, with trailing bytes, with a
map keyed by an array, nested past msgpack's depth limit, wrapped in a non-map, or padded
past a size limit. Hypothesis draws the values (:data:`foreign`) and the random choices,
many cases per example, so thousands of cases cost seconds.

Each case carries ``must_refuse``, judged from the final wire map by :func:`judge`, a
reading of docs/WIRE.md independent of the decoder: True when the contract makes the
payload invalid, False when it is valid, ``None`` when only the decoder can tell (a bit
flip can turn one valid float into another).
"""

from __future__ import annotations

import math
import random
import re
import reprlib
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st
from reliability import Scale, record

INT64 = 2**63
MODES = {"explore", "greedy", "stop", "failsafe"}
EVENTS = {"goal", "pass", "pass_received", "collision", "out", "timeout"}
OPS = {"status", "push", "rollback"}
FEATURES = {"ball": 2, "goal": 8, "line": 4, "robot": 3}
REWARD_MAX = 1e6
_BOOT = re.compile(r"[0-9A-Za-z_-]{1,64}")


@dataclass(frozen=True)
class Case:
    """One fuzz payload and whether the wire contract makes it invalid."""

    payload: bytes
    faults: tuple[str, ...]
    must_refuse: bool | None


# -- what each field may hold --------------------------------------------------------------

Check = Callable[[Any], bool]


def _int(minimum: int = 0) -> Check:
    return lambda v: type(v) is int and minimum <= v < INT64


def _num(minimum: float = -math.inf, maximum: float = math.inf) -> Check:
    def check(v: object) -> bool:
        if type(v) is int:  # an int for a float is held to the wire ints' 64 bits
            return -INT64 <= v < INT64 and minimum <= v <= maximum
        return type(v) is float and math.isfinite(v) and minimum <= v <= maximum

    return check


def _optional(check: Check) -> Check:
    return lambda v: v is None or check(v)


def _one_of(values: set[str]) -> Check:
    return lambda v: type(v) is str and v in values


def _str(v: Any) -> bool:
    return type(v) is str


def _bool(v: Any) -> bool:
    return type(v) is bool


def _boot(v: Any) -> bool:
    return type(v) is str and _BOOT.fullmatch(v) is not None


def _u(v: Any) -> bool:
    return type(v) is list and len(v) == 2 and all(_num()(x) for x in v)


def _objects(v: Any) -> bool:
    if type(v) is not dict or not all(type(k) is str and k for k in v):
        return False
    for obj in v.values():
        if type(obj) is not dict or "kind" not in obj or "y" not in obj:
            return False
        kind, y = obj["kind"], obj["y"]
        if type(kind) is not str or kind not in FEATURES:
            return False
        if y is not None and not (
            type(y) is list and len(y) == FEATURES[kind] and all(_num()(x) for x in y)
        ):
            return False
    return True


def _versions(v: Any) -> bool:
    return type(v) is list and all(_int(1)(x) for x in v)


_REWARD = _num(-REWARD_MAX, REWARD_MAX)

#: Per type tag, field -> (legal value?, required?).
LEGAL: dict[str, dict[str, tuple[Check, bool]]] = {
    "obs": {
        "robot": (_str, True),
        "boot": (_boot, True),
        "seq": (_int(), True),
        "t_s": (_num(), True),
        "action": (lambda v: _int()(v) and v <= 6, True),
        "u": (_u, True),
        "mode": (_one_of(MODES), True),
        "model_version": (_int(), False),
        "state": (_optional(_int()), False),
        "objects": (_objects, True),
        "reward": (_optional(_num()), False),
        "event": (_optional(_one_of(EVENTS)), False),
        "resend": (_bool, False),
        "restart": (_bool, False),
    },
    "telemetry": {
        "robot": (_str, True),
        "boot": (_boot, True),
        "t_s": (_num(), True),
        "frames": (_int(), True),
        "loop_hz": (_num(0.0), True),
        "loop_ms_median": (_num(0.0), True),
        "loop_ms_p99": (_num(0.0), True),
        "missed_deadlines": (_int(), True),
        "model_version": (_int(), True),
        "mode": (_one_of(MODES), True),
        "camera_ok": (_bool, True),
        "link_ok": (_bool, True),
        "stop_reason": (_optional(_str), True),
        "spool_records": (_int(), True),
        "spool_dropped_segments": (_int(), True),
        "rejected_messages": (_int(), True),
        "spool_first_seq": (_optional(_int()), False),
    },
    "ack": {"robot": (_str, True), "boot": (_boot, True), "seq": (_int(), True)},
    "referee": {
        "robot": (_str, True),
        "event": (_one_of(EVENTS), True),
        "reward": (_REWARD, True),
        "reset": (_bool, True),
        "t_s": (_num(), True),
    },
    "model_query": {
        "op": (_one_of(OPS), True),
        "bundle": (_optional(lambda v: type(v) is bytes), False),
        "version": (_optional(_int(1)), False),
    },
    "model_reply": {
        "robot": (_str, True),
        "op": (_one_of(OPS), True),
        "ok": (_bool, True),
        "reason": (_str, True),
        "active_version": (_optional(_int(1)), True),
        "versions": (_versions, False),
    },
}


def judge(raw: Any, tag: str) -> bool:
    """Return True when the wire map ``raw`` is invalid as a message of type ``tag``."""
    if type(raw) is not dict or type(raw.get("v")) is not int or raw["v"] != 1:
        return True
    if raw.get("type") != tag:
        return True
    for name, (legal, required) in LEGAL[tag].items():
        if name not in raw:
            if required:
                return True
        elif not legal(raw[name]):
            return True
    if tag == "model_query" and raw["op"] == "push":
        return raw.get("bundle") is None
    return False


# -- values a field is set to --------------------------------------------------------------

_SCALARS = [
    None,
    True,
    False,
    0,
    -1,
    1,
    7,
    2**31,
    INT64 - 1,
    INT64,
    2**64 - 1,
    -INT64,
    0.5,
    -0.0,
    1e308,
    -1e308,
    math.nan,
    math.inf,
    -math.inf,
    "",
    "x",
    "goal",
    "greedy",
    "b0/../*",
    "\u00e9\u0000\U0001f600",
    b"",
    b"\x00\xff",
    [],
    {},
]


def deep(depth: int) -> Any:
    """Return an array nested ``depth`` levels deep."""
    value: Any = None
    for _ in range(depth):
        value = [value]
    return value


_leaf = st.one_of(
    st.sampled_from(_SCALARS),
    st.integers(min_value=-INT64, max_value=2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.binary(max_size=20),
)
#: msgpack-able values of any shape (map keys hashable: msgpack packs only those).
foreign = st.one_of(
    st.recursive(
        _leaf,
        lambda inner: st.one_of(
            st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=5), inner, max_size=4)
        ),
        max_leaves=8,
    ),
    st.integers(min_value=50, max_value=500).map(deep),
)


def pack(value: Any) -> bytes:
    """Pack a value as msgpack (bytes as bin)."""
    return msgpack.packb(value, use_bin_type=True)


def pack_map(raw: dict[str, Any], extra: tuple[bytes, bytes]) -> bytes:
    """Return ``raw`` packed as a msgpack map with one more entry, packed by the caller.

    The map is written by hand (a map32 header, then each packed key and value), so the
    entry can be what Python cannot build or msgpack cannot pack: a key that is an array
    or a map (unhashable), or a value nested deeper than the packer's limit.
    """
    items = [pack(k) + pack(v) for k, v in raw.items() if k != extra[0]]
    return b"\xdf" + struct.pack(">I", len(items) + 1) + b"".join(items) + b"".join(extra)


def _short(value: Any) -> str:
    return reprlib.repr(value)


def foreign_value(rng: random.Random, pool: list[Any]) -> Any:
    """Return a foreign value: from hypothesis's ``pool``, the edge scalars, or built here."""
    pick = rng.random()
    if pick < 0.4:
        return rng.choice(pool)
    if pick < 0.7:
        return rng.choice(_SCALARS)
    if pick < 0.8:
        return deep(rng.randint(50, 500))
    if pick < 0.9:
        return [rng.choice(_SCALARS) for _ in range(rng.randint(0, 9))]
    return {rng.choice(["kind", "y", "x", ""]): rng.choice(pool) for _ in range(rng.randint(0, 3))}


def mutate(
    base: dict[str, Any],
    rng: random.Random,
    pool: list[Any],
    *,
    max_bytes: int | None = None,
    valid: bool = False,
) -> Case:
    """Return one fuzz case made from a valid wire map ``base`` (with its ``v`` and ``type``).

    Args:
        base: The valid message's wire map.
        rng: The source of the choices (seeded by hypothesis, so a batch replays).
        pool: Values drawn by hypothesis (:data:`foreign`) that fields are set to.
        max_bytes: The receiver's size limit: a padded payload goes past it (refused
            unread); ``None``: the receiver has none, so no padding.
        valid: Make only the faults a valid payload survives (extra fields), sent as is.
    """
    tag = base["type"]
    raw = dict(base)
    faults: list[str] = []
    fields = sorted(LEGAL[tag])
    kinds = ["extra"] if valid else ["value"] * 4 + ["missing", "extra", "version", "type"]
    kinds += ["object"] if tag == "obs" and not valid else []
    for _ in range(rng.randint(1, 3)):
        kind = rng.choice(kinds)
        if kind == "object":
            kind_name = rng.choice([*FEATURES, "cat", 3, None, ["ball"]])
            size = FEATURES.get(kind_name, 2) if isinstance(kind_name, str) else 2
            y = [
                rng.choice([1.5, 2, *_SCALARS[:19]])
                for _ in range(size + rng.choice([0, 0, 1, -1]))
            ]
            raw["objects"] = {rng.choice(["ball", "goal", ""]): {"kind": kind_name, "y": y}}
            faults.append(f"objects={_short(raw['objects'])}")
        elif kind == "value":
            name = rng.choice(fields)
            raw[name] = foreign_value(rng, pool)
            faults.append(f"{name}={_short(raw[name])}")
        elif kind == "missing":
            name = rng.choice(fields)
            raw.pop(name, None)
            faults.append(f"no {name}")
        elif kind == "extra":
            name = "".join(rng.choice("abkvy_0\u00e9") for _ in range(rng.randint(1, 6)))
            if name not in LEGAL[tag] and name not in ("v", "type"):
                raw[name] = foreign_value(rng, pool)
                faults.append(f"extra {name!r}")
        elif kind == "version":
            raw["v"] = rng.choice([0, 2, -1, 1.0, True, "1", None, INT64, [1]])
            faults.append(f"v={raw['v']!r}")
        else:
            raw["type"] = rng.choice(["obs", "ack", "telemetry", "referee", "x", 1])
            faults.append(f"type={raw['type']!r}")
    refuse: bool | None = judge(raw, tag)
    data = pack(raw)
    wires = ["as is"] if valid else ["as is"] * 3 + ["truncate", "flip", "append", "key", "top"]
    wires += ["deep"] if not valid else []
    wires += ["big"] if max_bytes and not valid else []
    wire = rng.choice(wires)
    if wire == "truncate":
        data = data[: rng.randrange(len(data))]
        faults.append("truncated")
        refuse = True
    elif wire == "flip":
        flipped = bytearray(data)
        for _ in range(rng.randint(1, 3)):
            bit = rng.randrange(len(flipped) * 8)
            flipped[bit // 8] ^= 1 << (bit % 8)
        data = bytes(flipped)
        faults.append("bit-flipped")
        refuse = None
    elif wire == "append":
        data += rng.randbytes(rng.randint(1, 16))
        faults.append("trailing bytes")
        refuse = True
    elif wire == "key":
        key = rng.choice([[1, 2], {"a": 1}, [], [[None]]])
        data = pack_map(raw, (pack(key), pack(0)))
        faults.append(f"map key {key!r}")
        refuse = True
    elif wire == "deep":
        name = rng.choice(fields)
        depth = rng.randint(500, 5000)
        data = pack_map(raw, (pack(name), b"\x91" * depth + b"\xc0"))
        faults.append(f"{name} nested {depth} deep")
        refuse = True
    elif wire == "top":
        data = pack(rng.choice([[raw], 1, "obs", None, b"\x81", [1, 2]]))
        faults.append("not a map")
        refuse = True
    elif wire == "big":
        assert max_bytes is not None
        data = pack({**raw, "pad": "x" * (max_bytes + 1)})
        faults.append(f"padded to {len(data)} bytes")
        refuse = True
    return Case(payload=data, faults=tuple(faults), must_refuse=refuse)


def batches(
    base_of: Callable[[int], dict[str, Any]],
    size: int,
    *,
    max_bytes: int | None = None,
) -> st.SearchStrategy[list[Case]]:
    """Return a strategy of ``size`` cases: hypothesis draws the values and the choices' seed.

    Each case mutates ``base_of(i)`` (i drawn, so valid cases differ); one in eight is left
    valid (extra fields only), so the receiver's accepting path is fuzzed too.
    """

    def build(drawn: tuple[int, list[Any]]) -> list[Case]:
        rng, pool = random.Random(drawn[0]), drawn[1]
        return [
            mutate(
                base_of(rng.randrange(10**6)),
                rng,
                pool,
                max_bytes=max_bytes,
                valid=rng.randrange(8) == 0,
            )
            for _ in range(size)
        ]

    return st.tuples(st.integers(0, 2**64), st.lists(foreign, min_size=4, max_size=16)).map(build)


def draw_cases(strategy: st.SearchStrategy[list[Any]], n: int, seed: int, batch: int) -> list[Any]:
    """Return ``n`` cases drawn by hypothesis, ``batch`` per example (generation only, seeded)."""
    cases: list[Any] = []

    @hypothesis_seed(seed)
    @settings(
        max_examples=-(-n // batch) + 2,
        phases=[Phase.generate],
        database=None,
        deadline=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(strategy)
    def collect(drawn: list[Any]) -> None:
        cases.extend(drawn)

    collect()
    assert len(cases) >= n, f"hypothesis drew {len(cases)} cases of {n}"
    return cases[:n]


def record_surface(
    surface: str, cases: int, crashes: int, wrong: int, scale: Scale, minimum: int
) -> None:
    """Record and assert a surface's figures: enough cases, no crash, nothing taken wrongly."""
    ok = cases >= minimum and crashes == 0 and wrong == 0
    record(
        f"bad input refused: {surface}",
        "cases / crashes / stored or installed wrongly",
        f"{cases} / {crashes} / {wrong}",
        limit=f">= {minimum} / 0 / 0",
        ok=ok,
        scale=scale,
    )
    assert ok, (surface, cases, crashes, wrong)
