"""Wire messages between robots and the trainer: frozen dataclasses + msgpack encoding.

Every payload is a msgpack map with ``"v"`` (the schema version, :data:`SCHEMA_VERSION`)
and ``"type"`` (the message's tag, ``obs``, ``telemetry``, ``ack``, ``model_query`` or
``model_reply``); the other keys are the dataclass fields by name. Tuples go on the wire
as arrays, ``None`` as nil.

ObsAction (``cvarl/robot/<id>/obs``), one per control step::

    {"v": 1, "type": "obs", "robot": "r1", "boot": "5f0c...", "seq": 41, "t_s": 1712.25,
     "action": 1, "u": [1.0, 1.0], "mode": "greedy", "model_version": 3, "state": 17,
     "objects": {"ball": {"kind": "ball", "y": [320.5, 240.1]},
                 "goal": {"kind": "goal", "y": null}},      # null: not visible
     "reward": null, "event": null, "resend": false}

``resend`` is true on a record sent again from the robot's spool (after the trainer's ack
stopped advancing); the first send has it false. ``restart`` (sent only when true) marks
the first record after the robot cleared its policy's history (a referee reset, the
failsafe), so a recording says where a replay of the policy starts afresh. A receiver
stores a (robot, boot, seq) once whichever copy comes first. ``y`` holds q finite numbers
in image pixels (q of the kind, see :mod:`cvarl.shared.features`) or nil when the object
is not visible. ``seq`` counts from 0 per ``boot`` (a random id drawn when the agent
starts), without gaps.

A receiver calls :func:`decode`; it raises :class:`SchemaError` on an unknown version (any
``v`` but the int 1), a wrong type tag, a missing field, a wrong type or shape, or a
non-finite number, and on a value out of its range: every int fits a signed 64-bit
integer (:data:`INT64_LIMIT`), an int sent for a float too, a ``boot`` is 1 to 64
letters, digits, ``_`` or ``-``, a ``mode`` one of :data:`MODES`, an ``event`` one of
:data:`EVENTS`, an ``action`` an index of the action table, counts are >= 0, and a
referee's reward is at most :data:`REWARD_MAX` in magnitude. A refusal names the field
and quotes the value short (:func:`show`). The same checks run when a message is
constructed, so :func:`encode` never emits what :func:`decode` would reject.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import reprlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np
from numpy.typing import NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import SchemaError
from cvarl.shared.features import FEATURE_NAMES

__all__ = [
    "ENDING_EVENTS",
    "EVENTS",
    "INT64_LIMIT",
    "MODEL_OPS",
    "MODES",
    "REWARD_MAX",
    "SCHEMA_VERSION",
    "Ack",
    "Message",
    "ModelQuery",
    "ModelReply",
    "ObjectFeatures",
    "ObsAction",
    "RefereeEvent",
    "Telemetry",
    "decode",
    "encode",
    "mark_resend",
    "show",
]

SCHEMA_VERSION = 1

#: The operations the model queryable answers.
MODEL_OPS = ("status", "push", "rollback")
#: The agent's modes (ObsAction.mode, Telemetry.mode).
MODES = ("explore", "greedy", "stop", "failsafe")
#: The referee's events (RefereeEvent.event, ObsAction.event).
EVENTS = ("goal", "pass", "pass_received", "collision", "out", "timeout")
#: The events that end an episode (the trainer's default ``episodes.terminal_events``).
ENDING_EVENTS = ("goal", "pass", "out", "timeout")
#: Every int on the wire fits a signed 64-bit integer: -2**63 <= x < 2**63 (the spool's
#: record header and the trainer's SQLite columns hold them).
INT64_LIMIT = 2**63
#: Largest reward magnitude of a RefereeEvent, so the sums the agent makes of them (one
#: ObsAction's reward) and the trainer makes (an episode's return) stay finite.
REWARD_MAX = 1e6
_BOOT = re.compile(r"[0-9A-Za-z_-]{1,64}")

M = TypeVar("M", bound="Message")


def show(value: object) -> str:
    """Return a short repr of a received value for an error message (depth and length cut)."""
    short = reprlib.Repr()
    short.maxlevel, short.maxstring, short.maxother = 3, 40, 40
    return short.repr(value)


def _check_int(owner: str, name: str, value: object, *, minimum: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SchemaError(f"{owner}.{name}: expected an int, got {type(value).__name__}")
    if not -INT64_LIMIT <= value < INT64_LIMIT:
        raise SchemaError(f"{owner}.{name}: expected a signed 64-bit int, got {value}")
    if minimum is not None and value < minimum:
        raise SchemaError(f"{owner}.{name}: expected >= {minimum}, got {value}")


def _check_float(
    owner: str, name: str, value: object, *, minimum: float = -math.inf, maximum: float = math.inf
) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SchemaError(f"{owner}.{name}: expected a number, got {type(value).__name__}")
    if isinstance(value, int) and not -INT64_LIMIT <= value < INT64_LIMIT:
        # An int where a float is due is taken like a wire int: signed 64-bit (SQLite
        # refuses a wider one even in a REAL column).
        raise SchemaError(f"{owner}.{name}: expected a number, got an int wider than 64 bits")
    if not math.isfinite(value):
        raise SchemaError(
            f"{owner}.{name}: expected a finite number, got {value}", category="not_finite"
        )
    if not minimum <= value <= maximum:
        raise SchemaError(f"{owner}.{name}: expected {minimum} .. {maximum}, got {value}")


def _check_str(owner: str, name: str, value: object) -> None:
    if not isinstance(value, str):
        raise SchemaError(f"{owner}.{name}: expected a string, got {type(value).__name__}")


def _check_bool(owner: str, name: str, value: object) -> None:
    if not isinstance(value, bool):
        raise SchemaError(f"{owner}.{name}: expected a bool, got {type(value).__name__}")


def _check_choice(owner: str, name: str, value: object, choices: tuple[str, ...]) -> None:
    if not isinstance(value, str) or value not in choices:
        raise SchemaError(f"{owner}.{name}: expected one of {choices}, got {show(value)}")


def _check_boot(owner: str, value: str) -> None:
    if not _BOOT.fullmatch(value):
        raise SchemaError(
            f"{owner}.boot: expected 1 to 64 letters, digits, '_' or '-', got {show(value)}"
        )


def _check_bytes(owner: str, name: str, value: object) -> None:
    if not isinstance(value, bytes):
        raise SchemaError(f"{owner}.{name}: expected bytes, got {type(value).__name__}")


_CHECKS = {
    "int": _check_int,
    "float": _check_float,
    "str": _check_str,
    "bool": _check_bool,
    "bytes": _check_bytes,
}


@functools.cache
def _spec_checks(cls: type) -> tuple[tuple[str, Any, bool], ...]:
    """Return a message class's SPEC as (field, check, may be None), parsed once."""
    return tuple(
        (name, _CHECKS[kind.removesuffix("?")], kind.endswith("?"))
        for name, kind in cls.SPEC.items()  # type: ignore[attr-defined]
    )


