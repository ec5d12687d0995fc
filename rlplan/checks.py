"""What counts as a number in a checked argument: Python's and numpy's alike (a value read
from an array is np.float64 or np.int64), but never a bool (True is no duration, no count)."""

from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import PlanError


def is_integer(value) -> bool:
    """An integer of Python or numpy; not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def is_real(value) -> bool:
    """A real number of Python or numpy (NaN and infinities included); not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_finite(value) -> bool:
    """A finite real number (``is_real``)."""
    return is_real(value) and math.isfinite(value)


def finite_vector(name: str, value, size: int, what: str) -> np.ndarray:
    """``value`` as ``size`` floats; PlanError naming ``name`` and ``what`` it holds otherwise."""
    array = np.asarray(value, dtype=float)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise PlanError(f"{name} must be {size} finite numbers ({what}), got {value!r}")
    return array
