"""A robot written from docs/WIRE.md alone: msgpack, zenoh, cryptography and the stdlib.

It imports nothing of cvarl (tests/test_third_party_robot.py checks that on the AST). It
serves model queries on ``<p>/robot/<id>/model`` (§7), installs a pushed bundle after the
checks of §7 and §8, and replays a recording of a robot's ObsAction records (§4,
"Replaying a recording": restarts, activations, either policy kind of §8), so its actions
and states can be compared with the real agent's.
"""

from __future__ import annotations

import bisect
import hashlib
import math
import struct
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

import msgpack
import zenoh
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.serialization import load_pem_public_key

#: §4: the action table, (v, phi) per index.
ACTIONS = [[1, 0], [1, 1], [1, -1], [0, 0], [-1, 0], [-1, 1], [-1, -1]]
#: §8: the robot's buffer of its last steps' (action, features), replayed on an activation.
BUFFER = 32
VISIBLE, WARMING_UP, NEVER_SEEN, LOST_LEFT, LOST_CENTRE, LOST_RIGHT = range(6)
_MASK = (1 << 64) - 1
_BASIS, _PRIME, _SHIFT = 0xCBF29CE484222325, 0x100000001B3, 29
_CODE_BASE = -1_000_000


def canonical(value: Any) -> bytes:
    """§8: msgpack with every map's keys sorted, bin for bytes."""

    def ordered(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: ordered(v[k]) for k in sorted(v)}
        if isinstance(v, list | tuple):
            return [ordered(x) for x in v]
        return v

    return msgpack.packb(ordered(value), use_bin_type=True)


def array(value: Any) -> list[Any]:
    """§8: an array map (little-endian float64, C order) or nested lists, as nested lists."""
    if isinstance(value, list):
        return value
    shape, data = value["shape"], value["data"]
    flat = list(struct.unpack(f"<{len(data) // 8}d", data))
    if len(shape) == 1:
        return flat
    cols = shape[1]
    return [flat[r * cols : (r + 1) * cols] for r in range(shape[0])]


def visible(y: list[float] | None) -> bool:
    return y is not None and not any(math.isnan(v) for v in y)


class ObjectHistory:
    """One object's last l (u, y) pairs and its canonical states (§8)."""

    def __init__(self, est: Mapping[str, Any]) -> None:
        self.l, self.m, self.n = est["l"], est["m"], est["n"]
        self.U = array(est["U_n"])
        self.p_mean = array(est["p_mean"])
        self.edges = array(est["edges"])
        self.bins = len(self.edges[0]) + 1
        self.pairs: deque[tuple[list[float], list[float] | None]] = deque(maxlen=self.l)

    def _project(self, p: list[float]) -> list[float]:
        centred = [a - b for a, b in zip(p, self.p_mean, strict=True)]
        return [sum(w * c for w, c in zip(row, centred, strict=True)) for row in self.U]

    def value(self, y: list[float] | None) -> int:
        """The tabular discrete value: the bins' mixed-radix index, or B**n / B**n + 1."""
        if not visible(y):
            return self.bins**self.n
        if len(self.pairs) < self.l or not all(visible(py) for _, py in self.pairs):
            return self.bins**self.n + 1
        newest = list(reversed(self.pairs))  # t-1, t-2, ..., t-l
        p = [x for u, _ in newest for x in u] + [x for _, py in newest for x in py]
        mu = self._project(p)
        return sum(bisect.bisect_right(self.edges[i], mu[i]) * self.bins**i for i in range(self.n))

    def mu_next(self, y: list[float] | None) -> list[float] | None:
        """mu(t+1): the current frame in, u(t) at the mean input; None while not ready."""
        recent = list(reversed(self.pairs))[: self.l - 1]  # t-1 .. t-l+1
        if not visible(y) or len(recent) < self.l - 1 or not all(visible(py) for _, py in recent):
            return None
        p = self.p_mean[: self.m] + [x for u, _ in recent for x in u]
        p += list(y) + [x for _, py in recent for x in py]
        return self._project(p)


def tile_row(cells: list[int], size: int) -> int:
    """§8: the 64-bit FNV-style mix of a tiling's index and cell, mod the table's rows."""
    h = _BASIS
    for c in cells:
        h ^= c & _MASK
        h = (h * _PRIME) & _MASK
        h ^= h >> _SHIFT
    return h % size


