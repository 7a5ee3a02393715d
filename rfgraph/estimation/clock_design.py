"""The receiver clocks of a placement fit as a linear model: knots, design rows and priors.

Each clocked drone's clock is a chain of two-state knots ``x_k = (c·δ, c·β)`` (m, m/s) on a
regular grid over the measurements' span; a measurement at ``t`` in ``[t_k, t_k+1)`` sees
``c·δ(t) = x_k[0] + x_k[1]·(t − t_k)``, and the random walk between ``t_k`` and ``t`` (which
the interpolation ignores) is added to that measurement's variance. The knots carry the
first state's prior (:class:`~rfgraph.estimation.clock_prior.ClockState`) and the exact
transition between neighbours; ClockOffset syncs are rows on them. Everything is linear in
the knots, so the placement eliminates them in closed form (variable projection): for given
emitter positions the best clocks are a least-squares solve, and only the emitters are
searched.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np

from rfgraph.estimation.clock_prior import ClockStateOf
from rfgraph.model import SPEED_OF_LIGHT_M_S, ClockOffset

KNOT_SPACING_S = 2.0
"""Knot spacing (s): the random walk a measurement's interpolation ignores stays below the
TDOA noise for TCXO-class clocks (0.6 m of rate walk at 2 s against 0.9 m)."""

MAX_KNOTS = 60
"""Knots per drone at most: a longer span spaces them further (and each measurement's
variance grows by the walk it ignores), so that the fit stays a small dense problem."""

MIN_PROCESS_VAR_M2 = 1e-6
"""Floor of the transition's variances (m², m²/s²): zero densities would make the chain's
whitening singular."""


@dataclass(frozen=True)
class ClockDesign:
    """The clock part of a fit with ``m`` measurement rows and ``n`` knot unknowns.

    Attributes:
        drones: the clocked drones modelled, sorted.
        knots_s: (K,) knot times shared by every drone, s.
        design: (m, n) ``∂(measurement)/∂(knots)`` (not whitened).
        extra_var_m2: (m,) the random walk the interpolation ignores, m².
        prior: (p, n) whitened prior, transition and sync rows; their residual is
            ``prior @ x - prior_rhs``.
        prior_rhs: (p,)
    """

    drones: tuple[str, ...]
    knots_s: np.ndarray
    design: np.ndarray
    extra_var_m2: np.ndarray
    prior: np.ndarray
    prior_rhs: np.ndarray

    @property
    def n(self) -> int:
        return self.design.shape[1]

    def column(self, drone: str, knot: int) -> int:
        """The offset column of ``drone``'s knot (its rate is the next column)."""
        return (self.drones.index(drone) * self.knots_s.size + knot) * 2


