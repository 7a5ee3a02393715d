"""Validation of factor-constructor arguments (never asserts: bad input raises RecordError)."""

from __future__ import annotations

import math

import gtsam
import numpy as np

from rfgraph.errors import RecordError


def finite(name: str, value: object, where: str) -> float:
    """``value`` as a float, or RecordError naming ``where`` and ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise RecordError(f"{where}: {name} is not a number ({value!r})")
    v = float(value)
    if not math.isfinite(v):
        raise RecordError(f"{where}: {name} is {v}")
    return v


def finite_vector(name: str, value: object, n: int | None, where: str) -> np.ndarray:
    """``value`` as a 1-D float array of length ``n`` (any length if ``None``), all finite."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty((0, 0))
    if arr.ndim != 1 or (n is not None and arr.size != n) or arr.size == 0:
        size = "a 1-D list" if n is None else f"{n} numbers"
        raise RecordError(f"{where}: {name} must be {size}, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise RecordError(f"{where}: {name} has a non-finite entry ({value!r})")
    return arr


def distinct_keys(keys: list[int], where: str) -> None:
    """RecordError if a key appears twice (a receiver paired with itself)."""
    seen: set[int] = set()
    for k in keys:
        if k in seen:
            raise RecordError(
                f"{where}: variable {gtsam.DefaultKeyFormatter(k)} appears twice in one factor"
            )
        seen.add(k)