class WirePolicy:
    """A bundle's policy, kind ``tabular`` or ``tiles``, with the hold rule of §8."""

    def __init__(self, bundle: Mapping[str, Any]) -> None:
        policy = bundle.get("policy", {"kind": "tabular", "hold_cap_steps": 1})
        self.kind, self.cap = policy["kind"], policy["hold_cap_steps"]
        self.objects = [(est["object"], ObjectHistory(est)) for est in bundle["objects"]]
        self.q = array(bundle["q_table"])
        if self.kind == "tiles":
            self.tiles = policy["tiles"]
            self.third_px = policy["width_px"] / 3.0
            self.offsets = array(self.tiles["offsets"])
            self.z = [0.0] * sum(self.tiles["dims"])
        self.reset()

    def reset(self) -> None:
        for _, hist in self.objects:
            hist.pairs.clear()
        self.last_side = {name: NEVER_SEEN for name, _ in self.objects}
        if self.kind == "tiles":
            self.z = [0.0] * len(self.z)
        self.held, self.key, self.action = 0, -1, 0

    def _tabular(self, ys: Mapping[str, list[float] | None]) -> tuple[int, list[float]]:
        state, radix = 0, 1
        for name, hist in self.objects:
            state += hist.value(ys[name]) * radix
            radix *= hist.bins**hist.n + 2
        return state, self.q[state]

    def _tiles(self, ys: Mapping[str, list[float] | None]) -> tuple[int, list[float]]:
        dims, codes, start = self.tiles["dims"], [], 0
        for (name, hist), dim in zip(self.objects, dims, strict=True):
            y = ys[name]
            code = self.last_side[name]
            if visible(y):
                third = int(y[0] // self.third_px)
                self.last_side[name] = (
                    LOST_LEFT if third <= 0 else LOST_RIGHT if third >= 2 else LOST_CENTRE
                )
                mu = hist.mu_next(y)
                code = WARMING_UP if mu is None else VISIBLE
                if mu is not None:
                    self.z[start : start + dim] = mu[:dim]
            codes.append(code)
            start += dim
        key = 0
        for v in self.z:
            key = 3 * key + (0 if v < -1.0 else 1 if v < 1.0 else 2)
        for code in codes:
            key = key * 8 + code
        return key, self._tile_q(codes)

    def _tile_q(self, codes: list[int]) -> list[float]:
        spec = self.tiles
        dims, groups, widths, k = spec["dims"], spec["groups"], spec["widths"], spec["n_tilings"]
        starts = [sum(dims[:i]) for i in range(len(dims) + 1)]
        q = [0.0] * len(ACTIONS)
        for t, offsets in enumerate(self.offsets):
            group = groups[t // (len(widths) * k)]
            inv = 1.0 / widths[(t % (len(widths) * k)) // k]
            cells = [t]
            for i in range(len(dims)):
                for j in range(starts[i], starts[i + 1]):
                    if i not in group:
                        cells.append(0)
                    elif codes[i] != VISIBLE:
                        cells.append(_CODE_BASE - codes[i])
                    else:
                        cells.append(math.floor(self.z[j] * inv + offsets[j]))
            row = self.q[tile_row(cells, spec["size"])]
            q = [a + b for a, b in zip(q, row, strict=True)]
        return q

    def act(self, ys: Mapping[str, list[float] | None]) -> tuple[int, int]:
        """Return (action, state) of one frame; push the applied action after it."""
        key, q = self._tabular(ys) if self.kind == "tabular" else self._tiles(ys)
        if self.held and key == self.key and self.held < self.cap:
            self.held += 1
            return self.action, key
        best = max(q)
        if q.count(best) > 1:
            raise ValueError("a tie: the real agent draws one of them at random")
        self.action, self.key, self.held = q.index(best), key, 1
        return self.action, key

    def push(self, action: int, ys: Mapping[str, list[float] | None]) -> None:
        for name, hist in self.objects:
            hist.pairs.append(([float(v) for v in ACTIONS[action]], ys[name]))


class ThirdPartyRobot:
    """Serves model queries for one robot and keeps the installed bundles (§7)."""

    def __init__(self, session: zenoh.Session, robot: str, public_key_pem: bytes) -> None:
        self.robot = robot
        self.key = load_pem_public_key(public_key_pem)
        self.installed: dict[int, dict[str, Any]] = {}
        self.active: int | None = None
        self.highest = 0
        key = f"cvarl/robot/{robot}/model"
        self._queryable = session.declare_queryable(key, self._on_query)
        self._token = session.liveliness().declare_token(f"cvarl/robot/{robot}/alive")

    def close(self) -> None:
        self._token.undeclare()
        self._queryable.undeclare()

    def _reply(self, op: str, ok: bool, reason: str) -> bytes:
        return msgpack.packb(
            {
                "v": 1,
                "type": "model_reply",
                "robot": self.robot,
                "op": op,
                "ok": ok,
                "reason": reason,
                "active_version": self.active,
                "versions": sorted(self.installed),
            },
            use_bin_type=True,
        )

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            msg = msgpack.unpackb(query.payload.to_bytes(), raw=False)
            if msg.get("v") != 1 or msg.get("type") != "model_query":
                raise ValueError("not a version-1 model_query")
            op = msg["op"]
        except Exception as err:
            query.reply(str(query.key_expr), self._reply("status", False, f"bad query: {err}"))
            return
        if op == "push":
            try:
                version = self.install(msg["bundle"])
                reply = self._reply(op, True, f"installed v{version}")
            except ValueError as err:
                reply = self._reply(op, False, f"rejected: {err}")
        else:
            reply = self._reply(op, True, "active" if self.active else "no model")
        query.reply(str(query.key_expr), reply)

    def install(self, data: bytes) -> int:
        """Check a bundle as §7 orders it and make it active; return its version.

        Raises:
            ValueError: With the reason, when it is refused.
        """
        bundle = msgpack.unpackb(data, raw=False)
        content = {k: v for k, v in bundle.items() if k not in ("sha256", "signature")}
        content.setdefault("key_id", None)
        if not bundle.get("signature"):
            raise ValueError("absent signature")
        if hashlib.sha256(canonical(content)).hexdigest() != bundle["sha256"]:
            raise ValueError("bad sha256")
        manifest = [bundle["format"], bundle["robot"], bundle["version"], bundle["sha256"]]
        try:
            self.key.verify(bundle["signature"], msgpack.packb(manifest, use_bin_type=True))
        except InvalidSignature as err:
            raise ValueError("bad signature") from err
        if bundle["robot"] != self.robot:
            raise ValueError(f"wrong robot: made for {bundle['robot']}")
        if bundle["actions"] != ACTIONS:
            raise ValueError("wrong action table")
        if bundle["version"] <= self.highest:
            raise ValueError(f"older version: v{bundle['version']} <= v{self.highest}")
        WirePolicy(bundle)  # it runs
        self.installed[bundle["version"]] = bundle
        self.active = self.highest = bundle["version"]
        return self.active

    def replay(self, records: Iterable[Mapping[str, Any]]) -> list[tuple[int, int | None]]:
        """Replay a recording of one boot (§4, "Replaying a recording"); return (action, state).

        Args:
            records: Decoded ObsAction maps, one per seq, in seq order; every version they
                name is installed here.

        Returns:
            Per record, the policy's action and state, or the record's own action and
            None where the robot ran no model (explore, stop).
        """
        buffer: deque[tuple[int, dict[str, list[float] | None]]] = deque(maxlen=BUFFER)
        policy, version = None, 0
        out: list[tuple[int, int | None]] = []
        for record in records:
            ys = {name: obj["y"] for name, obj in record["objects"].items()}
            if record.get("restart", False):
                buffer.clear()
                if policy is not None:
                    policy.reset()
            if record["model_version"] != version:
                version, policy = record["model_version"], None
                if version:  # 0: no model
                    policy = WirePolicy(self.installed[version])
                    for action, past in buffer:
                        policy.push(action, past)
            if policy is None:
                out.append((record["action"], None))
            else:
                out.append(policy.act(ys))
                policy.push(record["action"], ys)
            buffer.append((record["action"], ys))
        return out