@functools.cache
def _wire_fields(cls: type) -> tuple[tuple[str, bool], ...]:
    """Return a message class's fields as (name, required), read once."""
    return tuple(
        (f.name, f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
        for f in dataclasses.fields(cls)
    )


class Message:
    """Base of the wire messages: type-checks fields from ``SPEC`` on construction.

    ``SPEC`` maps a field name to ``int``, ``float``, ``str``, ``bool``, ``bytes`` or one
    of those with a ``?`` suffix (may be ``None``); fields needing more checks override
    :meth:`_check`.
    """

    TYPE: ClassVar[str] = ""
    SPEC: ClassVar[dict[str, str]] = {}

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name, check, optional in _spec_checks(type(self)):
            value = getattr(self, name)
            if value is None and optional:
                continue
            check(owner, name, value)
        self._check()

    def _check(self) -> None:
        """Check what the SPEC cannot express; raise SchemaError."""

    def _to_wire(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name, _ in _wire_fields(type(self))}

    @classmethod
    def _from_wire(cls: type[M], data: Mapping[str, Any]) -> M:
        values: dict[str, Any] = {}
        for name, required in _wire_fields(cls):
            if name in data:
                value = data[name]
                values[name] = tuple(value) if isinstance(value, list) else value
            elif required:
                raise SchemaError(
                    f"{cls.__name__}: missing field {name!r}", category="missing_field"
                )
        return cls(**values)


@dataclass(frozen=True, kw_only=True)
class ObjectFeatures:
    """The image features of one observed object in one frame.

    Attributes:
        kind: One of ball, goal, line, robot (:data:`FEATURE_NAMES`).
        y: The q features in pixels, or ``None`` when the object is not visible.
    """

    kind: str
    y: tuple[float, ...] | None

    def __post_init__(self) -> None:
        _check_choice("ObjectFeatures", "kind", self.kind, tuple(FEATURE_NAMES))
        if self.y is None:
            return
        if not isinstance(self.y, tuple):
            raise SchemaError(f"ObjectFeatures.y: expected an array, got {type(self.y).__name__}")
        q = len(FEATURE_NAMES[self.kind])
        if len(self.y) != q:
            raise SchemaError(
                f"ObjectFeatures.y of a {self.kind}: expected {q} numbers, got {len(self.y)}"
            )
        for i, value in enumerate(self.y):
            _check_float("ObjectFeatures", f"y[{i}]", value)

    @classmethod
    def from_array(cls, kind: str, y: NDArray[np.float64]) -> ObjectFeatures:
        """Build from a feature vector in which NaN marks "not visible"."""
        if np.isnan(y).any():
            return cls(kind=kind, y=None)
        return cls(kind=kind, y=tuple(float(v) for v in y))

    def array(self) -> NDArray[np.float64]:
        """Return the feature vector, shape (q,), all NaN when not visible."""
        if self.y is None:
            return np.full(len(FEATURE_NAMES[self.kind]), np.nan)
        return np.asarray(self.y, dtype=np.float64)


@dataclass(frozen=True, kw_only=True)
class ObsAction(Message):
    """One control step of one robot: what it saw and what it did.

    Attributes:
        robot: Robot id.
        boot: Random id of this run of the agent; ``seq`` restarts at 0 per boot.
        seq: Step counter, 0, 1, 2, ... without gaps within a boot.
        t_s: Frame time, seconds (the robot's monotonic clock).
        action: Action index into the action table.
        u: The command (v, phi) of that action.
        mode: ``greedy``, ``explore``, ``stop`` or ``failsafe``.
        model_version: Active model version, 0 when there is none.
        state: The discrete state the action was chosen in, ``None`` without a model.
        objects: Per-object features by object name.
        reward: Optional reward of the step.
        event: Optional event name (for example ``goal``).
        resend: True on a copy resent from the spool, false on the first send.
        restart: True when the robot cleared its policy's history and its replay buffer
            since its previous record of this boot (a referee reset taken at that step, or
            the failsafe since): this step's action was decided afresh (docs/WIRE.md §8).
            False on a boot's first record. Encoded only when true, so every other
            record is byte for byte what a sender without the field sends.
    """

    TYPE: ClassVar[str] = "obs"
    SPEC: ClassVar[dict[str, str]] = {
        "robot": "str",
        "boot": "str",
        "seq": "int",
        "t_s": "float",
        "action": "int",
        "mode": "str",
        "model_version": "int",
        "state": "int?",
        "reward": "float?",
        "event": "str?",
        "resend": "bool",
        "restart": "bool",
    }

    robot: str
    boot: str
    seq: int
    t_s: float
    action: int
    u: tuple[float, float]
    mode: str
    model_version: int = 0
    state: int | None = None
    objects: Mapping[str, ObjectFeatures] = field(default_factory=dict)
    reward: float | None = None
    event: str | None = None
    resend: bool = False
    restart: bool = False

    def _check(self) -> None:
        for name in ("seq", "action", "model_version"):  # one fault, one reason
            value = getattr(self, name)
            if value < 0:
                raise SchemaError(f"ObsAction.{name}: expected >= 0, got {value}")
        _check_boot("ObsAction", self.boot)
        if self.action >= len(ACTION_TABLE):
            raise SchemaError(
                f"ObsAction.action: expected an index 0..{len(ACTION_TABLE) - 1} of the action "
                f"table, got {self.action}"
            )
        if self.state is not None and self.state < 0:
            raise SchemaError(f"ObsAction.state: expected >= 0 or nil, got {self.state}")
        _check_choice("ObsAction", "mode", self.mode, MODES)
        if self.event is not None:
            _check_choice("ObsAction", "event", self.event, EVENTS)
        if not isinstance(self.u, tuple) or len(self.u) != 2:
            raise SchemaError(f"ObsAction.u: expected [v, phi], got {show(self.u)}")
        for i, value in enumerate(self.u):
            _check_float("ObsAction", f"u[{i}]", value)
        if not isinstance(self.objects, Mapping):
            raise SchemaError(f"ObsAction.objects: expected a map, got {show(self.objects)}")
        for name, obj in self.objects.items():
            _check_str("ObsAction", "objects key", name)
            if not name:
                raise SchemaError(
                    "ObsAction.objects: an object name is empty; expected each key a non-empty "
                    "name (the robot's blobs.objects: ball, goal, line, robot by default)"
                )
            if not isinstance(obj, ObjectFeatures):
                raise SchemaError(f"ObsAction.objects[{show(name)}]: expected ObjectFeatures")

    def features(self) -> dict[str, NDArray[np.float64]]:
        """Return the feature vectors by object name (NaN rows: not visible)."""
        return {name: obj.array() for name, obj in self.objects.items()}

    def _to_wire(self) -> dict[str, Any]:
        wire = super()._to_wire()
        wire["objects"] = {n: {"kind": o.kind, "y": o.y} for n, o in self.objects.items()}
        if not self.restart:
            del wire["restart"]
        return wire

    @classmethod
    def _from_wire(cls, data: Mapping[str, Any]) -> ObsAction:
        if "objects" not in data:
            raise SchemaError("ObsAction: missing field 'objects'", category="missing_field")
        raw = data["objects"]
        if not isinstance(raw, Mapping):
            raise SchemaError(f"ObsAction.objects: expected a map, got {type(raw).__name__}")
        objects: dict[str, ObjectFeatures] = {}
        for name, obj in raw.items():
            if not isinstance(obj, Mapping) or "kind" not in obj or "y" not in obj:
                raise SchemaError(f"ObsAction.objects[{show(name)}]: expected a map with kind, y")
            y = obj["y"]
            if y is not None and not isinstance(y, list):
                raise SchemaError(f"ObsAction.objects[{show(name)}].y: expected an array or nil")
            objects[name] = ObjectFeatures(kind=obj["kind"], y=None if y is None else tuple(y))
        return super()._from_wire({**data, "objects": objects})


@dataclass(frozen=True, kw_only=True)
class Telemetry(Message):
    """A robot's health, published at a lower rate than ObsAction.

    Attributes:
        robot: Robot id.
        boot: The agent's boot id.
        t_s: Time of the report, seconds (monotonic).
        frames: Control steps run since boot.
        loop_hz: Measured step rate over the last report period.
        loop_ms_median: Median step time (frame in to DRIVE out), ms.
        loop_ms_p99: 99th percentile step time, ms.
        missed_deadlines: Steps since boot that took longer than one frame period.
        model_version: Active model version, 0 when there is none.
        mode: The agent's current mode (see :class:`ObsAction`).
        camera_ok: False while the camera is stalled.
        link_ok: False while the motor link is faulted.
        stop_reason: Why the failsafe holds the robot stopped, ``None`` when it does not.
        spool_records: Records held in the spool, not yet acknowledged.
        spool_dropped_segments: Segments dropped because the spool was full, since boot.
        rejected_messages: Malformed messages received and rejected, since boot.
        spool_first_seq: Lowest seq of this boot the spool still holds, ``None`` when it
            holds none; seqs below it that the trainer lacks were dropped (spool full) and
            will never come, so the trainer may move its contiguous ack past that gap.
    """

    TYPE: ClassVar[str] = "telemetry"
    SPEC: ClassVar[dict[str, str]] = {
        "robot": "str",
        "boot": "str",
        "t_s": "float",
        "frames": "int",
        "loop_hz": "float",
        "loop_ms_median": "float",
        "loop_ms_p99": "float",
        "missed_deadlines": "int",
        "model_version": "int",
        "mode": "str",
        "camera_ok": "bool",
        "link_ok": "bool",
        "stop_reason": "str?",
        "spool_records": "int",
        "spool_dropped_segments": "int",
        "rejected_messages": "int",
        "spool_first_seq": "int?",
    }

    robot: str
    boot: str
    t_s: float
    frames: int
    loop_hz: float
    loop_ms_median: float
    loop_ms_p99: float
    missed_deadlines: int
    model_version: int
    mode: str
    camera_ok: bool
    link_ok: bool
    stop_reason: str | None
    spool_records: int
    spool_dropped_segments: int
    rejected_messages: int
    spool_first_seq: int | None = None

    def _check(self) -> None:
        _check_boot("Telemetry", self.boot)
        _check_choice("Telemetry", "mode", self.mode, MODES)
        for name, kind in self.SPEC.items():
            value = getattr(self, name)
            numeric = kind.startswith(("int", "float")) and name != "t_s"
            if numeric and value is not None and value < 0:
                raise SchemaError(f"Telemetry.{name}: expected >= 0, got {value}")


@dataclass(frozen=True, kw_only=True)
class Ack(Message):
    """The trainer's acknowledgement: every seq <= ``seq`` of ``boot`` is stored.

    Attributes:
        robot: Robot id.
        boot: The boot id the ack is for.
        seq: Highest contiguous seq stored (from 0) for (robot, boot).
    """

    TYPE: ClassVar[str] = "ack"
    SPEC: ClassVar[dict[str, str]] = {"robot": "str", "boot": "str", "seq": "int"}

    robot: str
    boot: str
    seq: int

    def _check(self) -> None:
        _check_boot("Ack", self.boot)
        if self.seq < 0:
            raise SchemaError(f"Ack.seq: expected >= 0, got {self.seq}")


@dataclass(frozen=True, kw_only=True)
class ModelQuery(Message):
    """A request to a robot's model queryable.

    Attributes:
        op: ``status``, ``push`` (install ``bundle``) or ``rollback`` (to ``version``, or to
            the previous installed version when ``version`` is ``None``).
        bundle: The encoded model bundle, for ``push``.
        version: The target version, for ``rollback``.
    """

    TYPE: ClassVar[str] = "model_query"
    SPEC: ClassVar[dict[str, str]] = {"op": "str", "bundle": "bytes?", "version": "int?"}

    op: str
    bundle: bytes | None = None
    version: int | None = None

    def _check(self) -> None:
        if self.op not in MODEL_OPS:
            raise SchemaError(f"ModelQuery.op: expected one of {MODEL_OPS}, got {show(self.op)}")
        if self.version is not None and self.version < 1:
            raise SchemaError(f"ModelQuery.version: expected >= 1 or nil, got {self.version}")
        if self.op == "push" and self.bundle is None:
            raise SchemaError("ModelQuery: op 'push' needs a bundle")


@dataclass(frozen=True, kw_only=True)
class ModelReply(Message):
    """A robot's answer to a :class:`ModelQuery`.

    Attributes:
        robot: Robot id.
        op: The operation answered.
        ok: True when the operation succeeded (installed, rolled back, status read).
        reason: Why it was rejected, or what was done.
        active_version: The active model version after the operation, ``None`` if none.
        versions: The installed versions kept on the robot, ascending.
    """

    TYPE: ClassVar[str] = "model_reply"
    SPEC: ClassVar[dict[str, str]] = {
        "robot": "str",
        "op": "str",
        "ok": "bool",
        "reason": "str",
        "active_version": "int?",
    }

    robot: str
    op: str
    ok: bool
    reason: str
    active_version: int | None
    versions: tuple[int, ...] = ()

    def _check(self) -> None:
        _check_choice("ModelReply", "op", self.op, MODEL_OPS)
        if self.active_version is not None and self.active_version < 1:
            raise SchemaError(
                f"ModelReply.active_version: expected >= 1 or nil, got {self.active_version}"
            )
        if not isinstance(self.versions, tuple):
            raise SchemaError("ModelReply.versions: expected an array of ints")
        for i, value in enumerate(self.versions):
            _check_int("ModelReply", f"versions[{i}]", value, minimum=1)


@dataclass(frozen=True, kw_only=True)
class RefereeEvent(Message):
    """What a referee saw happen to a robot (the simulator's, or a scoring system's).

    The agent adds ``reward`` to, and puts ``event`` on, the next ObsAction it sends: the
    row of the frame that shows the outcome of the action before it.

    Attributes:
        robot: The robot the event is for.
        event: ``goal``, ``pass``, ``pass_received``, ``collision``, ``out`` or ``timeout``.
        reward: The robot's reward for it.
        reset: True when the world is reset after it (the trial ended): the agent restarts
            its policy's history, as the frames before do not lead to the next ones.
        t_s: The referee's time of the event, seconds.
    """

    TYPE: ClassVar[str] = "referee"
    SPEC: ClassVar[dict[str, str]] = {
        "robot": "str",
        "event": "str",
        "reward": "float",
        "reset": "bool",
        "t_s": "float",
    }

    robot: str
    event: str
    reward: float
    reset: bool
    t_s: float

    def _check(self) -> None:
        _check_choice("RefereeEvent", "event", self.event, EVENTS)
        _check_float("RefereeEvent", "reward", self.reward, minimum=-REWARD_MAX, maximum=REWARD_MAX)


_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls for cls in (ObsAction, Telemetry, Ack, ModelQuery, ModelReply, RefereeEvent)
}


