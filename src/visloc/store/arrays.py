"""NumPy arrays as raw bytes plus a dtype and shape: never pickle."""

from __future__ import annotations

from typing import Any

import numpy as np

from visloc.errors import IncompatibleMapError


def encode_array(array: np.ndarray) -> tuple[bytes, dict[str, Any]]:
    """Little-endian raw bytes of a C-contiguous copy, and its {"dtype", "shape"} spec."""
    array = np.ascontiguousarray(array)
    dtype = array.dtype.newbyteorder("<") if array.dtype.byteorder == ">" else array.dtype
    array = array.astype(dtype, copy=False)
    return array.tobytes(), {"dtype": dtype.str, "shape": list(array.shape)}


def decode_array(data: bytes, spec: dict[str, Any]) -> np.ndarray:
    """The array stored by :func:`encode_array`; a size mismatch is a corrupt store."""
    dtype = np.dtype(spec["dtype"])
    if dtype.hasobject:
        raise IncompatibleMapError("stored array has an object dtype; refusing to decode it")
    shape = tuple(int(n) for n in spec["shape"])
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if len(data) != expected:
        raise IncompatibleMapError(
            f"stored array is {len(data)} bytes but {spec} needs {expected}: the map is corrupt"
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape)
