"""The model bundle: a signed, self-describing msgpack file holding a robot's policy.

A bundle is one msgpack map (keys sorted, so the encoding is canonical)::

    format      2 (1: a tabular policy re-deciding every frame, no ``policy`` map)
    version     int >= 1, the model version, increasing per robot
    robot       robot id the model was fitted for (models are per robot)
    task        task name, for example "shoot"
    created_s   creation time, seconds since the epoch
    objects     [estimator, ...]  one per observed object, in state-layout order
    actions     [[v, phi], ...]   the action table (default cvarl.shared.actions.ACTION_TABLE)
    q_table     array (n_states, n_actions) float64: the Q-table of a tabular policy, or
                the weight table (tiles.size, n_actions) of a tile-coded one, or the
                output weights (last hidden width, n_actions) of a network
    policy      (format 2) {kind, hold_cap_steps[, hold_rule, width_px, tiles | mlp]}
    metrics     {str: float | int | str}
    key_id      str or nil, names the trainer key
    sha256      hex digest of the canonical encoding of every other field but signature
    signature   Ed25519 signature (64 bytes) of the manifest, see :func:`bundle_manifest`

An estimator (one object's CVA state map; Uchibe et al. 1998, §2) is a map::

    object str, kind str (cvarl.shared.features kind), m int (inputs), q int (features),
    l int (lag), n int (state dimension), U_n array (n, l*(m+q)), p_mean array (l*(m+q),),
    edges array (n, E) (per-element bin edges, strictly increasing along each row),
    visibility_values int (2: "not visible", "warming up")

The policy map names how the robot turns frames into actions (:mod:`cvarl.shared.policy`):
``kind`` is ``tabular`` (the Q-table row of the estimators' discrete state), ``tiles``
(the sum of the weight rows of the tile coding of each object's leading canonical states,
current frame in: :mod:`cvarl.shared.canonical_state`, :mod:`cvarl.shared.tiles`) or
``mlp`` (a small network over the same states and the visibility codes, its output
weights in ``q_table``: :mod:`cvarl.shared.mlp`). An action is held while the discrete
state stays the same, for at most ``hold_cap_steps`` frames (``hold_rule`` ``state``, the
default, left out of the map), or for exactly ``hold_cap_steps`` frames whatever the state
does (``hold_rule`` ``fixed``). ``tiles`` also carries ``width_px`` (the image width, for
the lost-side codes) and ``tiles`` {dims, groups, widths, n_tilings, offsets, size};
``mlp`` carries ``width_px`` and ``mlp`` {dims, mean, scale, hidden, out_bias}. A kind or
rule this build does not know is refused, naming it.

Arrays are stored as ``{"dtype": "<f8", "shape": [d0, d1, ...], "data": bytes}`` with the
data in C order, little-endian float64. The canonical encoding is
``msgpack.packb(fields, use_bin_type=True)`` with every map's keys sorted.

The signature is over the manifest ``msgpack([format, robot, version, sha256])``, so it pins
the content (by its sha256), the robot and the version (a verifier rejects older versions).
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from numpy.typing import NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import BundleError
from cvarl.shared.features import FEATURE_NAMES
from cvarl.shared.messages import INT64_LIMIT, show
from cvarl.shared.mlp import MlpSpec, decode_mlp, mlp_fields
from cvarl.shared.packed_arrays import pack_array, unpack_array
from cvarl.shared.tiles import TileSpec

__all__ = [
    "BUNDLE_FORMAT",
    "MAX_BUNDLE_BYTES",
    "POLICY_KINDS",
    "Estimator",
    "ModelBundle",
    "bundle_manifest",
    "bundle_sha256",
    "decode_bundle",
    "encode_bundle",
    "generate_keypair",
    "layout_state_count",
    "load_private_key",
    "load_public_key",
    "make_bundle",
    "read_bundle",
    "save_private_key",
    "save_public_key",
    "sign_bundle",
    "verify_bundle",
    "write_bundle",
]

BUNDLE_FORMAT = 2
#: The formats this build reads (1: tabular, no policy map).
READABLE_FORMATS = (1, 2)
#: Policy kinds this build runs.
POLICY_KINDS = ("tabular", "tiles", "mlp")
#: The hold rules: ``state`` holds while the discrete state lasts (the paper's), ``fixed``
#: holds every action for exactly ``hold_cap_steps`` frames whatever the state does.
HOLD_RULES = ("state", "fixed")
#: The largest encoded bundle decoded, on the robot (whose disk the spool shares) and in
#: the trainer's registry: a Q-table of 3**9 states x 7 actions is 1.1 MB, so 32 MiB
#: leaves room for any state space the trainer's settings can ask for.
MAX_BUNDLE_BYTES = 32 << 20


def _array(name: str, value: Any, ndim: int) -> NDArray[np.float64]:
    """Return ``value`` as a read-only finite float64 array of ``ndim`` dimensions."""
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as err:
        raise BundleError(f"{name}: expected a float array, got {type(value).__name__}") from err
    if arr.ndim != ndim:
        raise BundleError(f"{name}: expected {ndim} dimensions, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise BundleError(f"{name}: expected finite numbers, found NaN or inf")
    arr.setflags(write=False)
    return arr


def _int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value < INT64_LIMIT:
        raise BundleError(f"{name}: expected an int >= {minimum} (64-bit), got {show(value)}")


def _str(name: str, value: Any) -> None:
    if not isinstance(value, str) or not value:
        raise BundleError(f"{name}: expected a non-empty string, got {show(value)}")


@dataclass(frozen=True, kw_only=True, eq=False)
class Estimator:
    """One object's state estimator: mu = U_n (p - p_mean), quantized by ``edges``.

    Attributes:
        object: The object's name (a key of the feature maps), for example ``ball``.
        kind: Its feature kind, one of :data:`cvarl.shared.features.FEATURE_NAMES`.
        m: Number of inputs (2: v, phi).
        q: Number of features of the kind.
        l: Lag (past horizon) in samples.
        n: State dimension.
        U_n: The state map, shape (n, l*(m+q)).
        p_mean: Centring of the past vector, shape (l*(m+q),).
        edges: Per-element quantizer bin edges, shape (n, E), strictly increasing per row;
            E edges make B = E + 1 bins.
        visibility_values: The extra values of the object's discrete state (2).
    """

    object: str
    kind: str
    m: int
    q: int
    l: int
    n: int
    U_n: NDArray[np.float64]
    p_mean: NDArray[np.float64]
    edges: NDArray[np.float64]
    visibility_values: int = 2

    def __post_init__(self) -> None:
        where = f"estimator {show(self.object)}"
        _str(f"{where}.object", self.object)
        if not isinstance(self.kind, str) or self.kind not in FEATURE_NAMES:
            raise BundleError(
                f"{where}.kind: expected one of {sorted(FEATURE_NAMES)}, got {show(self.kind)}"
            )
        for name in ("m", "q", "l", "n"):
            _int(f"{where}.{name}", getattr(self, name), 1)
        if self.q != len(FEATURE_NAMES[self.kind]):
            raise BundleError(
                f"{where}.q: a {self.kind} has {len(FEATURE_NAMES[self.kind])} features, "
                f"got q={self.q}"
            )
        if type(self.visibility_values) is not int or self.visibility_values != 2:
            raise BundleError(
                f"{where}.visibility_values: expected 2, got {show(self.visibility_values)}"
            )
        width = self.l * (self.m + self.q)
        U_n = _array(f"{where}.U_n", self.U_n, 2)
        p_mean = _array(f"{where}.p_mean", self.p_mean, 1)
        edges = _array(f"{where}.edges", self.edges, 2)
        if U_n.shape != (self.n, width):
            raise BundleError(f"{where}.U_n: expected shape ({self.n}, {width}), got {U_n.shape}")
        if p_mean.shape != (width,):
            raise BundleError(f"{where}.p_mean: expected shape ({width},), got {p_mean.shape}")
        if edges.shape[0] != self.n or edges.shape[1] < 1:
            raise BundleError(f"{where}.edges: expected shape ({self.n}, E>=1), got {edges.shape}")
        if (np.diff(edges, axis=1) <= 0).any():
            raise BundleError(f"{where}.edges: every row must be strictly increasing")
        object.__setattr__(self, "U_n", U_n)
        object.__setattr__(self, "p_mean", p_mean)
        object.__setattr__(self, "edges", edges)

    @property
    def bins(self) -> int:
        """B, the number of bins per state element (E + 1)."""
        return int(self.edges.shape[1]) + 1

    @property
    def cardinality(self) -> int:
        """Number of discrete values of this object: B**n + 2."""
        return self.bins**self.n + self.visibility_values

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Estimator):
            return NotImplemented
        return _canonical(_estimator_fields(self)) == _canonical(_estimator_fields(other))

    __hash__ = None  # type: ignore[assignment]


def layout_state_count(objects: Sequence[Estimator]) -> int:
    """Return the number of discrete states of a layout: the product of cardinalities."""
    return math.prod(est.cardinality for est in objects)


@dataclass(frozen=True, kw_only=True, eq=False)
class ModelBundle:
    """A robot's model: estimators, action table and Q-table, with checksum and signature.

    Construction checks types, finite values and each array's rank; the Q-table's shape
    against the layout is checked by :func:`verify_bundle` (so a mis-shaped bundle can be
    decoded and rejected with its reason).
    """

    version: int
    robot: str
    task: str
    created_s: float
    objects: tuple[Estimator, ...]
    q_table: NDArray[np.float64]
    actions: tuple[tuple[int, int], ...] = ACTION_TABLE
    metrics: Mapping[str, float | int | str] = field(default_factory=dict)
    format: int = BUNDLE_FORMAT
    key_id: str | None = None
    sha256: str = ""
    signature: bytes = b""
    policy: str = "tabular"
    hold_cap_steps: int = 1
    hold_rule: str = "state"
    width_px: int = 0
    tiles: TileSpec | None = None
    mlp: MlpSpec | None = None

    def __post_init__(self) -> None:
        if type(self.format) is not int or self.format not in READABLE_FORMATS:
            raise BundleError(
                f"bundle format {show(self.format)}: this build reads formats "
                f"{READABLE_FORMATS}; update cvarl on this robot"
            )
        if self.policy not in POLICY_KINDS:
            raise BundleError(
                f"bundle.policy: unknown kind {show(self.policy)}; this build runs "
                f"{POLICY_KINDS}: update cvarl on this robot"
            )
        if self.format == 1 and (self.policy != "tabular" or self.hold_cap_steps != 1):
            raise BundleError("bundle format 1: only a tabular policy re-deciding every frame")
        _int("bundle.policy.hold_cap_steps", self.hold_cap_steps, 1)
        if self.hold_rule not in HOLD_RULES:
            raise BundleError(
                f"bundle.policy.hold_rule: unknown rule {show(self.hold_rule)}; this build "
                f"runs {HOLD_RULES}: update cvarl on this robot"
            )
        if (self.policy == "tiles") != (self.tiles is not None):
            raise BundleError("bundle.policy: kind tiles needs its tile coding, and only it")
        if (self.policy == "mlp") != (self.mlp is not None):
            raise BundleError("bundle.policy: kind mlp needs its network, and only it")
        spec = self.tiles or self.mlp
        if spec is not None:
            _int("bundle.policy.width_px", self.width_px, 1)
            if len(spec.dims) != len(self.objects) or any(
                d > o.n for d, o in zip(spec.dims, self.objects, strict=False)
            ):
                raise BundleError(
                    f"bundle.policy.{self.policy}.dims {spec.dims}: expected one per object, "
                    "each at most the object's n"
                )
        _int("bundle.version", self.version, 1)
        _str("bundle.robot", self.robot)
        _str("bundle.task", self.task)
        if isinstance(self.created_s, bool) or not isinstance(self.created_s, int | float):
            raise BundleError(f"bundle.created_s: expected a number, got {show(self.created_s)}")
        if not math.isfinite(self.created_s):
            raise BundleError("bundle.created_s: expected a finite number")
        objects = tuple(self.objects)
        if not objects or not all(isinstance(o, Estimator) for o in objects):
            raise BundleError("bundle.objects: expected a non-empty list of estimators")
        names = [o.object for o in objects]
        if len(set(names)) != len(names):
            raise BundleError(f"bundle.objects: object names must be unique, got {show(names)}")
        actions = tuple(tuple(a) for a in self.actions)
        if not actions or not all(
            len(a) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in a)
            for a in actions
        ):
            raise BundleError(
                f"bundle.actions: expected a list of [v, phi] ints, got {show(actions)}"
            )
        for est in objects:
            if est.m != 2:
                raise BundleError(
                    f"estimator {show(est.object)}.m: expected 2 inputs (v, phi, as the "
                    f"action table's), got {est.m}"
                )
        q_table = _array("bundle.q_table", self.q_table, 2)
        metrics = dict(self.metrics)
        for key, value in metrics.items():
            if not isinstance(key, str) or not isinstance(value, int | float | str):
                raise BundleError(f"bundle.metrics[{show(key)}]: expected str -> number or str")
            if isinstance(value, float) and not math.isfinite(value):
                raise BundleError(f"bundle.metrics[{show(key)}]: expected a finite number")
        if self.key_id is not None and not isinstance(self.key_id, str):
            raise BundleError(f"bundle.key_id: expected a string or None, got {show(self.key_id)}")
        if not isinstance(self.sha256, str) or not isinstance(self.signature, bytes):
            raise BundleError("bundle.sha256 / signature: expected a hex string and bytes")
        object.__setattr__(self, "objects", objects)
        object.__setattr__(self, "actions", actions)
        object.__setattr__(self, "q_table", q_table)
        object.__setattr__(self, "metrics", metrics)
        object.__setattr__(self, "created_s", float(self.created_s))

    @property
    def q_shape(self) -> tuple[int, int]:
        """The shape the Q-table must have: (states, tile rows or last hidden width, actions)."""
        if self.tiles is not None:
            return self.tiles.size, self.n_actions
        if self.mlp is not None:
            return self.mlp.width, self.n_actions
        return self.n_states, self.n_actions

    @property
    def n_states(self) -> int:
        """Number of discrete states of the layout (product of object cardinalities)."""
        return layout_state_count(self.objects)

    @property
    def n_actions(self) -> int:
        """Number of actions in the table."""
        return len(self.actions)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ModelBundle):
            return NotImplemented
        return encode_bundle(self) == encode_bundle(other)

    __hash__ = None  # type: ignore[assignment]


def make_bundle(
    *,
    version: int,
    robot: str,
    task: str,
    objects: Sequence[Estimator],
    q_table: NDArray[np.float64],
    actions: Sequence[Sequence[int]] = ACTION_TABLE,
    metrics: Mapping[str, float | int | str] | None = None,
    key_id: str | None = None,
    created_s: float | None = None,
    policy: str = "tabular",
    hold_cap_steps: int = 1,
    hold_rule: str = "state",
    width_px: int = 0,
    tiles: TileSpec | None = None,
    mlp: MlpSpec | None = None,
) -> ModelBundle:
    """Build an unsigned bundle (``created_s`` defaults to now); sign it with sign_bundle."""
    return ModelBundle(
        policy=policy,
        hold_cap_steps=hold_cap_steps,
        hold_rule=hold_rule,
        width_px=width_px,
        tiles=tiles,
        mlp=mlp,
        version=version,
        robot=robot,
        task=task,
        created_s=time.time() if created_s is None else created_s,
        objects=tuple(objects),
        q_table=q_table,
        actions=tuple(tuple(a) for a in actions),
        metrics=dict(metrics or {}),
        key_id=key_id,
    )


def _estimator_fields(est: Estimator) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(est):
        value = getattr(est, f.name)
        out[f.name] = pack_array(value) if isinstance(value, np.ndarray) else value
    return out


def _policy_fields(bundle: ModelBundle) -> dict[str, Any]:
    out: dict[str, Any] = {"kind": bundle.policy, "hold_cap_steps": bundle.hold_cap_steps}
    if bundle.hold_rule != "state":  # left out by default: older bundles encode unchanged
        out["hold_rule"] = bundle.hold_rule
    if bundle.tiles is not None:
        spec = bundle.tiles
        out["width_px"] = bundle.width_px
        out["tiles"] = {
            "dims": list(spec.dims),
            "groups": [list(g) for g in spec.groups],
            "widths": list(spec.widths),
            "n_tilings": spec.n_tilings,
            "offsets": pack_array(spec.offsets),
            "size": spec.size,
        }
    if bundle.mlp is not None:
        out["width_px"] = bundle.width_px
        out["mlp"] = mlp_fields(bundle.mlp)
    return out


def _content_fields(bundle: ModelBundle) -> dict[str, Any]:
    """Every field but sha256 and signature, as plain msgpack-able values.

    A format-1 bundle has no policy map, so its digest is what it was when it was signed.
    """
    policy = {} if bundle.format == 1 else {"policy": _policy_fields(bundle)}
    return {
        **policy,
        "actions": [list(a) for a in bundle.actions],
        "created_s": bundle.created_s,
        "format": bundle.format,
        "key_id": bundle.key_id,
        "metrics": dict(bundle.metrics),
        "objects": [_estimator_fields(o) for o in bundle.objects],
        "q_table": pack_array(bundle.q_table),
        "robot": bundle.robot,
        "task": bundle.task,
        "version": bundle.version,
    }


def _sorted(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _sorted(value[k]) for k in sorted(value)}
    if isinstance(value, list | tuple):
        return [_sorted(v) for v in value]
    return value


def _canonical(value: Any) -> bytes:
    return msgpack.packb(_sorted(value), use_bin_type=True)


def bundle_sha256(bundle: ModelBundle) -> str:
    """Return the hex sha256 of the canonical encoding of the bundle's content fields."""
    return hashlib.sha256(_canonical(_content_fields(bundle))).hexdigest()


