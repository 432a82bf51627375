"""A small network over what the robot sees, as an ``mlp`` bundle carries it (numpy alone).

A student copying a teacher (:mod:`cvarl.offboard.learning.student`) acts on the input
:func:`student_input`: each object's leading canonical states z (current frame in,
:class:`~cvarl.shared.canonical_state.CanonicalState`), each object's visibility code
one-hot (visible, warming up, never seen, lost left, centre or right), and each object's
current features as the camera gives them (0 where the object is not visible), and, for a
network with ``memory``, the robot's own motion since each object was last in view
(:class:`~cvarl.shared.ego_motion.EgoMotion`, from its commands and the bundle's
:class:`~cvarl.shared.ego_motion.Kinematics`). A network with ``belief`` acts instead on
the robot's belief of the ball and the goal (:class:`~cvarl.shared.belief.Belief`).
The input is standardized (``(x - mean) / scale``), passed through ReLU hidden layers,
and the bundle's ``q_table`` (last hidden width x actions) plus ``out_bias`` gives one
score per action; the robot takes the highest (:class:`~cvarl.shared.policy.HeldGreedy`).

Stored in the bundle's policy map as ``mlp`` {dims, features, mean, scale, hidden:
[{W, b}, ...], out_bias}, every array a packed float64 array (:mod:`cvarl.shared.packed_arrays`),
and ``memory`` {step_m, yaw_step_rad} only for a network that reads the robot's motion (a
network without it encodes as before), or ``belief`` (:class:`~cvarl.shared.belief.BeliefModel`)
for a network whose input is the robot's belief of the ball and the goal.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.belief import BELIEF_FEATURES, BeliefModel
from cvarl.shared.ego_motion import MEMORY_FEATURES, Kinematics
from cvarl.shared.errors import BundleError
from cvarl.shared.packed_arrays import pack_array, unpack_array
from cvarl.shared.visibility import VISIBILITY_CODES

__all__ = ["N_CODES", "MlpSpec", "decode_mlp", "mlp_fields", "student_input"]

#: Visibility codes one-hot per object.
N_CODES = VISIBILITY_CODES


def student_input(
    z: NDArray[np.float64],
    codes: Sequence[int],
    ys: Sequence[NDArray[np.float64]],
    memory: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Return the student's input: z, each object's visibility code one-hot, its features.

    Args:
        z: The objects' leading canonical states, concatenated.
        codes: Each object's visibility code (0 .. N_CODES - 1).
        ys: Each object's current features, in object order (NaN: not visible, given as 0).
        memory: The robot's motion since each object was last in view
            (:meth:`~cvarl.shared.ego_motion.EgoMotion.features`), appended; ``None``: none.
    """
    onehot = np.zeros(len(codes) * N_CODES)
    onehot[np.arange(len(codes)) * N_CODES + np.asarray(codes, dtype=np.int64)] = 1.0
    raw = np.nan_to_num(np.concatenate([np.asarray(y, dtype=np.float64) for y in ys]), nan=0.0)
    parts = [z, onehot, raw] if memory is None else [z, onehot, raw, memory]
    return np.concatenate(parts)


