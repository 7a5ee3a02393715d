"""The online estimator's receiver-clock gauge: which clocks' mean is held, decided as it flies.

Only differences of offsets enter a TDOA between clocked receivers or a sync between drones.
The batch smoother decides from the whole log which sets of clocks have a common mode nothing
ties to the base clock and holds their mean (:meth:`rfgraph.graph.clocks.ReceiverClocks.expect`;
without the hold GTSAM's elimination finds the system indeterminate). The online estimator
must decide when the clocks' first states are made, from what it knows then: the Clock
messages, and no tie yet. Its rule:

- while nothing has tied a clock to the base clock, the mean take-off state (offset and rate)
  of every clock with states is held (:func:`rfgraph.factors.clock_mean_factor`), as if all
  were to be tied to each other (the usual team, whose pairs all measure TDOA), as tight as
  the median sigma of the TDOA seen so far (the batch: of the log's; none yet: 1 m);
- a base tie is what the batch counts as one: a TDOA between a clocked receiver and one on the
  base clock, or a ClockOffset against the base (at two distinct stamps for the rate). Once a
  set of clocks tied to each other (by TDOA or ClockOffset) has both, the hold is taken off
  that set (iSAM2 removes the factor by its index) and stays on the clocks outside any tied
  set (for one clock alone: its take-off state held at its prior, reported unobservable, as
  the batch does);
- a clock that joins later (its first states made after the hold) replaces the hold by one
  over the larger set.

The set of clocks tied to each other, as the record stream shows it, is also what the
reporting gauge says (:meth:`OnlineClockGauge.reporting`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import gtsam
import numpy as np

from rfgraph import factors as F
from rfgraph.factors.clock import MEAN_HOLD_SIGMA_M, clock_state_prior_m
from rfgraph.graph.clocks import ClockGauge, ReceiverClocks
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement

SIGMAS_KEPT = 1000
"""TDOA sigmas the hold's median is taken over (the first ones of the stream)."""

RATE_TIE_STAMPS = 2
"""Distinct stamps of base ties that tie a clock's rate too (as the batch's gauge)."""


