"""Placing unknown emitters from what the drones measured (never from ground truth).

An emitter is placed from the measurements held for it (TDOA, ranges, a partial prior) and the
*current estimate* of the receivers' positions: dead reckoning at first, the corrected
trajectories of the previous solve window later (see batch.py). The placement is a robust
(Cauchy) nonlinear least-squares fit from a grid of starts around the receivers, run for all
starts at once in NumPy. Distinct minima whose costs are within ``ambiguity_ratio`` are mirror
hypotheses: the emitter waits for geometry that tells them apart (drones moving), unless the
caller forces a choice at the end of the log.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rfgraph.config import InitParams
from rfgraph.estimation import fdoa_placement
from rfgraph.estimation.fit_rows import (
    RANGE_ROW,
    TDOA_ROW,
    FitRows,
    antenna_rows,
    mirror,
    prior_rows,
    residuals,
    residuals_xyz,
    whitened,
)
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement
from rfgraph.model import EmitterPrior

COARSE_ROWS, FINE_ROWS = 48, 400
"""Measurements (evenly spread) of the placement's first stage (every start) and second."""

CAUCHY_C = 3.0
"""Cauchy loss scale (sigmas) of the placement fit: late multipath arrivals barely pull it."""


@dataclass(frozen=True)
class Placement:
    """The outcome of trying to place one emitter."""

    position_m: np.ndarray | None
    """Base-frame position, or None when the emitter must wait."""
    sigma_m: float
    """Largest linearised position sigma of the fit (m); inf when not placed."""
    reason: str
    """Empty when placed; otherwise why not (one line)."""
    hypotheses: int = 1
    """Distinct minima found within the ambiguity ratio."""


def grid_starts(
    rows: FitRows, priors: tuple[np.ndarray, np.ndarray, np.ndarray], p: InitParams
) -> np.ndarray:
    pts = np.vstack([rows.a, rows.b])
    centre = pts.mean(axis=0)
    g = np.linspace(-p.search_radius_m, p.search_radius_m, p.grid_points)
    heights = sorted({0.0, float(centre[2]), float(pts[:, 2].min() - 50.0)})
    xs, ys, zs = np.meshgrid(centre[0] + g, centre[1] + g, heights, indexing="ij")
    starts = np.column_stack([xs.ravel(), ys.ravel(), zs.ravel()])
    axes, mean, _ = priors
    starts[:, axes] = mean  # known axes start at the prior
    return starts


def worth_trying(held: Sequence[Measurement], params: InitParams) -> bool:
    """Whether an emitter has enough measurements for a placement attempt (cheap: counts)."""
    n_tdoa = sum(m.kind == MeasurementKind.TDOA for m in held)
    n_range = sum(m.kind == MeasurementKind.RANGE for m in held)
    if n_tdoa + n_range == 0:  # heard only through FDOA (a continuous carrier)
        return fdoa_placement.worth_trying(held, params)
    return n_tdoa >= params.min_tdoa or n_range >= params.min_ranges


def place_emitter(
    measurements: Sequence[Measurement],
    pose_of: Callable[[int], np.ndarray],
    priors: Sequence[EmitterPrior] = (),
    params: InitParams | None = None,
    *,
    force: bool = False,
) -> Placement:
    """Place one emitter from its measurements and the receivers' current positions.

    Args:
        measurements: the emitter's TDOA and range measurements (others are ignored).
        pose_of: a receiver pose key's 4x4 ``base_T_body`` at the current estimate (the
            antennas are there and at the measurements' ``levers`` on it).
        priors: the emitter's EmitterPriors (null axes carry nothing).
        params: thresholds and the search grid.
        force: take the best hypothesis even when ambiguous, and accept fewer measurements
            than the minimum (the end of the log); a fit that leaves the position
            unresolved is refused all the same.

    Returns:
        A Placement; ``position_m`` is None when the emitter must wait (``reason`` says why).
    """
    p = params or InitParams()
    rows = antenna_rows(measurements, pose_of)
    pri = prior_rows(priors)
    n_tdoa = int(np.sum(rows.kind == TDOA_ROW))
    n_range = int(np.sum(rows.kind == RANGE_ROW))
    if pri[0].size and len(set(pri[0].tolist())) == 3 and not (n_tdoa or n_range):
        # A fully known prior is a placement of its own.
        pos = np.zeros(3)
        pos[pri[0]] = pri[1]
        return Placement(pos, float(pri[2].max()), "")
    if n_tdoa + n_range == 0 and any(m.kind == MeasurementKind.FDOA for m in measurements):
        fit = fdoa_placement.place_from_fdoa(measurements, pose_of, priors, p, force=force)
        return Placement(fit.position_m, fit.sigma_m, fit.reason, fit.hypotheses)
    enough = n_tdoa >= p.min_tdoa or n_range >= p.min_ranges
    if not enough and not (force and n_tdoa + n_range + pri[0].size >= 3):
        return Placement(None, np.inf, f"too few measurements ({n_tdoa} TDOA, {n_range} ranges)")
    if n_tdoa + n_range == 0:
        return Placement(None, np.inf, "no TDOA or range measurements")
    # Stage 1: every start on a subsample; stage 2: the distinct survivors on (more) rows.
    e = grid_starts(rows, pri, p)
    coarse = rows.subsample(COARSE_ROWS)
    e, cost = _descend(coarse, pri, e, 10)
    keep = [i for i, _ in distinct_minima(e, cost)[:6]]
    return _second_stage(rows, pri, p, e[keep], force=force)