@dataclass(frozen=True, eq=False)
class MlpSpec:
    """The network but its output weights (those are the bundle's ``q_table``).

    Attributes:
        dims: Leading canonical states per object, in object order.
        features: Current features per object (its kind's count), in object order.
        mean: Input centring, shape (n_inputs,).
        scale: Input scaling (> 0), shape (n_inputs,).
        hidden: (W, b) per hidden layer: W (fan_in, width), b (width,).
        out_bias: The output layer's bias, one per action.
        memory: How the robot's commands move it, for a network that reads its motion
            since each object was last in view; ``None``: the network does not.
        belief: For a network whose input is the robot's belief of the ball and the goal
            (:class:`~cvarl.shared.belief.Belief`) in place of the camera input, what the
            belief is computed with; ``None``: the camera input.
    """

    dims: tuple[int, ...]
    features: tuple[int, ...]
    mean: NDArray[np.float64]
    scale: NDArray[np.float64]
    hidden: tuple[tuple[NDArray[np.float64], NDArray[np.float64]], ...]
    out_bias: NDArray[np.float64]
    memory: Kinematics | None = None
    belief: BeliefModel | None = None

    def __post_init__(self) -> None:
        dims = tuple(self.dims)
        if not dims or any(type(d) is not int or d < 1 for d in dims):
            raise BundleError(f"mlp.dims: expected ints >= 1 per object, got {dims}")
        features = tuple(self.features)
        if len(features) != len(dims) or any(type(f) is not int or f < 1 for f in features):
            raise BundleError(
                f"mlp.features: expected an int >= 1 per object ({len(dims)}), got {features}"
            )
        if self.memory is not None and not isinstance(self.memory, Kinematics):
            raise BundleError(f"mlp.memory: expected Kinematics or None, got {self.memory!r}")
        if self.belief is not None and not isinstance(self.belief, BeliefModel):
            raise BundleError(f"mlp.belief: expected BeliefModel or None, got {self.belief!r}")
        if self.belief is not None and self.memory is not None:
            raise BundleError("mlp: a network reads the belief or the memory, not both")
        n_in = sum(dims) + len(dims) * N_CODES + sum(features)
        n_in += len(dims) * MEMORY_FEATURES if self.memory is not None else 0
        n_in = BELIEF_FEATURES if self.belief is not None else n_in
        mean, scale = _vector("mlp.mean", self.mean), _vector("mlp.scale", self.scale)
        if mean.shape != (n_in,) or scale.shape != (n_in,) or not (scale > 0).all():
            raise BundleError(
                f"mlp.mean and mlp.scale: expected {n_in} values each (scale > 0) for dims "
                f"{dims}, features {features}, memory {self.memory is not None} and belief "
                f"{self.belief is not None}, got "
                f"{mean.shape} and {scale.shape}"
            )
        if not self.hidden:
            raise BundleError("mlp.hidden: expected at least one hidden layer")
        fan_in, layers = n_in, []
        for i, (W, b) in enumerate(self.hidden):
            W = np.asarray(W, dtype=np.float64)
            b = _vector(f"mlp.hidden[{i}].b", b)
            if W.ndim != 2 or W.shape[0] != fan_in or b.shape != (W.shape[1],):
                raise BundleError(
                    f"mlp.hidden[{i}]: expected W ({fan_in}, width) and b (width,), got "
                    f"{W.shape} and {b.shape}"
                )
            if not np.isfinite(W).all():
                raise BundleError(f"mlp.hidden[{i}].W: expected finite numbers")
            layers.append((W, b))
            fan_in = W.shape[1]
        object.__setattr__(self, "dims", dims)
        object.__setattr__(self, "features", features)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "scale", scale)
        object.__setattr__(self, "hidden", tuple(layers))
        object.__setattr__(self, "out_bias", _vector("mlp.out_bias", self.out_bias))

    @property
    def width(self) -> int:
        """The last hidden layer's width: the rows of the output weights."""
        return int(self.hidden[-1][0].shape[1])

    def activations(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the last hidden layer's activations of inputs ``x`` (shape (..., n_in))."""
        h = (x - self.mean) / self.scale
        for W, b in self.hidden:
            h = np.maximum(h @ W + b, 0.0)
        return h

    def values(self, x: NDArray[np.float64], out: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return each action's score at inputs ``x``, given the output weights ``out``."""
        return self.activations(x) @ out + self.out_bias


def _vector(name: str, value: Any) -> NDArray[np.float64]:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != 1 or not np.isfinite(array).all():
        raise BundleError(f"{name}: expected a vector of finite numbers, got shape {array.shape}")
    return array


def mlp_fields(spec: MlpSpec) -> dict[str, Any]:
    """Return the spec as the bundle's ``policy.mlp`` map (``memory`` only when it has one)."""
    fields = {
        "dims": list(spec.dims),
        "features": list(spec.features),
        "mean": pack_array(spec.mean),
        "scale": pack_array(spec.scale),
        "hidden": [{"W": pack_array(W), "b": pack_array(b)} for W, b in spec.hidden],
        "out_bias": pack_array(spec.out_bias),
    }
    if spec.memory is not None:
        fields["memory"] = spec.memory.fields()
    if spec.belief is not None:
        fields["belief"] = spec.belief.fields()
    return fields


def decode_mlp(raw: Any) -> MlpSpec:
    """Return the spec of a bundle's ``policy.mlp`` map.

    Raises:
        BundleError: If the map's keys, arrays or shapes are not an MlpSpec's.
    """
    keys = {"dims", "features", "mean", "scale", "hidden", "out_bias"}
    if not isinstance(raw, Mapping) or set(raw) - {"memory", "belief"} != keys:
        raise BundleError(
            f"bundle.policy.mlp: expected a map of {sorted(keys)}, and memory or belief if "
            "the network reads the robot's motion or its belief"
        )
    layers = raw["hidden"]
    if (
        not isinstance(raw["dims"], list)
        or not isinstance(raw["features"], list)
        or not isinstance(layers, list)
        or not all(isinstance(layer, Mapping) and set(layer) == {"W", "b"} for layer in layers)
    ):
        raise BundleError(
            "bundle.policy.mlp: dims and features must be arrays, hidden an array of {W, b}"
        )
    return MlpSpec(
        dims=tuple(raw["dims"]),
        features=tuple(raw["features"]),
        mean=unpack_array("bundle.policy.mlp.mean", raw["mean"]),
        scale=unpack_array("bundle.policy.mlp.scale", raw["scale"]),
        hidden=tuple(
            (
                unpack_array(f"bundle.policy.mlp.hidden[{i}].W", layer["W"]),
                unpack_array(f"bundle.policy.mlp.hidden[{i}].b", layer["b"]),
            )
            for i, layer in enumerate(layers)
        ),
        out_bias=unpack_array("bundle.policy.mlp.out_bias", raw["out_bias"]),
        memory=Kinematics.decode(raw["memory"]) if "memory" in raw else None,
        belief=BeliefModel.decode(raw["belief"]) if "belief" in raw else None,
    )
