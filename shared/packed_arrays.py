"""Arrays as a bundle stores them: ``{"dtype": "<f8", "shape": [...], "data": bytes}``.

The data is C order, little-endian float64; a decoder checks the size against the bytes
before it allocates anything, so a hostile shape cannot exhaust memory.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.errors import BundleError
from cvarl.shared.messages import INT64_LIMIT, show

__all__ = ["pack_array", "unpack_array"]


def pack_array(arr: NDArray[np.float64]) -> dict[str, Any]:
    """Return an array as the stored map: little-endian float64 bytes in C order."""
    data = np.ascontiguousarray(arr, dtype="<f8")
    return {"data": data.tobytes(), "dtype": "<f8", "shape": list(data.shape)}


def unpack_array(name: str, value: Any) -> NDArray[np.float64]:
    """Return a stored array; its size is checked against its bytes before any allocation."""
    if isinstance(value, list):
        try:
            return np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError, OverflowError) as err:
            raise BundleError(f"{name}: expected nested lists of numbers: {err}") from err
    if not isinstance(value, dict) or set(value) != {"data", "dtype", "shape"}:
        raise BundleError(f"{name}: expected an array map {{dtype, shape, data}} or nested lists")
    if value["dtype"] != "<f8" or not isinstance(value["data"], bytes):
        raise BundleError(
            f"{name}: expected dtype '<f8' with bytes data, got {show(value['dtype'])}"
        )
    shape = value["shape"]
    if (
        not isinstance(shape, list)
        or not 1 <= len(shape) <= 2
        or not all(type(d) is int and 0 <= d < INT64_LIMIT for d in shape)
    ):
        raise BundleError(f"{name}: bad shape {show(shape)}; expected 1 or 2 sizes >= 0")
    if math.prod(shape) * 8 != len(value["data"]):
        raise BundleError(
            f"{name}: shape {shape} needs {math.prod(shape) * 8} bytes, got {len(value['data'])}"
        )
    return np.frombuffer(value["data"], dtype="<f8").reshape(shape).astype(np.float64)