def bundle_manifest(bundle: ModelBundle) -> bytes:
    """Return the bytes the signature covers: msgpack [format, robot, version, sha256]."""
    return msgpack.packb(
        [bundle.format, bundle.robot, bundle.version, bundle.sha256], use_bin_type=True
    )


def sign_bundle(bundle: ModelBundle, private_key: Ed25519PrivateKey) -> ModelBundle:
    """Return the bundle with its sha256 computed and its manifest signed.

    Args:
        bundle: A bundle; any earlier sha256/signature is replaced.
        private_key: The trainer's Ed25519 key.
    """
    digest = replace(bundle, sha256=bundle_sha256(bundle), signature=b"")
    return replace(digest, signature=private_key.sign(bundle_manifest(digest)))


def encode_bundle(bundle: ModelBundle) -> bytes:
    """Encode a bundle as canonical msgpack bytes (signed or not)."""
    return _canonical(
        {**_content_fields(bundle), "sha256": bundle.sha256, "signature": bundle.signature}
    )


_BUNDLE_KEYS = frozenset(
    {"actions", "created_s", "format", "metrics", "objects", "q_table", "robot", "task"}
    | {"version", "sha256", "signature"}
)
_ESTIMATOR_KEYS = frozenset(f.name for f in fields(Estimator)) - {"visibility_values"}


