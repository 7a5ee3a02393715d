"""Synthetic flights for the estimator tests, simulated once per session, and the runner
shared by the batch and online paths."""

from __future__ import annotations

import functools

from rfgraph.batch import smooth
from rfgraph.datasets import preset, simulate
from rfgraph.online import replay


@functools.cache
def flight(name: str = "default", **changes):
    """A simulated flight (cached: the same arguments give the same object)."""
    return simulate(preset(name, **changes))


def run(method: str, records, params=None):
    """Estimate with the batch smoother or an online replay; both return a Result."""
    if method == "batch":
        return smooth(records, params)
    result, _ = replay(records, params)
    return result


@functools.cache
def cached_run(method: str, name: str = "default", **changes):
    return run(method, flight(name, **changes).records)