def encode(message: Message) -> bytes:
    """Encode a message as a msgpack map with its schema version and type tag.

    Args:
        message: Any of the message dataclasses of this module.

    Returns:
        The payload bytes.
    """
    return msgpack.packb(
        {"v": SCHEMA_VERSION, "type": message.TYPE, **message._to_wire()}, use_bin_type=True
    )


def decode(data: bytes, expected: type[M]) -> M:
    """Decode and validate a payload as the message class ``expected``.

    Args:
        data: The msgpack payload.
        expected: The message class the key carries (for example :class:`ObsAction`).

    Returns:
        The message.

    Raises:
        SchemaError: If the bytes are not msgpack, the schema version is unknown, the type
            tag differs from ``expected``, or a field is missing, mistyped, mis-shaped or
            not finite.
    """
    try:
        raw = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False)
    except (ValueError, TypeError, msgpack.UnpackException) as err:
        # TypeError: a map keyed by an array or a map (unhashable in Python).
        reason = str(err) or type(err).__name__  # msgpack's FormatError has no text
        raise SchemaError(
            f"{expected.__name__}: payload is not msgpack ({reason}); expected one msgpack "
            f"map (docs/WIRE.md §3), got {len(data)} bytes starting {show(bytes(data[:8]))}",
            category="not_msgpack",
        ) from err
    if not isinstance(raw, dict):
        raise SchemaError(f"{expected.__name__}: expected a msgpack map, got {type(raw).__name__}")
    version = raw.get("v")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise SchemaError(
            f"{expected.__name__}: unknown schema version {show(version)}; this build reads "
            f"v={SCHEMA_VERSION}, upgrade the older side",
            category="unknown_version",
        )
    tag = raw.get("type")
    if tag != expected.TYPE:
        raise SchemaError(f"{expected.__name__}: expected type {expected.TYPE!r}, got {show(tag)}")
    try:
        return expected._from_wire(raw)
    except TypeError as err:
        raise SchemaError(f"{expected.__name__}: {err}") from err


def mark_resend(payload: bytes) -> bytes:
    """Return an encoded ObsAction with its ``resend`` flag set (for a copy from the spool).

    Raises:
        SchemaError: If ``payload`` is not a valid ObsAction.
    """
    return encode(dataclasses.replace(decode(payload, ObsAction), resend=True))