def decode_bundle(data: bytes) -> ModelBundle:
    """Decode bundle bytes and check their schema and array shapes (not the signature).

    Raises:
        BundleError: If the bytes are more than :data:`MAX_BUNDLE_BYTES`, not a bundle
            map, a field is missing or mistyped, or an estimator's arrays have the wrong
            shape.
    """
    if len(data) > MAX_BUNDLE_BYTES:
        raise BundleError(
            f"bundle: too large: {len(data)} bytes, expected at most {MAX_BUNDLE_BYTES} "
            "(MAX_BUNDLE_BYTES); fewer state dimensions make a smaller Q-table"
        )
    try:
        raw = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False)
    except (ValueError, TypeError, msgpack.UnpackException) as err:  # TypeError: unhashable key
        raise BundleError(f"bundle: not msgpack ({err}); expected a cvarl model bundle") from err
    if not isinstance(raw, dict):
        raise BundleError(f"bundle: expected a msgpack map, got {type(raw).__name__}")
    missing = sorted(_BUNDLE_KEYS - set(raw))
    if missing:
        raise BundleError(f"bundle: missing field(s) {missing}")
    if type(raw["format"]) is not int or raw["format"] not in READABLE_FORMATS:
        raise BundleError(
            f"bundle format {show(raw['format'])}: this build reads formats {READABLE_FORMATS}; "
            "update cvarl on this robot"
        )
    policy = _decode_policy(raw) if raw["format"] >= 2 else {}
    if not isinstance(raw["objects"], list) or not isinstance(raw["actions"], list):
        raise BundleError("bundle: objects and actions must be arrays")
    objects = []
    for i, obj in enumerate(raw["objects"]):
        if not isinstance(obj, dict) or _ESTIMATOR_KEYS - set(obj):
            raise BundleError(f"bundle.objects[{i}]: expected fields {sorted(_ESTIMATOR_KEYS)}")
        values = {k: obj[k] for k in obj if k in _ESTIMATOR_KEYS | {"visibility_values"}}
        for name in ("U_n", "p_mean", "edges"):
            values[name] = unpack_array(f"bundle.objects[{i}].{name}", obj[name])
        try:
            objects.append(Estimator(**values))
        except TypeError as err:
            raise BundleError(f"bundle.objects[{i}]: {err}") from err
    if not isinstance(raw["actions"], list) or not all(isinstance(a, list) for a in raw["actions"]):
        raise BundleError("bundle.actions: expected a list of [v, phi]")
    if not isinstance(raw["metrics"], dict):
        raise BundleError("bundle.metrics: expected a map")
    try:
        return ModelBundle(
            format=raw["format"],
            version=raw["version"],
            robot=raw["robot"],
            task=raw["task"],
            created_s=raw["created_s"],
            objects=tuple(objects),
            actions=tuple(tuple(a) for a in raw["actions"]),
            q_table=unpack_array("bundle.q_table", raw["q_table"]),
            metrics=raw["metrics"],
            key_id=raw.get("key_id"),
            sha256=raw["sha256"],
            signature=raw["signature"],
            **policy,
        )
    except TypeError as err:
        raise BundleError(f"bundle: {err}") from err