def refit_emitter(
    measurements: Sequence[Measurement],
    pose_of: Callable[[int], np.ndarray],
    priors: Sequence[EmitterPrior],
    estimate_m: np.ndarray,
    params: InitParams | None = None,
) -> Placement:
    """Fit a placed emitter again from its estimate and from the estimate's mirror in the
    plane of the receivers: :func:`place_emitter`'s second stage alone (no grid of starts,
    about a third of its cost), forced (the best minimum, ambiguous or not), with the same
    checks on the result. For re-checks of an emitter that the graph may hold in a flat
    valley away from where its measurements put it, or on the wrong side of the team."""
    p = params or InitParams()
    rows = antenna_rows(measurements, pose_of)
    if rows.value.size == 0:
        return Placement(None, np.inf, "no TDOA or range measurements")
    x0 = np.asarray(estimate_m, dtype=float).reshape(3)
    mirrored = mirror(rows, x0)
    starts = np.vstack([x0] if mirrored is None else [x0, mirrored])
    return _second_stage(rows, prior_rows(priors), p, starts, force=True)


def _second_stage(
    rows: FitRows, pri: tuple, p: InitParams, starts: np.ndarray, *, force: bool
) -> Placement:
    """Descend from ``starts`` on up to FINE_ROWS rows and judge the best minimum: its
    sigma, whether its range is resolved, and (unless ``force``) its rivals."""
    fine = rows.subsample(FINE_ROWS)
    if len(starts):
        e, cost = _descend(fine, pri, starts, 25)
    if not len(starts) or not np.isfinite(cost).any():  # sigmas so small they overflow
        return Placement(None, np.inf, "no finite fit (a measurement sigma too small?)")
    rows = fine
    best = int(np.nanargmin(np.where(np.isfinite(cost), cost, np.nan)))
    minima = distinct_minima(e, cost)
    rivals = [c for i, c in minima if i != best and c < p.ambiguity_ratio * cost[best] + 1.0]
    H = _information(rows, pri, e[best])
    try:
        cov = np.linalg.inv(H)
        sigma = float(np.sqrt(np.max(np.linalg.eigvalsh(cov))))
    except np.linalg.LinAlgError:
        sigma = np.inf
    if not np.isfinite(sigma) or sigma <= 0:
        return Placement(None, np.inf, "geometry leaves the emitter unconstrained")
    if not _range_resolved(rows, pri, e[best], cost[best]):
        return Placement(
            None, sigma, "range not resolved (receivers too close together for its distance)"
        )
    if sigma > p.max_sigma_m:
        return Placement(None, sigma, f"poorly constrained (sigma {sigma:.0f} m)")
    if rivals and not force:
        return Placement(
            None, sigma, "ambiguous: mirror solutions fit equally well", hypotheses=1 + len(rivals)
        )
    return Placement(e[best].copy(), sigma, "", hypotheses=1 + len(rivals))


def placement_cost(
    measurements: Sequence[Measurement],
    pose_of: Callable[[int], np.ndarray],
    priors: Sequence[EmitterPrior],
    positions_m: np.ndarray,
) -> np.ndarray:
    """The placement fit's robust cost (:func:`place_emitter`'s, on the same rows) at each
    of the emitter positions ``positions_m`` (k, 3): to compare a fit with an estimate."""
    rows = antenna_rows(measurements, pose_of).subsample(FINE_ROWS)
    return _cost(rows, prior_rows(priors), np.asarray(positions_m, dtype=float).reshape(-1, 3))


RAY_SCALES = (0.5, 0.7, 1.4, 2.0, 3.0)
RAY_MIN_COST_RISE = 25.0
"""A placement counts only if moving it along the line of sight from the receivers by any of
RAY_SCALES costs more than this (a 5-sigma rise): otherwise the data give a bearing, not a
position (small aperture, far emitter) and the local Hessian's sigma would be optimistic."""


def _range_resolved(rows: FitRows, pri: tuple, e: np.ndarray, best_cost: float) -> bool:
    centre = np.vstack([rows.a, rows.b]).mean(axis=0)
    ray = e - centre
    if np.linalg.norm(ray) < 1e-6:
        return True
    probes = centre[None, :] + np.asarray(RAY_SCALES)[:, None] * ray[None, :]
    return bool(np.all(_cost(rows, pri, probes) - best_cost > RAY_MIN_COST_RISE))


