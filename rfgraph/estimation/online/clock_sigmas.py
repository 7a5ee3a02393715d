"""How well the online estimator knows each receiver clock now, for the innovation gate.

A clocked TDOA is predicted with its receivers' clock bias at the current estimate
(:func:`rfgraph.estimation.shared.clock_bias_m`); until TDOA have taught the estimator the
clocks, that bias is only as good as the Clock priors (a TCXO's 50 ppb is 600 m of range
difference after 40 s), and a gate blind to it would reject every TDOA that could teach it. So
the gate's sigma also holds the bias's: per receiver, the sigma of its clock's offset at the
stamp, from iSAM2's joint marginal of its take-off state and its newest keyframe state in
iSAM2 (read through the rate, plus the random walk since), computed once per update (one query
for all the clocks: a query costs about as much as a few keys do). The two
receivers' sigmas are added, not combined in quadrature: their correlation (the gauge makes it
negative) is not computed, and the sum bounds the difference's sigma whatever it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from rfgraph.estimation.clock_tracks import prior_sigma_m
from rfgraph.factors.clock import STATE_UNIT_M
from rfgraph.graph.clocks import DroneClock, ReceiverClocks
from rfgraph.graph.measurement import Measurement

JointOf = Callable[[Sequence[int]], np.ndarray | None]


class ClockSigmas:
    """Each clock's offset covariance near its newest keyframe, cached for one update."""

    def __init__(self, clocks: ReceiverClocks, joint: JointOf, in_isam: Callable[[int], bool]):
        self._clocks = clocks
        self._joint = joint
        self._in_isam = in_isam
        self._cache: dict[str, tuple[DroneClock, tuple[int, float] | None, np.ndarray | None]] = {}

    def clear(self) -> None:
        """Forget the covariances (the next update moves them)."""
        self._cache.clear()

    def bias_sigma_m(self, m: Measurement) -> float:
        """A bound on the sigma (m) of a TDOA's clock bias ``c·(δ_a − δ_b)`` at its stamp;
        0 without clock reads, inf when a clock is unbounded (a null prior, no data yet)."""
        if not m.clock_reads:
            return 0.0
        total = 0.0
        drones = (m.ids.get("receiver_a"), m.ids.get("receiver_b"))
        for drone, reads in zip(drones, m.clock_reads, strict=True):
            if reads and drone is not None:
                total += self._sigma_m(drone, m.stamp)
        return total

    def _sigma_m(self, drone: str, stamp: float) -> float:
        if not self._cache:
            self._fill()
        c, last, cov = self._cache[drone]
        if cov is None:
            return float(prior_sigma_m(c, stamp))
        if last is None:  # the take-off state alone
            j = STATE_UNIT_M * np.array([1.0, stamp - c.t0])
            walk = c.walk_variance_m2(max(stamp - c.t0, 0.0))
        else:
            dt = stamp - last[1]
            j = STATE_UNIT_M * np.array([1.0, stamp - c.t0, 1.0, dt])
            walk = c.walk_variance_m2(dt)
        return math.sqrt(max(float(j @ cov @ j), 0.0) + walk)

    def _fill(self) -> None:
        """One joint query for every clock's take-off and newest keyframe state in iSAM2."""
        keys: list[int] = []
        newest: dict[str, tuple[int, float] | None] = {}
        for d, c in self._clocks.clocks.items():
            newest[d] = None
            if not c.anchored or not self._in_isam(c.anchor_key):
                continue
            keys.append(c.anchor_key)
            for w in reversed(list(c.wander.values())):  # keyframes come in stamp order
                if self._in_isam(w[0]):
                    newest[d] = w
                    keys.append(w[0])
                    break
        full = self._joint(keys) if keys else None
        index = {k: i for i, k in enumerate(keys)}
        for d, c in self._clocks.clocks.items():
            if full is None or c.anchor_key not in index:
                self._cache[d] = (c, None, None)
                continue
            last = newest[d]
            own = [c.anchor_key] + ([last[0]] if last is not None else [])
            idx = np.array([2 * index[k] + j for k in own for j in (0, 1)])
            self._cache[d] = (c, last, full[np.ix_(idx, idx)])
