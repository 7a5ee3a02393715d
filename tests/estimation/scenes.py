"""Synthetic flights for the estimator tests, simulated once per session, and the runner
shared by the batch and online paths."""

from __future__ import annotations

import functools

import numpy as np

from rfgraph.datasets import preset, simulate
from rfgraph.estimation.batch import smooth
from rfgraph.estimation.online import replay
from rfgraph.graph.assembler import Measurement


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


def tdoa_between(
    p: np.ndarray, pairs, sigma_m: float, rng: np.random.Generator, emitter: np.ndarray
) -> list:
    """TDOA Measurements (emitter "e") between receivers at plain positions p (key = row),
    for tests that control the geometry exactly (no trajectories)."""
    out = []
    for i, (a, b) in enumerate(pairs):
        z = np.linalg.norm(emitter - p[a]) - np.linalg.norm(emitter - p[b])
        out.append(
            Measurement(
                "tdoa", float(i), {}, (a, b), "e", float(z + rng.normal(0, sigma_m)), sigma_m
            )
        )
    return out


def pose_of_positions(p: np.ndarray):
    """pose_of (key -> 4x4 base_T_body) for receivers at plain positions p (key = row, no
    rotation): the placement and posterior fits take poses."""

    def pose_of(key: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = p[key]
        return T

    return pose_of