def clock_design(
    stamps_s: np.ndarray,
    receivers: Sequence[tuple[str, str | None]],
    clocked: Collection[str],
    clock_of: ClockStateOf,
    syncs: Sequence[ClockOffset] = (),
) -> ClockDesign | None:
    """The clock model of measurement rows.

    Args:
        stamps_s: (m,) each row's stamp, s.
        receivers: per row, (receiver_a, receiver_b) of a TDOA (``+c·δ_a − c·δ_b``) or
            (drone, None) of a range (no clock term).
        clocked: the drones that run on their own clocks.
        clock_of: the current knowledge of a clocked drone's clock at a stamp.
        syncs: ClockOffset measurements (``δ_drone − δ_peer``, or against the base).

    Returns:
        The design, or None when no row or sync involves a clocked drone.
    """
    tdoa_drones = {d for a, b in receivers if b is not None for d in (a, b)}
    sync_drones = {d for s in syncs for d in (s.drone, s.peer) if d is not None}
    drones = tuple(sorted((tdoa_drones | sync_drones) & set(clocked)))
    if not drones:
        return None
    times = np.concatenate([np.asarray(stamps_s, dtype=float), [s.stamp for s in syncs]])
    t_lo, t_hi = float(times.min()), float(times.max())
    step = max(KNOT_SPACING_S, (t_hi - t_lo) / (MAX_KNOTS - 1))
    count = int(np.floor((t_hi - t_lo) / step)) + 2
    knots = t_lo + step * np.arange(count)
    n = len(drones) * count * 2
    states = {d: clock_of(d, t_lo) for d in drones}

    def interp(t: float) -> tuple[int, float]:
        k = min(int((t - t_lo) // step), count - 2)
        return k, t - knots[k]

    design = np.zeros((len(receivers), n))
    extra = np.zeros(len(receivers))
    col = {d: i * count * 2 for i, d in enumerate(drones)}
    for j, ((a, b), t) in enumerate(zip(receivers, stamps_s, strict=True)):
        if b is None:
            continue
        for d, sign in ((a, 1.0), (b, -1.0)):
            if d in col:
                k, tau = interp(float(t))
                c = col[d] + 2 * k
                design[j, c] += sign
                design[j, c + 1] += sign * tau
                s = states[d]
                q1, q2 = s.offset_density_m_per_sqrt_s**2, s.rate_density_m_s_per_sqrt_s**2
                extra[j] += q1 * tau + q2 * tau**3 / 3.0
    rows, rhs = _process_rows(drones, knots, states, col, n)
    sync_rows, sync_rhs = _sync_rows(syncs, col, knots, t_lo, step, count, n)
    return ClockDesign(
        drones,
        knots,
        design,
        extra,
        np.vstack([rows, sync_rows]),
        np.concatenate([rhs, sync_rhs]),
    )


def _whitener(cov: np.ndarray) -> np.ndarray:
    """``L⁻¹`` with ``cov = L Lᵀ`` (floored: a zero variance is a stiff, not singular, row)."""
    cov = np.array(cov, dtype=float)
    cov[np.diag_indices(2)] = np.maximum(np.diag(cov), MIN_PROCESS_VAR_M2)
    return np.linalg.inv(np.linalg.cholesky(cov))


def _process_rows(drones, knots, states, col, n) -> tuple[np.ndarray, np.ndarray]:
    """The first knot's prior and each transition, whitened: 2 rows each."""
    rows: list[np.ndarray] = []
    rhs: list[np.ndarray] = []
    for d in drones:
        s = states[d]
        w0 = _whitener(s.cov)
        r = np.zeros((2, n))
        r[:, col[d] : col[d] + 2] = w0
        rows.append(r)
        rhs.append(w0 @ np.array([s.offset_m, s.rate_m_s]))
        q1, q2 = s.offset_density_m_per_sqrt_s**2, s.rate_density_m_s_per_sqrt_s**2
        for k in range(knots.size - 1):
            dt = float(knots[k + 1] - knots[k])
            q = np.array(
                [[q1 * dt + q2 * dt**3 / 3.0, q2 * dt**2 / 2.0], [q2 * dt**2 / 2.0, q2 * dt]]
            )
            w = _whitener(q)
            phi = np.array([[1.0, dt], [0.0, 1.0]])
            r = np.zeros((2, n))
            c = col[d] + 2 * k
            r[:, c : c + 2] = -w @ phi
            r[:, c + 2 : c + 4] = w
            rows.append(r)
            rhs.append(np.zeros(2))
    return np.vstack(rows), np.concatenate(rhs)


def _sync_rows(syncs, col, knots, t_lo, step, count, n) -> tuple[np.ndarray, np.ndarray]:
    """ClockOffset rows: ``c·δ_drone(t) − c·δ_peer(t) = c·offset_s``, whitened."""
    rows, rhs = [], []
    for s in syncs:
        r = np.zeros(n)
        k = min(int((s.stamp - t_lo) // step), count - 2)
        tau = s.stamp - knots[k]
        for d, sign in ((s.drone, 1.0), (s.peer, -1.0)):
            if d is not None and d in col:
                r[col[d] + 2 * k] += sign
                r[col[d] + 2 * k + 1] += sign * tau
        if not r.any():
            continue
        sigma_m = SPEED_OF_LIGHT_M_S * s.sigma_s
        rows.append(r / sigma_m)
        rhs.append(SPEED_OF_LIGHT_M_S * s.offset_s / sigma_m)
    if not rows:
        return np.zeros((0, n)), np.zeros(0)
    return np.vstack(rows), np.asarray(rhs)
