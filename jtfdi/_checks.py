"""Argument checks shared by every wing: one home, one wording of the errors.

Each check names the argument in backticks and raises `InputError`, so a user
sees what was wrong and where (STYLE: "check input at the boundary").
"""

from __future__ import annotations

import math

import numpy as np

from .exceptions import InputError

_F64 = np.dtype(np.float64)
_NUMBER = (int, float, np.integer, np.floating)


def check_vector(x: object, n: int, name: str) -> np.ndarray:
    """Return `x` as a finite float array of shape (n,), or raise `InputError` naming it."""
    # Fast path for the hot loop (about 0.2 us): a float64 array of the right shape whose
    # sum is finite. A NaN or inf anywhere makes the sum non-finite; a finite sum that
    # overflows only sends a valid vector down the slow path, which decides exactly.
    if type(x) is np.ndarray and x.dtype == _F64 and x.shape == (n,) and math.isfinite(sum(x.tolist())):
        return x
    if isinstance(x, (str, bytes)):
        raise InputError(f"`{name}` must be an array of {n} numbers, got {x!r}")
    try:
        arr = np.asarray(x)
        if arr.dtype.kind == "c":
            raise InputError(f"`{name}` must be real, got complex values {x!r}")
        arr = arr.astype(float)
    except (TypeError, ValueError) as err:
        raise InputError(f"`{name}` must be an array of {n} numbers: {err}") from err
    if arr.shape != (n,):
        raise InputError(f"`{name}` must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"`{name}` must be finite, got {arr}")
    return arr


def finite(value: object, name: str) -> float:
    """`value` as a finite float; a bool, a string or a non-finite number is an `InputError`."""
    if isinstance(value, bool) or not isinstance(value, _NUMBER):
        raise InputError(f"`{name}` must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"`{name}` must be finite, got {value!r}")
    return x


def positive(value: object, name: str, *, zero: bool = False) -> float:
    """`value` as a float that is finite and > 0 (>= 0 with `zero`), else `InputError`."""
    if isinstance(value, bool) or not isinstance(value, _NUMBER):
        raise InputError(f"`{name}` must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x) or x < 0 or (x == 0 and not zero):
        raise InputError(f"`{name}` must be finite and {'>=' if zero else '>'} 0, got {value!r}")
    return x


def nonnegative(value: object, name: str) -> float:
    """`value` as a float that is finite and >= 0, else `InputError`."""
    return positive(value, name, zero=True)


def integer(value: object, name: str, low: int) -> int:
    """`value` as an int >= `low` (a bool is not an int here), else `InputError`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise InputError(f"`{name}` must be an int >= {low}, got {value!r}")
    return int(value)


def per_joint(value: object, n: int, name: str) -> float | np.ndarray:
    """A bound given for all joints or joint by joint: a float >= 0, or a (n,) array of them.

    A scalar stays a float (one bound serves every joint); a sequence must have n
    finite values >= 0. Anything else is an `InputError` naming the argument.
    """
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if not isinstance(value, (list, tuple, np.ndarray)):
        return nonnegative(value, name)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"`{name}` must be a number or {n} numbers, got {value!r}") from err
    if arr.shape != (n,):
        raise InputError(f"`{name}` must be a number or have shape ({n},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr) & (arr >= 0)):
        raise InputError(f"`{name}` must be finite and >= 0 on every joint, got {arr.tolist()}")
    return arr


def describe_bound(value: float | np.ndarray, unit: str) -> str:
    """`0.02 N m`, or `0.5 to 2 N m per joint` for a per-joint bound (messages and tables)."""
    if np.ndim(value) == 0:
        return f"{float(value):g} {unit}"
    arr = np.asarray(value, dtype=float)
    if np.all(arr == arr[0]):
        return f"{float(arr[0]):g} {unit}"
    return f"{float(arr.min()):g} to {float(arr.max()):g} {unit} per joint"