DESCENT_RTOL = 1e-9
"""A descent stops early once two steps in a row lower no start's cost by more than this
(relative): the starts have converged, and further steps only cost time (an online
placement attempt is one of the slowest parts of an update)."""


def _descend(rows: FitRows, pri: tuple, e: np.ndarray, iterations: int):
    lam = np.full(len(e), 1e-3)
    r, *J = residuals_xyz(rows, e)
    cost = _robust_cost(r, pri, e)
    still = 0
    for _ in range(iterations):
        before = cost
        e, r, J, cost, lam = _lm_step(rows, pri, e, r, J, cost, lam)
        if np.all(np.isfinite(before)) and np.all(before - cost <= DESCENT_RTOL * (1.0 + cost)):
            still += 1
            if still == 2:
                break
        else:
            still = 0
    return e, cost


def _robust_cost(r: np.ndarray, pri: tuple, e: np.ndarray) -> np.ndarray:
    """The Cauchy cost of whitened residuals r (k, m) at positions e (k, 3), with priors."""
    c = np.sum(CAUCHY_C**2 * np.log1p((r / CAUCHY_C) ** 2), axis=1)
    axes, mean, sig = pri
    if axes.size:
        c = c + np.sum(((e[:, axes] - mean) / sig) ** 2, axis=1)
    return c


def _cost(rows: FitRows, pri: tuple, e: np.ndarray) -> np.ndarray:
    return _robust_cost(whitened(rows, e), pri, e)


def _lm_step(
    rows: FitRows,
    pri: tuple,
    e: np.ndarray,
    r: np.ndarray,
    J: list[np.ndarray],
    cost: np.ndarray,
    lam: np.ndarray,
):
    """One IRLS Levenberg-Marquardt step of every start at once, from the residuals r and
    Jacobians J (one (k, m) array per coordinate) at e; returns them at the new positions
    (a candidate's are computed once, for its cost, and kept if it is taken: one evaluation
    per step)."""
    w = 1.0 / (1.0 + (r / CAUCHY_C) ** 2)  # Cauchy IRLS weights
    wJ = [j * w for j in J]
    H = np.empty((len(e), 3, 3))
    for i in range(3):
        for k in range(i, 3):
            H[:, i, k] = H[:, k, i] = np.einsum("km,km->k", wJ[i], J[k])
    g = np.stack([np.einsum("km,km->k", r, wj) for wj in wJ], axis=1)
    axes, mean, sig = pri
    for ax, mu, s in zip(axes, mean, sig, strict=True):
        H[:, ax, ax] += 1.0 / s**2
        g[:, ax] += (e[:, ax] - mu) / s**2
    diag = np.einsum("kii->ki", H)
    Hd = H + (lam[:, None] * (diag + 1e-9))[:, :, None] * np.eye(3)[None]
    step = -np.linalg.solve(Hd, g[..., None])[..., 0]
    cand = e + step
    r_c, *J_c = residuals_xyz(rows, cand)
    new_cost = _robust_cost(r_c, pri, cand)
    ok = new_cost < cost
    keep = ok[:, None]
    e = np.where(keep, cand, e)
    r = np.where(keep, r_c, r)
    J = [np.where(keep, jc, j) for jc, j in zip(J_c, J, strict=True)]
    cost = np.where(ok, new_cost, cost)
    lam = np.where(ok, lam * 0.3, lam * 10.0)
    return e, r, J, cost, np.clip(lam, 1e-9, 1e9)


def _information(rows: FitRows, pri: tuple, e: np.ndarray) -> np.ndarray:
    r, J = residuals(rows, e[None])
    w = 1.0 / (1.0 + (r[0] / CAUCHY_C) ** 2)
    H = (J[0] * w[:, None]).T @ J[0]
    axes, _, sig = pri
    for ax, s in zip(axes, sig, strict=True):
        H[ax, ax] += 1.0 / s**2
    return H


def distinct_minima(
    e: np.ndarray, cost: np.ndarray, sep_m: float = 10.0
) -> list[tuple[int, float]]:
    """Indices and costs of the distinct local minima the starts reached, best first."""
    order = np.array([i for i in np.argsort(cost) if np.isfinite(cost[i])], dtype=int)
    if order.size == 0:
        return []
    pts = e[order]
    covered = np.zeros(order.size, dtype=bool)
    kept: list[int] = []
    for j in range(order.size):  # greedy, best first: a start near a kept minimum is its basin
        if not covered[j]:
            kept.append(int(order[j]))
            covered |= np.linalg.norm(pts - pts[j], axis=1) <= sep_m
    return [(i, float(cost[i])) for i in kept]
