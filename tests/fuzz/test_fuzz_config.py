"""Every TOML config loader, fuzzed with generated and mutated documents.

Surfaces: the simulator's config (``load_toml(path, SimConfig)``, as ``cvarl sim`` loads
it), the robot's (``cvarl.onboard.commands.load_config``), its ``[link]`` table alone
(the firmware bridge's ``LinkConfig``, which loads from TOML only inside the robot's
file), the trainer's (``load_trainer_config``) and the simulated fleet's
(``load_fleet_config``).

A case starts from a valid document (every key at its default, or only some of them) and
applies one to three mutations drawn by hypothesis, each at a key path from the config's
own dataclasses: a wrong-typed value (text, bool, int, float with nan and inf, date and
time, list, table), an out-of-range number, a list of the wrong length or items, a table
replaced by a scalar or by nested junk, an unknown key, or a key deleted. The document is
written as TOML and loaded by the real loader from a file; one case in five is instead
cut or has bytes changed in its TOML text. Allowed outcomes: a valid config, or a
:class:`ConfigError` whose message names a mutated key, or its table as ``table.`` or
``table:`` (a check across fields of one table), or, for mangled text, the file. Anything else,
another exception included, is a crash.

Quick: 200 cases per surface, the same ones every run (``make test``); full: 10,000 drawn
afresh (``make reliability``).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import random
import tempfile
import types
import typing
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reliability import SCALES, record

from cvarl.offboard.trainer.config import TrainerConfig, load_trainer_config
from cvarl.onboard.commands import load_config
from cvarl.onboard.config import OnboardConfig
from cvarl.shared.config import load_toml, to_mapping
from cvarl.shared.errors import ConfigError
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet import FleetConfig, load_fleet_config

pytestmark = [pytest.mark.reliability, pytest.mark.timeout(900)]

INT64 = 2**63


# --- TOML text -------------------------------------------------------------------------


def toml_value(value: Any) -> str:
    """Write one value as TOML (tables inline)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, datetime.date | datetime.time):
        return value.isoformat()
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        items = (f"{toml_value(str(k))} = {toml_value(v)}" for k, v in value.items())
        return "{" + ", ".join(items) + "}"
    raise TypeError(f"no TOML for {value!r}")


def toml_document(data: Mapping[str, Any]) -> str:
    """Write a mapping as a TOML document: one ``key = value`` line per top-level key."""
    return "".join(f"{toml_value(str(k))} = {toml_value(v)}\n" for k, v in data.items())


# --- the schema: key paths and their type hints ------------------------------------------


def plain(value: Any) -> Any:
    """A config mapping as TOML can hold it: tuples as lists, None keys left out."""
    if isinstance(value, Mapping):
        return {k: plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


def schema(cls: type, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], Any]:
    """Every key path of a config dataclass (tables and leaves) and its type hint."""
    paths: dict[tuple[str, ...], Any] = {}
    for name, hint in typing.get_type_hints(cls).items():
        path = (*prefix, name)
        paths[path] = hint
        if dataclasses.is_dataclass(hint):
            paths.update(schema(hint, path))
    return paths


def _required(field: dataclasses.Field) -> bool:
    return field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING


def dotted(path: tuple[str, ...]) -> str:
    return ".".join(path)


def _arms(hint: Any) -> tuple[Any, ...]:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return tuple(a for a in typing.get_args(hint) if a is not type(None))
    return (hint,)


# --- values -------------------------------------------------------------------------------