def _decode_policy(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Return the ModelBundle fields of a format-2 bundle's policy map."""
    policy = raw.get("policy")
    if not isinstance(policy, dict) or not {"kind", "hold_cap_steps"} <= set(policy):
        raise BundleError("bundle.policy: expected a map with kind and hold_cap_steps")
    kind = policy["kind"]
    if kind not in POLICY_KINDS:
        raise BundleError(
            f"bundle.policy: unknown kind {show(kind)}; this build runs {POLICY_KINDS}: "
            "update cvarl on this robot"
        )
    out: dict[str, Any] = {
        "policy": kind,
        "hold_cap_steps": policy["hold_cap_steps"],
        "hold_rule": policy.get("hold_rule", "state"),
    }
    if kind == "tiles":
        tiles = policy.get("tiles")
        keys = {"dims", "groups", "widths", "n_tilings", "offsets", "size"}
        if not isinstance(tiles, dict) or set(tiles) != keys or "width_px" not in policy:
            raise BundleError(f"bundle.policy.tiles: expected width_px and a map of {sorted(keys)}")
        lists = (tiles["dims"], tiles["groups"], tiles["widths"])
        if not all(isinstance(v, list) for v in lists) or not all(
            isinstance(g, list) for g in tiles["groups"]
        ):
            raise BundleError("bundle.policy.tiles: dims, groups and widths must be arrays")
        out["width_px"] = policy["width_px"]
        out["tiles"] = TileSpec(
            dims=tuple(tiles["dims"]),
            groups=tuple(tuple(g) for g in tiles["groups"]),
            widths=tuple(tiles["widths"]),
            n_tilings=tiles["n_tilings"],
            offsets=unpack_array("bundle.policy.tiles.offsets", tiles["offsets"]),
            size=tiles["size"],
        )
    if kind == "mlp":
        if "width_px" not in policy:
            raise BundleError("bundle.policy: kind mlp expected width_px and mlp")
        out["width_px"] = policy["width_px"]
        out["mlp"] = decode_mlp(policy.get("mlp"))
    return out


def verify_bundle(
    bundle: ModelBundle, public_key: Ed25519PublicKey, *, robot: str | None = None
) -> None:
    """Check a bundle's robot, Q-table shape, sha256 and signature.

    Args:
        bundle: A decoded bundle.
        public_key: The trainer's Ed25519 public key.
        robot: The robot that will run it; ``None`` skips the check.

    Raises:
        BundleError: With the reason, checked in this order: absent signature, bad sha256,
            bad signature, wrong robot, wrong shape.
    """
    if not bundle.signature:
        raise BundleError(
            f"bundle v{bundle.version}: absent signature; sign it with the trainer key"
        )
    if bundle.sha256 != bundle_sha256(bundle):
        raise BundleError(
            f"bundle v{bundle.version}: bad sha256: content does not match its digest "
            "(tampered or corrupted)"
        )
    try:
        public_key.verify(bundle.signature, bundle_manifest(bundle))
    except InvalidSignature as err:
        raise BundleError(
            f"bundle v{bundle.version}: bad signature: not signed by the configured trainer key"
        ) from err
    if robot is not None and bundle.robot != robot:
        raise BundleError(
            f"bundle v{bundle.version}: wrong robot: made for {bundle.robot!r}, this is "
            f"{robot!r}; models are per robot, push the model fitted for {robot!r}"
        )
    expected = bundle.q_shape
    if bundle.mlp is not None and bundle.mlp.out_bias.shape != (bundle.n_actions,):
        raise BundleError(
            f"bundle v{bundle.version}: wrong shape: mlp.out_bias has "
            f"{bundle.mlp.out_bias.shape[0]} values, the action table {bundle.n_actions}"
        )
    if bundle.q_table.shape != expected:
        rows = {"tiles": "tile rows", "mlp": "hidden units"}.get(bundle.policy, "states")
        raise BundleError(
            f"bundle v{bundle.version}: wrong shape: q_table is {bundle.q_table.shape}, the "
            f"layout has {expected[0]} {rows} and {expected[1]} actions"
        )


def write_bundle(path: str | Path, bundle: ModelBundle) -> None:
    """Write a bundle file (plain write; the robot installs with its own atomic writer)."""
    Path(path).write_bytes(encode_bundle(bundle))


def read_bundle(path: str | Path) -> ModelBundle:
    """Read and decode a bundle file (schema and shapes checked, not the signature)."""
    return decode_bundle(Path(path).read_bytes())


def generate_keypair() -> tuple[Ed25519PrivateKey, Ed25519PublicKey]:
    """Return a new Ed25519 (private, public) key pair for signing bundles."""
    private = Ed25519PrivateKey.generate()
    return private, private.public_key()


def save_private_key(path: str | Path, key: Ed25519PrivateKey) -> None:
    """Write a private key as unencrypted PKCS#8 PEM, readable by the owner only."""
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    target = Path(path)
    target.touch(mode=0o600, exist_ok=True)
    target.chmod(0o600)
    target.write_bytes(pem)


def save_public_key(path: str | Path, key: Ed25519PublicKey) -> None:
    """Write a public key as SubjectPublicKeyInfo PEM."""
    Path(path).write_bytes(
        key.public_bytes(
            serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
        )
    )


def load_private_key(path: str | Path) -> Ed25519PrivateKey:
    """Load an Ed25519 private key from a PEM file.

    Raises:
        BundleError: If the file is not an Ed25519 private key.
    """
    key = serialization.load_pem_private_key(Path(path).read_bytes(), password=None)
    if not isinstance(key, Ed25519PrivateKey):
        raise BundleError(f"{path}: expected an Ed25519 private key, got {type(key).__name__}")
    return key


def load_public_key(path: str | Path) -> Ed25519PublicKey:
    """Load an Ed25519 public key from a PEM file.

    Raises:
        BundleError: If the file is not an Ed25519 public key.
    """
    try:
        key = serialization.load_pem_public_key(Path(path).read_bytes())
    except ValueError as err:
        raise BundleError(f"{path}: not a PEM public key: {err}") from err
    if not isinstance(key, Ed25519PublicKey):
        raise BundleError(f"{path}: expected an Ed25519 public key, got {type(key).__name__}")
    return key
