"""The online estimator's placement when receivers run on their own clocks (log format v1.1).

Until an emitter is in the graph nothing but the Clock priors knows the clocks: after a minute
on a TCXO the pair biases are hundreds of metres, and the shared-clock fit on debiased TDOA
with those sigmas widened (:meth:`OnlineEstimator._place` without clocks) resolves no range:
the online estimator placed no emitter of the TCXO benchmark (0 %, 24/24 clocks
unobservable). Here, as the batch does (``batch._placements``), the waiting emitters are
placed *jointly* with the clocks (:func:`~rfgraph.estimation.placement_clocks.
place_emitters_with_clocks`, clocks projected out) from their held measurements, the placed
and confirmed emitters' measurements at their positions (which pin the clocks), and the
ClockOffset syncs.

Bounded per attempt: only the last :data:`WINDOW_S` of each is given, thinned evenly to at
most :data:`MAX_ROWS_PER_EMITTER` rows per emitter and :data:`MAX_SYNCS` syncs, so an attempt
costs the same after a minute as after an hour (attempts are rate-limited by
``place_interval_s``). All waiting emitters are fitted in one attempt: one emitter alone
barely tells a pair's bias from its own position.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from rfgraph.config import InitParams
from rfgraph.errors import EstimationError
from rfgraph.estimation.clock_prior import ClockState, ClockStateOf, clock_state
from rfgraph.estimation.clock_tracks import read_clock
from rfgraph.estimation.placement import Placement
from rfgraph.estimation.placement_clocks import (
    ClockedPlacements,
    PlacedEmitter,
    place_emitters_with_clocks,
)
from rfgraph.graph.clocks import ReceiverClocks
from rfgraph.graph.measurement import Measurement
from rfgraph.model import ClockOffset, EmitterPrior

WINDOW_S = 60.0
"""Span (s, newest stamp back) of the measurements and syncs an attempt fits: long enough for
the receivers' motion to resolve a range (the batch places the default flight's emitters from
its 20-40 s windows), short enough that the clock chain's knots stay 2 s apart
(:data:`~rfgraph.estimation.clock_design.KNOT_SPACING_S`, 30 per drone)."""

MAX_ROWS_PER_EMITTER = 400
"""Rows per emitter an attempt fits at most (evenly spread over the window): the joint fit's
cost grows with rows times knots; beyond a few hundred rows per emitter it gains little."""

MAX_SYNCS = 200
"""ClockOffset syncs an attempt fits at most (the newest)."""

MAX_SIGMA_M = 50.0
"""A placement whose sigma (the clocks marginalised) exceeds this waits for more data, though
the batch would take it (up to ``InitParams.max_sigma_m``): the batch re-solves the whole graph
from every placement, iSAM2 only relinearises from it. Measured (TCXO, seed 1, 80 s): placed
at 280 and 370 m from the truth with sigmas of 155 and 124 m, one emitter came to 14 m, the
other stayed 180 m off with a 5 m sigma; those placed with sigmas of 8-20 m converged."""


def recent(ms: Sequence[Measurement], since_s: float, cap: int) -> list[Measurement]:
    """The measurements stamped at or after ``since_s``, at most ``cap`` of them evenly
    spread (the first and the last kept)."""
    kept = [m for m in ms if m.stamp >= since_s]
    if len(kept) <= cap:
        return kept
    idx = np.linspace(0, len(kept) - 1, cap).round().astype(int)
    return [kept[i] for i in np.unique(idx)]


def well_known(covariance_m2: np.ndarray | None) -> bool:
    """Whether a placed emitter is known well enough to be held fixed in a placement fit:
    its largest sigma (iSAM2's marginal, or its placement's) within :data:`MAX_SIGMA_M`."""
    if covariance_m2 is None:
        return False
    return bool(np.sqrt(np.max(np.linalg.eigvalsh(covariance_m2))) <= MAX_SIGMA_M)


def clock_state_of(clocks: ReceiverClocks, state_of: Callable[[int], np.ndarray]) -> ClockStateOf:
    """What the online window knows of a drone's clock at a stamp, as the placement takes it
    (as ``batch._clock_state``): the window's estimate (``state_of(key)``, the priors' means
    before any TDOA entered), with the Clock prior's covariance carried to the stamp: no
    marginal is computed for this, a looser prior than the estimate deserves, never tighter."""

    def of(drone: str, t_s: float) -> ClockState:
        c = clocks.clocks[drone]
        prior = clock_state(c.record).propagated(t_s)
        if not c.anchored:
            return prior
        try:
            offset, rate = read_clock(c, state_of, t_s)
        except (EstimationError, RuntimeError, IndexError):  # no state in the window yet
            return prior
        return dataclasses.replace(prior, offset_m=offset, rate_m_s=rate)

    return of


CONFIRM_SPAN_S = 10.0
"""A clocked placement is confirmed once the attempts of this span (s; with the last one
before it) all agree with it, not two consecutive ones: early on, the joint fit of emitters
and clocks can slide, a few metres per attempt, from a wrong collective minimum toward the
truth while every attempt agrees with the one before within its sigma. Measured (TCXO with a
1 ppm rate prior, replica 1 of the benchmark): an emitter's attempts went 267, 249, 210,
167, 120, 89 m from the truth at 2 s intervals with sigmas of 21-28 m; two consecutive ones
confirmed it 267 m off (ending 121 m off, NEES 7652). It came to rest at 23-28 m from 60 s on."""


class OnlineClockPlacement:
    """The syncs seen so far (the newest :data:`MAX_SYNCS` within the window) and the
    bounded joint attempt."""

    def __init__(self, clocks: ReceiverClocks, params: InitParams):
        self._clocks = clocks
        self._params = params
        self._syncs: deque[ClockOffset] = deque(maxlen=MAX_SYNCS)
        self._attempts: dict[str, list[tuple[float, np.ndarray, float]]] = {}
        # per emitter, its successful attempts (stamp s, position m, sigma m) since the
        # newest one at least CONFIRM_SPAN_S old

    def sync(self, record: ClockOffset) -> None:
        """Note a ClockOffset of the stream."""
        self._syncs.append(record)

    def place(
        self,
        now_s: float,
        waiting: Mapping[str, Sequence[Measurement]],
        placed: Mapping[str, PlacedEmitter],
        pose_of: Callable[[int], np.ndarray],
        state_of: Callable[[int], np.ndarray],
        priors: Mapping[str, Sequence[EmitterPrior]],
        *,
        force: bool,
    ) -> ClockedPlacements:
        """One attempt at the ``waiting`` emitters (their held measurements) beside the
        ``placed`` ones (positions held), from the last :data:`WINDOW_S` before ``now_s``.

        Raises:
            numpy.linalg.LinAlgError: the clock fit's information is numerically singular
                (the caller falls back on the shared-clock placement, as the batch does).
        """
        since = now_s - WINDOW_S
        cap = MAX_ROWS_PER_EMITTER
        held = {e: recent(ms, since, cap) for e, ms in waiting.items()}
        fixed = {
            e: PlacedEmitter(pe.position_m, recent(pe.measurements, since, cap))
            for e, pe in placed.items()
        }
        syncs = [s for s in self._syncs if s.stamp >= since]
        return place_emitters_with_clocks(
            held,
            pose_of,
            frozenset(self._clocks.clocks),
            clock_state_of(self._clocks, state_of),
            placed={e: pe for e, pe in fixed.items() if pe.measurements},
            priors=priors,
            syncs=syncs,
            params=self._params,
            force=force,
        )

    def confirmed(
        self,
        emitter: str,
        now_s: float,
        position_m: np.ndarray,
        sigma_m: float,
        sigmas: float,
        pose_sigma_m: float = 0.0,
    ) -> bool:
        """Note a successful attempt; True when it agrees, within ``sigmas`` times the larger
        of the two sigmas, with every attempt of the last :data:`CONFIRM_SPAN_S` and with the
        last one before that span (which must exist).

        A placement's sigma is the measurements' alone, blind to the trajectories' errors,
        which move the fit from one attempt to the next as the trajectories do: each sigma
        is taken at least ``pose_sigma_m``, the receivers' position sigma now (measured,
        seed 1, 80 s: placement sigmas of 1.5-2 m against receivers known to 3-6 m, and
        attempts that moved by as much, never confirmed)."""
        history = self._attempts.setdefault(emitter, [])
        sigma_m = max(float(sigma_m), pose_sigma_m)
        history.append((now_s, np.asarray(position_m, dtype=float), sigma_m))
        old = [i for i, (t, _, _) in enumerate(history) if now_s - t >= CONFIRM_SPAN_S]
        if old:
            del history[: old[-1]]
        if now_s - history[0][0] < CONFIRM_SPAN_S:
            return False
        return all(
            np.linalg.norm(position_m - p) <= sigmas * max(sigma_m, s) for _, p, s in history[:-1]
        )

    def forget(self, emitter: str) -> None:
        """An emitter placed or retired: its next placement starts a new history."""
        self._attempts.pop(emitter, None)

    @staticmethod
    def online_verdict(pl: Placement, *, force: bool) -> Placement:
        """The placement, or a refusal when it is too loose for the online window
        (:data:`MAX_SIGMA_M`; at the end of the log, ``force``, any placement is taken)."""
        if force or pl.position_m is None or pl.sigma_m <= MAX_SIGMA_M:
            return pl
        reason = f"too poorly constrained yet for the online window (sigma {pl.sigma_m:.0f} m)"
        return Placement(None, pl.sigma_m, reason)
