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


def distinct_keys(keys: list[int], where: str) -> None:
    """RecordError if a key appears twice (a receiver paired with itself)."""
    seen: set[int] = set()
    for k in keys:
        if k in seen:
            raise RecordError(
                f"{where}: variable {gtsam.DefaultKeyFormatter(k)} appears twice in one factor"
            )
        seen.add(k)