class OnlineClockGauge:
    """The ties the record stream has shown so far, and the hold they call for."""

    def __init__(self, clocks: ReceiverClocks, warn: Callable[[str], None], tolerance_s: float):
        self._clocks = clocks
        self._warn = warn
        self._tol = tolerance_s
        self._parent: dict[str, str] = {}  # union-find over clocked drones (TDOA, ClockOffset)
        self._tie_stamps: dict[str, set[float]] = {}  # drone -> stamps of its base ties
        self.held: frozenset[str] = frozenset()
        """The clocks whose mean the hold in the graph holds (empty: no hold)."""
        self.index: int | None = None
        """The hold's factor index in iSAM2 (None: none there yet)."""
        self._warned: set[frozenset[str]] = set()
        self._tdoa_sigmas_m: list[float] = []  # the first TDOA's sigmas, for the hold's

    def tdoa_sigma(self, sigma_m: float) -> None:
        """Note a TDOA's sigma (m) from the stream: the hold is as tight as their median."""
        if len(self._tdoa_sigmas_m) < SIGMAS_KEPT:
            self._tdoa_sigmas_m.append(sigma_m)

    # ------------------------------------------------------------------ the stream
    def see(self, m: Measurement) -> None:
        """Note what a factor entering the graph ties: a TDOA or a ClockOffset (the ties
        held back with an unplaced emitter, or rejected by the gate, tie nothing yet)."""
        a: str | None
        b: str | None
        if m.kind == MeasurementKind.TDOA and m.clock_reads:
            ra, rb = m.clock_reads
            a = m.ids["receiver_a"] if ra else None
            b = m.ids["receiver_b"] if rb else None
        elif m.kind == MeasurementKind.CLOCK_OFFSET:
            a = self._clocked_at(m.ids["drone"], m.stamp)
            b = self._clocked_at(m.ids["peer"], m.stamp) if "peer" in m.ids else None
        else:
            return
        for d in (a, b):
            if d is not None:
                self._parent.setdefault(d, d)
        if a is not None and b is not None:
            self._union(a, b)
        elif a is not None or b is not None:
            tied = a if a is not None else b
            assert tied is not None  # one of the two, by the branch
            stamps = self._tie_stamps.setdefault(tied, set())
            if len(stamps) < RATE_TIE_STAMPS:
                stamps.add(round(m.stamp, 3))

    def _clocked_at(self, drone: str, stamp: float) -> str | None:
        """``drone`` if its receiver runs on its own clock at ``stamp``, else None."""
        c = self._clocks.clocks.get(drone)
        return drone if c is not None and stamp >= c.t0 - self._tol else None

    def _root(self, d: str) -> str:
        p = self._parent
        while p[d] != d:
            p[d] = p[p[d]]
            d = p[d]
        return d

    def _union(self, a: str, b: str) -> None:
        ra, rb = self._root(a), self._root(b)
        if ra != rb:
            self._parent[max(ra, rb)] = min(ra, rb)

    # ------------------------------------------------------------------ the sets
    def groups(self) -> dict[str, tuple[str, ...]]:
        """Per clocked drone, the clocks tied to it so far (itself included, sorted)."""
        by_root: dict[str, list[str]] = {}
        for d in sorted(self._clocks.clocks):
            self._parent.setdefault(d, d)
            by_root.setdefault(self._root(d), []).append(d)
        return {d: tuple(g) for g in by_root.values() for d in g}

    def _tied(self, group: Iterable[str]) -> tuple[bool, bool]:
        """Whether a set's common offset, rate is tied to the base clock."""
        stamps = [self._tie_stamps.get(d, set()) for d in group]
        return any(stamps), any(len(s) >= RATE_TIE_STAMPS for s in stamps)

    def wanted(self) -> frozenset[str]:
        """The clocks with states whose mean should be held now (see the module docstring)."""
        anchored = {d for d, c in self._clocks.clocks.items() if c.anchored}
        groups = self.groups()
        free = set()
        for d in anchored:
            offset, rate = self._tied(groups.get(d, (d,)))
            if not (offset and rate):
                free.add(d)
        return frozenset(free)

    def hold_factor(self, members: frozenset[str]) -> gtsam.NonlinearFactor:
        """The hold over ``members``: their mean take-off state at their priors' mean. Warns
        once per set, as the batch does (same words)."""
        clocks = [self._clocks.clocks[d] for d in sorted(members)]
        n = len(clocks)
        mean = [sum(clock_state_prior_m(c.record)[0][i] for c in clocks) / n for i in (0, 1)]
        if members not in self._warned:
            self._warned.add(members)
            names = sorted(members)
            self._warn(
                f"nothing measures the common clock offset and rate of {', '.join(names)} "
                "against the base clock (no sync with the base, no TDOA with a receiver on it) "
                f"so far: their mean is held at their Clock priors' and offsets are reported "
                f"relative to {names[0]}"
            )
        sigmas = self._tdoa_sigmas_m
        hold = float(np.median(sigmas)) if sigmas else MEAN_HOLD_SIGMA_M
        return F.clock_mean_factor([c.anchor_key for c in clocks], mean, (True, True), hold)

    # ------------------------------------------------------------------ the report
    def reporting(self) -> ClockGauge:
        """The gauge the result reports: the sets tied so far, which are absolute."""
        groups = self.groups()
        absolute = {}
        for d in self._clocks.clocks:
            offset, rate = self._tied(groups.get(d, (d,)))
            absolute[d] = offset and rate
        reference = min(self._clocks.clocks) if self._clocks.clocks else None
        pins = {g[0]: (True, True) for d, g in groups.items() if d in self.held and d == g[0]}
        return ClockGauge(reference, absolute, pins, groups)
