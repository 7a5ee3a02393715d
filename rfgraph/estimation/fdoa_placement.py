"""Placing an emitter heard only through FDOA (a continuous carrier: no arrival times).

The zero-Doppler-difference surfaces of a pair move with the team, so over a flight the
FDOA of an emitter fix it, but the cost has several basins. As for TDOA
(:mod:`rfgraph.estimation.placement`), the fit is a robust (Cauchy) least squares from a grid
of starts around the receivers, every start at once in NumPy, on the receivers' *current*
positions and their measured velocities (the velocity each Odometry gives, rotated by the
current pose: the nuisance variables are not solved yet). Distinct minima within
``ambiguity_ratio`` are rival hypotheses: the emitter waits, unless the caller forces a
choice at the end of the log.

Unobservable, with the reason, whatever the fit says:

- receivers that stay on one line (a formation flying along it): every FDOA is symmetric
  under rotations about that line, so the emitter is fixed only to a circle around it;
- receivers that do not move: no Doppler at all.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rfgraph.config import InitParams
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement
from rfgraph.model import EmitterPrior

CAUCHY_C = 3.0
"""Cauchy loss scale (sigmas), as the TDOA placement's."""

COARSE_ROWS, FINE_ROWS = 64, 400
"""Measurements (evenly spread) of the first stage (every start) and of the second."""

EXTRA_GRID = 4
"""Starts per horizontal axis beyond the TDOA grid's: the FDOA cost has more basins."""

LINE_SPREAD_M, LINE_RATIO = 2.0, 0.05
"""Receivers whose positions stay within this RMS distance (m) of one line, or within this
fraction of their RMS extent along it, are a formation along it (FDOA is then symmetric about
the line). The ratio is for odometry drift: a 300 m line dead-reckoned with 0.002 rad of yaw
noise per step bends by ~13 m (2.5 % of its RMS extent) before anything corrects it."""

STILL_M_S = 0.2
"""Receivers slower than this (m/s, RMS) hear no Doppler worth the name."""

FORMATION = (
    "unobservable: the receivers fly in formation along one line (FDOA is symmetric about it)"
)
STILL = "unobservable: the receivers do not move (no Doppler)"


@dataclass(frozen=True)
class FdoaFit:
    """What :func:`place_from_fdoa` found (the fields of
    :class:`rfgraph.estimation.placement.Placement`, which wraps it)."""

    position_m: np.ndarray | None
    sigma_m: float
    reason: str
    hypotheses: int = 1


def distinct_minima(
    e: np.ndarray, cost: np.ndarray, sep_m: float = 10.0
) -> list[tuple[int, float]]:
    """Indices and costs of the distinct minima the starts reached, best first (greedy: a
    start within ``sep_m`` of a better one is in its basin)."""
    order = [int(i) for i in np.argsort(cost) if np.isfinite(cost[i])]
    kept: list[int] = []
    for i in order:
        if all(np.linalg.norm(e[i] - e[j]) > sep_m for j in kept):
            kept.append(i)
    return [(i, float(cost[i])) for i in kept]


@dataclass(frozen=True)
class FdoaRows:
    """One row per FDOA: antennas a, b (m), base velocities a, b (m/s), value, sigma (m/s)."""

    pa: np.ndarray
    pb: np.ndarray
    va: np.ndarray
    vb: np.ndarray
    value: np.ndarray
    sigma: np.ndarray

    def subsample(self, n: int) -> FdoaRows:
        if self.value.size <= n:
            return self
        idx = np.linspace(0, self.value.size - 1, n).round().astype(int)
        return FdoaRows(
            *(x[idx] for x in (self.pa, self.pb, self.va, self.vb, self.value, self.sigma))
        )


def fdoa_rows(
    measurements: Sequence[Measurement], pose_of: Callable[[int], np.ndarray]
) -> FdoaRows:
    """The rows of the FDOA measurements (others are skipped) at the current poses."""
    cols: list[list[np.ndarray]] = [[], [], [], []]
    value, sigma = [], []
    for m in measurements:
        if m.kind != MeasurementKind.FDOA or m.doppler is None:
            continue
        for i in range(2):
            T = np.asarray(pose_of(m.pose_keys[i]), dtype=float)
            lever = m.levers[i] if m.levers else None
            p = T[:3, 3] if lever is None else T[:3, 3] + T[:3, :3] @ np.asarray(lever)
            cols[i].append(p)
            cols[2 + i].append(T[:3, :3] @ np.asarray(m.doppler.key_v_body_m_s[i]))
        value.append(m.value)
        sigma.append(m.sigma_m)
    if not value:
        z = np.zeros((0, 3))
        return FdoaRows(z, z, z, z, np.zeros(0), np.zeros(0))
    a = [np.asarray(c, dtype=float) for c in cols]
    return FdoaRows(a[0], a[1], a[2], a[3], np.asarray(value), np.asarray(sigma))