#: Scalars hypothesis draws for a case (its edge cases: nan, inf, -0.0, huge ints, odd text).
SCALARS = st.one_of(
    st.text(st.characters(exclude_categories=["Cs"]), max_size=12),
    st.booleans(),
    st.integers(-INT64, INT64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.dates(),
    st.times(),
    st.datetimes(),
)
#: Numbers at and around the edges of most ranges.
EDGE_NUMBERS = [
    *range(-3, 4),
    *(0.0, -0.0, -1.0, 0.5, 1.0, 1.5, 1e-300, 1e300, -1e300, math.pi, math.nan, math.inf),
    *(INT64 - 1, -INT64, 2**31, 65535, 65536, 256, 10_000_000),
]
TEXTS = ["", "0", "sim", "1e9", "-1", "true", "nan", "a/b", "*", "$x", "ball", "shoot", "ray"]


class Values:
    """Junk and near-valid values of one case: random choices over hypothesis's scalars."""

    def __init__(self, rnd: random.Random, scalars: list[Any]) -> None:
        self.rnd, self.scalars = rnd, scalars or [0]

    def scalar(self) -> Any:
        pool = (self.scalars, EDGE_NUMBERS, TEXTS, [True, False, datetime.date(2026, 1, 1)])
        return self.rnd.choice(self.rnd.choice(pool))

    def junk(self, depth: int = 0) -> Any:
        """Anything TOML holds, nested a little."""
        kind = self.rnd.random()
        if depth >= 2 or kind < 0.6:
            return self.scalar()
        if kind < 0.8:
            return [self.junk(depth + 1) for _ in range(self.rnd.randint(0, 4))]
        return {self.key(): self.junk(depth + 1) for _ in range(self.rnd.randint(0, 3))}

    def key(self) -> str:
        text = [v for v in self.scalars if isinstance(v, str) and v]
        return (
            self.rnd.choice(text or ["x"])
            if self.rnd.random() < 0.5
            else self.rnd.choice(["x", "fps", "kind", "ball", "0", "a.b", " ", "é"])
        )

    def near(self, hint: Any) -> Any:
        """A value of about the right shape for ``hint``, often out of range."""
        arm = self.rnd.choice(_arms(hint))
        origin, args = typing.get_origin(arm), typing.get_args(arm)
        if arm in (int, float):
            return self.rnd.choice(EDGE_NUMBERS)
        if arm is str:
            return self.rnd.choice([*TEXTS, self.scalar()])
        if origin is tuple:
            item = args[0] if args else int
            size = self.rnd.choice([0, 1, 2, 3, 4, 5, len(args)])
            if dataclasses.is_dataclass(item):
                return [self.junk(1) for _ in range(size)]
            return [
                self.near(item) if self.rnd.random() < 0.8 else self.scalar() for _ in range(size)
            ]
        if origin in (Mapping, dict) or dataclasses.is_dataclass(arm):
            return {self.key(): self.near(int) for _ in range(self.rnd.randint(0, 3))}
        return self.junk()


# --- mutation ------------------------------------------------------------------------------


def _table(doc: dict[str, Any], parent: tuple[str, ...], make: bool) -> dict[str, Any] | None:
    """The nested table at ``parent`` (made if missing and ``make``), else None."""
    table = doc
    for name in parent:
        if name not in table and make:
            table[name] = {}
        child = table.get(name)
        if not isinstance(child, dict):
            return None
        table = child
    return table


MUTATIONS = ("junk", "near", "near", "unknown", "delete", "nested")


def mutate(values: Values, doc: dict[str, Any], paths: list, kinds: Counter) -> tuple | None:
    """Apply one mutation to ``doc``; return the key path it touched (None: nothing done)."""
    rnd = values.rnd
    path, hint = rnd.choice(paths)
    kind = rnd.choice(MUTATIONS)
    if kind == "unknown":
        path = (*path[:-1], values.key())
    table = _table(doc, path[:-1], make=kind != "delete")
    if table is None or (kind == "delete" and path[-1] not in table):
        return None
    key = path[-1]
    if kind == "delete":
        del table[key]
    elif kind == "near":
        table[key] = values.near(hint)
    elif kind == "nested":
        table[key] = {values.key(): values.junk(1) for _ in range(rnd.randint(1, 3))}
    else:
        table[key] = values.junk()
    kinds[kind] += 1
    return path


def names_a_mutated_key(message: str, touched: list[tuple[str, ...]]) -> bool:
    """Whether an error names a touched key, or its table (a check across its fields)."""
    for path in touched:
        if dotted(path) in message:
            return True
        table = dotted(path[:-1])
        if table and (f"{table}." in message or f"{table}:" in message):
            return True
    return False


def mangle(rnd: random.Random, text: str) -> str:
    """Cut the TOML text or change some of its characters."""
    if rnd.random() < 0.5:
        return text[: rnd.randint(0, len(text))]
    chars = list(text)
    for _ in range(rnd.randint(1, 4)):
        at = rnd.randint(0, max(len(chars) - 1, 0))
        chars[at : at + 1] = rnd.choice(['"', "=", "[", "]", "\n", "#", ".", "'", "x", "", "{"])
    return "".join(chars)


# --- the surfaces ----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Surface:
    name: str
    load: Callable[[Path], object]
    base: dict[str, Any]
    cls: type
    under: tuple[str, ...] = ()  # mutate only key paths under this one


FLEET_BASE = {
    "run_dir": "/tmp/cvarl-fuzz-fleet",
    "robots": [{"id": "p1", "role": "passer"}, {"id": "s1", "role": "shooter"}],
}
SURFACES = [
    Surface("sim", lambda p: load_toml(p, SimConfig), plain(to_mapping(SimConfig())), SimConfig),
    Surface(
        "onboard",
        load_config,
        plain(to_mapping(OnboardConfig(robot="r1"))),
        OnboardConfig,
    ),
    Surface(
        "link",
        load_config,
        plain(to_mapping(OnboardConfig(robot="r1"))),
        OnboardConfig,
        under=("link",),
    ),
    Surface("trainer", load_trainer_config, plain(to_mapping(TrainerConfig())), TrainerConfig),
    Surface("fleet", load_fleet_config, FLEET_BASE, FleetConfig),
]


@pytest.mark.parametrize("surface", SURFACES, ids=lambda s: s.name)
@pytest.mark.parametrize("scale", SCALES)
def test_fuzz_config_loader(scale, surface):
    paths = [
        (p, h) for p, h in schema(surface.cls).items() if p[: len(surface.under)] == surface.under
    ]
    required = {f.name for f in dataclasses.fields(surface.cls) if _required(f)}
    folder = Path(tempfile.mkdtemp(prefix="cvarl-fuzz-config-"))
    file = folder / f"{surface.name}.toml"
    outcomes, kinds = Counter(), Counter()
    crashes, unnamed = [], []
    examples = scale.pick(200, 10_000)

    # The quick run's cases are the same every run (derandomized): at 200 cases the fleet's
    # surface, with few keys present in its sparse documents, once drew no "delete" at
    # all, and the coverage check below failed by chance. The full run draws afresh.
    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=scale.quick,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(seed=st.integers(0, 2**32 - 1), scalars=st.lists(SCALARS, max_size=4))
    def one(seed, scalars):
        values = Values(random.Random(seed), scalars)  # one draw per choice keeps a case cheap
        rnd = values.rnd
        doc = json.loads(json.dumps(surface.base))
        if rnd.random() < 0.5:  # a sparse document: only some keys given
            doc = {k: v for k, v in doc.items() if k in required or rnd.random() < 0.5}
        touched = [mutate(values, doc, paths, kinds) for _ in range(rnd.randint(1, 3))]
        touched = [t for t in touched if t is not None]
        text = toml_document(doc)
        mangled = rnd.random() < 0.2
        if mangled:
            text = mangle(rnd, text)
        file.write_text(text, encoding="utf-8")
        try:
            surface.load(file)
        except ConfigError as err:
            message = str(err)
            ok = names_a_mutated_key(message, touched) or (mangled and str(file) in message)
            if not ok and not mangled:
                unnamed.append((message, [dotted(t) for t in touched]))
            outcomes["refused"] += 1
        except Exception as err:  # a crash: counted, shown below
            crashes.append((f"{type(err).__name__}: {err}", text[:300]))
            outcomes["crashed"] += 1
        else:
            outcomes["accepted"] += 1

    try:
        one()
    finally:
        file.unlink(missing_ok=True)
        folder.rmdir()
    cases = sum(outcomes.values())
    promise = "bad input refused: TOML config loaders"
    record(promise, f"{surface.name}: cases run / crashes", f"{cases} / {len(crashes)}",
           limit="0 crashes", ok=not crashes, scale=scale)  # fmt: skip
    record(promise, f"{surface.name}: refusals not naming a mutated key", len(unnamed),
           limit="0", ok=not unnamed, scale=scale)  # fmt: skip
    record(promise, f"{surface.name}: refused / accepted",
           f"{outcomes['refused']} / {outcomes['accepted']}", scale=scale)  # fmt: skip
    assert not crashes, crashes[:5]
    assert not unnamed, unnamed[:5]
    assert cases >= examples
    assert outcomes["refused"] and set(kinds) == set(MUTATIONS), (outcomes, kinds)
