"""Argument checks of the calculators' and protocols' entry points: each error names its
argument."""

import numpy as np

__all__ = ["as_float_array", "finite_float", "integer_at_least", "positive_scalar",
           "as_index_array", "as_shift_array"]


def as_float_array(value, name, shape=None):
    """Contiguous finite float64 array, or ``ValueError`` naming ``name``."""
    try:
        arr = np.ascontiguousarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of numbers: {exc}") from None
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def finite_float(value, name):
    """``value`` as a finite float (not a bool or string), or ``ValueError`` naming ``name``."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


def integer_at_least(value, name, minimum):
    """``value`` as an int ≥ ``minimum`` (integral floats such as 2e5 accepted)."""
    out = finite_float(value, name)
    if out != int(out) or out < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(out)


def positive_scalar(value, name, allow_zero=True):
    """A finite float ≥ 0 (or > 0), or ``ValueError`` naming ``name``."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value}")
    return value


def as_index_array(value, name, columns, n_max, what="particles"):
    """(M, columns) int64 indices in ``0..n_max-1``, or ``ValueError`` naming ``name``."""
    arr = np.asarray(value)
    if arr.size == 0:
        arr = arr.reshape(0, columns)
    if arr.ndim != 2 or arr.shape[1] != columns:
        raise ValueError(f"{name} must have shape (M, {columns}), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must be integer indices")
    arr = np.ascontiguousarray(arr, dtype=np.int64)
    if len(arr) and (arr.min() < 0 or arr.max() >= n_max):
        raise ValueError(f"{name} index {what} outside 0..{n_max - 1}")
    return arr


def as_shift_array(value, name, m):
    """(M, 3) int64 lattice shifts (zeros if None), or ``ValueError`` naming ``name``."""
    if value is None:
        return np.zeros((m, 3), np.int64)
    arr = np.asarray(value)
    if arr.size == 0:
        arr = arr.reshape(0, 3)
    if arr.shape != (m, 3):
        raise ValueError(f"{name} must have shape ({m}, 3), got {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.integer)
            or (np.all(np.isfinite(arr)) and np.array_equal(arr, np.rint(arr)))):
        raise ValueError(f"{name} must be integers")
    return np.ascontiguousarray(arr, dtype=np.int64)
