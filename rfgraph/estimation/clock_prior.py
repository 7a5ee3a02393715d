"""What is known of each receiver clock before (or between) solves, as the clock-aware
placement takes it: a drone's clock state at a stamp, in metres and m/s of light travel.

Before any solve the state comes from the drone's Clock messages alone (their prior
propagated through the rate and both random walks, :func:`clock_states_from_records`);
after a solve the estimators supply the same callable from their clock estimate.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from rfgraph.errors import EstimationError
from rfgraph.model import SPEED_OF_LIGHT_M_S, Clock

NULL_SIGMA_S = 1e-3
"""A null prior sigma (nothing known of a clock) is taken as this (s, 300 km of light
travel): loose enough to carry nothing, finite so that the fit stays solvable."""


@dataclass(frozen=True)
class ClockState:
    """One receiver clock at ``stamp_s``: offset ``c·δ`` and rate ``c·β`` with their
    covariance, and the process densities that carry it to other times.

    Attributes:
        stamp_s: when the state holds, s.
        offset_m: ``c·δ``, m.
        rate_m_s: ``c·β``, m/s.
        cov: (2, 2) covariance of (offset_m, rate_m_s): m², m²/s, m²/s².
        offset_density_m_per_sqrt_s: ``c`` times the offset's white-noise density, m/√s.
        rate_density_m_s_per_sqrt_s: ``c`` times the rate's white-noise density, m/s/√s.
    """

    stamp_s: float
    offset_m: float
    rate_m_s: float
    cov: np.ndarray
    offset_density_m_per_sqrt_s: float
    rate_density_m_s_per_sqrt_s: float

    def propagated(self, t_s: float) -> ClockState:
        """The state carried (forward or back) to ``t_s`` by the two-state random walk."""
        dt = t_s - self.stamp_s
        phi = np.array([[1.0, dt], [0.0, 1.0]])
        a = abs(dt)
        q1 = self.offset_density_m_per_sqrt_s**2
        q2 = self.rate_density_m_s_per_sqrt_s**2
        q = np.array([[q1 * a + q2 * a**3 / 3.0, q2 * dt**2 / 2.0], [q2 * dt**2 / 2.0, q2 * a]])
        return ClockState(
            float(t_s),
            self.offset_m + self.rate_m_s * dt,
            self.rate_m_s,
            phi @ self.cov @ phi.T + q,
            self.offset_density_m_per_sqrt_s,
            self.rate_density_m_s_per_sqrt_s,
        )


ClockStateOf = Callable[[str, float], ClockState]
"""``clock_of(drone, t_s)``: the current knowledge of a clocked drone's clock at ``t_s``."""


def clock_state(clock: Clock) -> ClockState:
    """A Clock message's prior as a :class:`ClockState` at its stamp (null sigmas as
    :data:`NULL_SIGMA_S`)."""
    c = SPEED_OF_LIGHT_M_S
    so = NULL_SIGMA_S if clock.offset_sigma_s is None else clock.offset_sigma_s
    sd = NULL_SIGMA_S if clock.drift_sigma is None else clock.drift_sigma
    return ClockState(
        clock.stamp,
        c * clock.offset_s,
        c * clock.drift,
        np.diag([(c * so) ** 2, (c * sd) ** 2]),
        c * clock.offset_density_s_per_sqrt_s,
        c * clock.drift_density_per_sqrt_s,
    )


def clock_states_from_records(clocks: Iterable[Clock]) -> tuple[frozenset[str], ClockStateOf]:
    """The clocked drones of a log and ``clock_of`` from their Clock messages alone.

    A drone's state at ``t_s`` is the prior of its latest Clock message at or before
    ``t_s`` (its first one before that), propagated to ``t_s``.

    Args:
        clocks: the log's Clock messages (any order).

    Returns:
        (the drones that run on their own clocks, ``clock_of``). ``clock_of`` raises
        EstimationError for a drone without a Clock message.
    """
    per: dict[str, list[Clock]] = {}
    for c in sorted(clocks, key=lambda c: c.stamp):
        per.setdefault(c.drone, []).append(c)
    stamps = {d: np.array([c.stamp for c in cs]) for d, cs in per.items()}

    def clock_of(drone: str, t_s: float) -> ClockState:
        if drone not in per:
            raise EstimationError(f"drone {drone!r} has no Clock message: it keeps the base clock")
        i = max(int(np.searchsorted(stamps[drone], t_s, side="right")) - 1, 0)
        return clock_state(per[drone][i]).propagated(t_s)

    return frozenset(per), clock_of