def _rate(p: np.ndarray, v: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range rates (k, m) of antennas p (m, 3) moving at v to emitters e (k, 3), and their
    gradients with respect to e (k, m, 3)."""
    d = p[None, :, :] - e[:, None, :]
    r = np.maximum(np.linalg.norm(d, axis=2), 1e-9)
    u = d / r[..., None]
    rate = np.einsum("kmi,mi->km", u, v)
    grad = -(v[None] - u * rate[..., None]) / r[..., None]
    return rate, grad


def whitened_residuals(rows: FdoaRows, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whitened residuals (k, m) at emitter positions e (k, 3) and their Jacobians (k, m, 3)."""
    ra, ga = _rate(rows.pa, rows.va, e)
    rb, gb = _rate(rows.pb, rows.vb, e)
    return (ra - rb - rows.value) / rows.sigma, (ga - gb) / rows.sigma[None, :, None]


def _prior_terms(priors: Sequence[EmitterPrior]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    axes, mean, sig = [], [], []
    for pr in priors:
        for i, s in enumerate(pr.sigma_m):
            if s is not None:
                axes.append(i)
                mean.append(pr.base_p_emitter_m[i])
                sig.append(s)
    return np.asarray(axes, dtype=int), np.asarray(mean), np.asarray(sig)


def _cost(rows: FdoaRows, pri: tuple, e: np.ndarray) -> np.ndarray:
    r, _ = whitened_residuals(rows, e)
    c = np.sum(CAUCHY_C**2 * np.log1p((r / CAUCHY_C) ** 2), axis=1)
    axes, mean, sig = pri
    if axes.size:
        c = c + np.sum(((e[:, axes] - mean) / sig) ** 2, axis=1)
    return c


def _descend(rows: FdoaRows, pri: tuple, e: np.ndarray, iterations: int):
    """Levenberg-Marquardt with Cauchy IRLS weights, every start at once."""
    lam = np.full(len(e), 1e-2)
    cost = _cost(rows, pri, e)
    axes, mean, sig = pri
    for _ in range(iterations):
        r, J = whitened_residuals(rows, e)
        w = 1.0 / (1.0 + (r / CAUCHY_C) ** 2)
        H = np.einsum("km,kmi,kmj->kij", w, J, J)
        g = np.einsum("km,km,kmi->ki", w, r, J)
        for ax, mu, s in zip(axes, mean, sig, strict=True):
            H[:, ax, ax] += 1.0 / s**2
            g[:, ax] += (e[:, ax] - mu) / s**2
        diag = np.einsum("kii->ki", H)
        Hd = H + (lam[:, None] * (diag + 1e-9))[:, :, None] * np.eye(3)[None]
        step = -np.linalg.solve(Hd, g[..., None])[..., 0]
        cand = e + step
        new = _cost(rows, pri, cand)
        ok = new < cost
        e = np.where(ok[:, None], cand, e)
        cost = np.where(ok, new, cost)
        lam = np.clip(np.where(ok, lam * 0.3, lam * 10.0), 1e-9, 1e9)
    return e, cost


def _information(rows: FdoaRows, pri: tuple, e: np.ndarray) -> np.ndarray:
    r, J = whitened_residuals(rows, e[None])
    w = 1.0 / (1.0 + (r[0] / CAUCHY_C) ** 2)
    H = (J[0] * w[:, None]).T @ J[0]
    axes, _, sig = pri
    for ax, s in zip(axes, sig, strict=True):
        H[ax, ax] += 1.0 / s**2
    return H


def degenerate_motion(rows: FdoaRows) -> str | None:
    """The reason the receivers' motion cannot fix an emitter from FDOA, or None."""
    speeds = np.concatenate([rows.va, rows.vb])
    if np.sqrt(np.mean(np.sum(speeds**2, axis=1))) < STILL_M_S:
        return STILL
    pts = np.concatenate([rows.pa, rows.pb])
    centred = pts - pts.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s.size > 1 and s[1] < max(LINE_SPREAD_M * np.sqrt(len(pts)), LINE_RATIO * s[0]):
        return FORMATION
    return None


def _starts(rows: FdoaRows, pri: tuple, p: InitParams) -> np.ndarray:
    pts = np.vstack([rows.pa, rows.pb])
    centre = pts.mean(axis=0)
    g = np.linspace(-p.search_radius_m, p.search_radius_m, p.grid_points + EXTRA_GRID)
    heights = sorted({0.0, float(centre[2]), float(pts[:, 2].min() - 50.0)})
    xs, ys, zs = np.meshgrid(centre[0] + g, centre[1] + g, heights, indexing="ij")
    starts = np.column_stack([xs.ravel(), ys.ravel(), zs.ravel()])
    axes, mean, _ = pri
    starts[:, axes] = mean
    return starts


def worth_trying(held: Sequence[Measurement], params: InitParams) -> bool:
    """Enough FDOA for an attempt (``min_tdoa`` of them, as for TDOA)."""
    return sum(m.kind == MeasurementKind.FDOA for m in held) >= params.min_tdoa


def place_from_fdoa(
    measurements: Sequence[Measurement],
    pose_of: Callable[[int], np.ndarray],
    priors: Sequence[EmitterPrior] = (),
    params: InitParams | None = None,
    *,
    force: bool = False,
) -> FdoaFit:
    """Place an emitter from its FDOA measurements (see the module docstring).

    Args:
        measurements: the emitter's measurements (only FDOA are used).
        pose_of: a pose key's 4x4 ``base_T_body`` at the current estimate.
        priors: the emitter's EmitterPriors.
        params: thresholds and the search grid (``min_tdoa`` counts FDOA here).
        force: take the best hypothesis even when ambiguous (the end of the log).
    """
    p = params or InitParams()
    rows = fdoa_rows(measurements, pose_of)
    n = rows.value.size
    if n == 0:
        return FdoaFit(None, np.inf, "no TDOA, range or FDOA measurements")
    if n < p.min_tdoa and not (force and n >= 3):
        return FdoaFit(None, np.inf, f"too few measurements ({n} FDOA)")
    degenerate = degenerate_motion(rows)
    if degenerate is not None:
        return FdoaFit(None, np.inf, degenerate)
    pri = _prior_terms(priors)
    e, cost = _descend(rows.subsample(COARSE_ROWS), pri, _starts(rows, pri, p), 15)
    keep = [i for i, _ in distinct_minima(e, cost)[:8]]
    fine = rows.subsample(FINE_ROWS)
    e, cost = _descend(fine, pri, e[keep], 30)
    if not np.isfinite(cost).any():
        return FdoaFit(None, np.inf, "no finite fit (a measurement sigma too small?)")
    best = int(np.nanargmin(np.where(np.isfinite(cost), cost, np.nan)))
    minima = distinct_minima(e, cost)
    rivals = [c for i, c in minima if i != best and c < p.ambiguity_ratio * cost[best] + 1.0]
    try:
        sigma = float(
            np.sqrt(np.max(np.linalg.eigvalsh(np.linalg.inv(_information(fine, pri, e[best])))))
        )
    except np.linalg.LinAlgError:
        sigma = np.inf
    if not np.isfinite(sigma) or sigma <= 0:
        return FdoaFit(None, np.inf, "geometry leaves the emitter unconstrained")
    if sigma > p.max_sigma_m:
        return FdoaFit(None, sigma, f"poorly constrained (sigma {sigma:.0f} m)")
    if rivals and not force:
        return FdoaFit(
            None, sigma, "ambiguous: several positions fit the FDOA equally well",
            hypotheses=1 + len(rivals),
        )  # fmt: skip
    return FdoaFit(e[best].copy(), sigma, "", hypotheses=1 + len(rivals))


def predicted_fdoa(
    m: Measurement, pose_of: Callable[[int], np.ndarray], base_p_emitter_m: np.ndarray
) -> tuple[float, np.ndarray]:
    """What an FDOA measurement predicts (``ṙ_a − ṙ_b``, m/s) at the current poses and its
    measured velocities, and its gradient with respect to the emitter (for a gate)."""
    rows = fdoa_rows([m], pose_of)
    e = np.asarray(base_p_emitter_m, dtype=float).reshape(1, 3)
    ra, ga = _rate(rows.pa, rows.va, e)
    rb, gb = _rate(rows.pb, rows.vb, e)
    return float(ra[0, 0] - rb[0, 0]), ga[0, 0] - gb[0, 0]


def judge_fdoa_only(
    measurements: Sequence[Measurement], pose_of: Callable[[int], np.ndarray]
) -> str | None:
    """Why an emitter kept only through FDOA is unobservable, or None: the receivers'
    motion (:func:`degenerate_motion`), or no FDOA at all."""
    rows = fdoa_rows(measurements, pose_of)
    if rows.value.size == 0:
        return "no TDOA, range or FDOA measurement kept"
    return degenerate_motion(rows)
