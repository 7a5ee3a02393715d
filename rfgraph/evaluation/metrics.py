"""Accuracy metrics of an estimate against ground truth: ATE, emitter error, NEES.

Everything here works on plain NumPy arrays (stamps in seconds, positions in metres, base
frame), so it can be used on any trajectory, not only on a :class:`rfgraph.results.Result`.
Truth comes as :class:`rfgraph.model.Truth` records and is used for evaluation only.

The chi-square band of a mean NEES, :func:`nees_bounds`, is :mod:`rfgraph.evaluation.chi2`'s
(re-exported here).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from rfgraph.errors import RecordError
from rfgraph.evaluation.chi2 import chi2_quantile, nees_bounds  # noqa: F401  (re-exported)
from rfgraph.model import Truth
from rfgraph.results import Result

MAX_TRUTH_M = 1e7
"""Truth further than this from the base origin (m; 10 000 km) cannot be a flight's: such
records (a corrupted log) are left out of every metric, and :func:`evaluate` warns of them
(squared, such values overflow and spoil every figure they enter)."""

DroneTracks = dict[str, tuple[np.ndarray, np.ndarray]]
"""Per drone: (stamps (n,) in s, ascending; positions (n, 3) in m, base frame)."""


def truth_tracks(truths: Iterable[Truth]) -> tuple[DroneTracks, dict[str, np.ndarray]]:
    """Split Truth records into drone tracks and emitter positions.

    Args:
        truths: Truth records in any order.

    Records that :func:`usable_truth` refuses are left out.

    Returns:
        ``(drones, emitters)``: ``drones[id] = (stamps_s (n,), base_p_m (n, 3))`` sorted by
        stamp (stable, so repeated stamps keep their log order); ``emitters[id]`` is the (3,)
        position in metres. Emitters are static: several Truth records of one emitter are
        averaged.
    """
    drone_rows: dict[str, list[tuple[float, tuple[float, float, float]]]] = {}
    emitter_rows: dict[str, list[tuple[float, float, float]]] = {}
    for t in truths:
        if not usable_truth(t):
            continue
        if t.drone is not None:
            drone_rows.setdefault(t.drone, []).append((t.stamp, t.base_p_m))
        elif t.emitter is not None:
            emitter_rows.setdefault(t.emitter, []).append(t.base_p_m)
    drones: DroneTracks = {}
    for drone, rows in drone_rows.items():
        stamps = np.array([r[0] for r in rows], dtype=float)
        positions = np.array([r[1] for r in rows], dtype=float).reshape(-1, 3)
        order = np.argsort(stamps, kind="stable")
        drones[drone] = (stamps[order], positions[order])
    emitters = {e: np.mean(np.array(rows, dtype=float), axis=0) for e, rows in emitter_rows.items()}
    return drones, emitters


def usable_truth(truth: Truth) -> bool:
    """Whether a Truth record can enter a metric: finite stamp and position, the position
    within MAX_TRUTH_M of the base origin."""
    p = truth.base_p_m
    return (
        math.isfinite(truth.stamp)
        and all(math.isfinite(v) for v in p)
        and max(abs(v) for v in p) <= MAX_TRUTH_M
    )


def _track(name: str, stamps: np.ndarray, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(stamps, dtype=float).reshape(-1)
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] != s.shape[0]:
        raise RecordError(
            f"{name}: positions must be ({s.shape[0]}, 3) to match the stamps, got {p.shape}"
        )
    return s, p


def interpolate_positions(
    stamps: np.ndarray, positions: np.ndarray, query_stamps: np.ndarray
) -> np.ndarray:
    """Linearly interpolate a track at other stamps.

    Args:
        stamps: (n,) ascending stamps of the track, seconds.
        positions: (n, 3) positions at those stamps, metres.
        query_stamps: (m,) stamps to evaluate at, seconds.

    Returns:
        (m, 3) positions, metres; rows of query stamps outside ``[stamps[0], stamps[-1]]``
        (or all rows, for an empty track) are NaN.
    """
    s, p = _track("interpolate_positions", stamps, positions)
    q = np.asarray(query_stamps, dtype=float).reshape(-1)
    out = np.full((q.shape[0], 3), np.nan)
    if s.shape[0] == 0:
        return out
    for axis in range(3):
        out[:, axis] = np.interp(q, s, p[:, axis], left=np.nan, right=np.nan)
    return out


def align_rigid(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform (rotation, translation; no scale) of source onto target.

    Umeyama's method without scale: minimises ``sum |target_i - (R source_i + t)|^2``.

    Args:
        source: (n, 3) points, metres.
        target: (n, 3) corresponding points, metres.

    Returns:
        ``(R (3, 3), t (3,))`` with ``det(R) = +1``.
    """
    src = np.asarray(source, dtype=float)
    dst = np.asarray(target, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or src.shape[0] == 0:
        raise RecordError(
            f"align_rigid needs two equal (n, 3) arrays, n > 0, got {src.shape}, {dst.shape}"
        )
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise RecordError("align_rigid: the points must be finite")
    # Centred on the target's first point, the products stay far from overflow for any
    # coordinates a flight can have; beyond that, SVD could not converge (LinAlgError).
    scale = max(float(np.max(np.abs(src - src[0]))), float(np.max(np.abs(dst - dst[0]))), 1.0)
    if scale > 1e150:
        raise RecordError(f"align_rigid: the points spread over {scale:.3g} m")
    mu_src, mu_dst = src.mean(axis=0), dst.mean(axis=0)
    cov = (dst - mu_dst).T @ (src - mu_src) / src.shape[0]
    u, _, vt = np.linalg.svd(cov)
    d = np.eye(3)
    d[2, 2] = np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0
    rotation = u @ d @ vt
    return rotation, mu_dst - rotation @ mu_src


def position_errors_m(
    est_stamps: np.ndarray,
    est_positions: np.ndarray,
    truth_stamps: np.ndarray,
    truth_positions: np.ndarray,
) -> np.ndarray:
    """Euclidean position error at each estimate stamp (truth interpolated), metres.

    Returns:
        (n,) errors; NaN where the estimate stamp lies outside the truth's span.
    """
    s, p = _track("estimate", est_stamps, est_positions)
    truth = interpolate_positions(truth_stamps, truth_positions, s)
    return np.linalg.norm(p - truth, axis=1)


def ate_m(
    est_stamps: np.ndarray,
    est_positions: np.ndarray,
    truth_stamps: np.ndarray,
    truth_positions: np.ndarray,
    *,
    align: bool = False,
) -> float:
    """Absolute trajectory error: RMS position error at the estimate stamps, metres.

    Truth is linearly interpolated at the estimate stamps; estimate stamps outside the truth's
    span are ignored.

    Args:
        est_stamps: (n,) estimate stamps, seconds.
        est_positions: (n, 3) estimated positions, metres.
        truth_stamps: (m,) ascending truth stamps, seconds.
        truth_positions: (m, 3) true positions, metres.
        align: first apply the least-squares rigid alignment (SE(3), no scale) of the
            estimate onto the truth (:func:`align_rigid`); this measures the shape of the
            trajectory, not where it sits in the base frame.

    Returns:
        The RMS error in metres, or NaN when no estimate stamp lies within the truth's span.
    """
    s, p = _track("estimate", est_stamps, est_positions)
    truth = interpolate_positions(truth_stamps, truth_positions, s)
    with np.errstate(invalid="ignore"):  # NaN rows (outside the truth's span) are dropped
        valid = np.all(np.isfinite(truth) & np.isfinite(p) & (np.abs(p) <= MAX_TRUTH_M), axis=1)
    if not np.any(valid):
        return math.nan
    p, truth = p[valid], truth[valid]
    if align:
        rotation, translation = align_rigid(p, truth)
        p = p @ rotation.T + translation
    return float(np.sqrt(np.mean(np.sum((p - truth) ** 2, axis=1))))


def emitter_errors_m(result: Result, truth_emitters: dict[str, np.ndarray]) -> dict[str, float]:
    """Euclidean position error of every emitter with status ok that has a truth, metres."""
    errors: dict[str, float] = {}
    for emitter, est in result.emitters.items():
        if est.status != "ok" or est.base_p_emitter_m is None or emitter not in truth_emitters:
            continue
        diff = np.asarray(est.base_p_emitter_m, dtype=float) - truth_emitters[emitter]
        errors[emitter] = float(np.linalg.norm(diff))
    return errors


def nees(error: np.ndarray, covariance: np.ndarray) -> float:
    """Normalised estimation error squared ``e^T P^-1 e`` (dimensionless).

    Args:
        error: (k,) estimate minus truth (e.g. metres).
        covariance: (k, k) covariance of the estimate, symmetric positive definite (e.g. m^2).

    Raises:
        RecordError: on mismatched shapes or a covariance that is not positive definite.
    """
    e = np.asarray(error, dtype=float).reshape(-1)
    cov = np.asarray(covariance, dtype=float)
    if cov.shape != (e.shape[0], e.shape[0]):
        raise RecordError(f"nees: covariance must be {(e.shape[0],) * 2}, got {cov.shape}")
    try:
        chol = np.linalg.cholesky(0.5 * (cov + cov.T))
    except np.linalg.LinAlgError:
        raise RecordError(
            f"nees: covariance is not positive definite (eigenvalues {np.linalg.eigvalsh(cov)})"
        ) from None
    whitened = np.linalg.solve(chol, e)
    return float(whitened @ whitened)


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def evaluate(result: Result, truths: Iterable[Truth]) -> dict[str, Any]:
    """Every metric of a result against ground truth, as a JSON-ready dict.

    Returns:
        ``ate_m`` {drone: RMS position error, m}, ``ate_aligned_m`` {drone: same after a
        per-drone rigid alignment, m} (drones with status ok and a truth track; null when
        the estimate does not overlap the truth in time), ``emitter_error_m`` {emitter: m},
        ``emitter_nees`` {emitter: NEES of its position against its 3x3 covariance},
        ``mean_nees`` (null without any NEES) and ``nees_bounds_95`` (the 95 % bounds of
        that mean for a consistent estimator, null without any NEES); ``clocks`` only when
        the result has receiver clocks and the truth their offsets
        (:func:`rfgraph.evaluation.clock_metrics.evaluate_clocks`); and ``warnings`` (a list
        of lines) only when some Truth records were left out (:func:`usable_truth`).
    """
    truths = list(truths)
    truth_drones, truth_emitters = truth_tracks(truths)
    ate: dict[str, float | None] = {}
    ate_aligned: dict[str, float | None] = {}
    for drone, traj in result.drones.items():
        if traj.status != "ok" or drone not in truth_drones or len(traj.stamps_s) == 0:
            continue
        ts, tp = truth_drones[drone]
        ate[drone] = _finite_or_none(ate_m(traj.stamps_s, traj.base_p_body_m, ts, tp))
        ate_aligned[drone] = _finite_or_none(
            ate_m(traj.stamps_s, traj.base_p_body_m, ts, tp, align=True)
        )
    errors = emitter_errors_m(result, truth_emitters)
    emitter_nees: dict[str, float] = {}
    for emitter in errors:
        est = result.emitters[emitter]
        if est.covariance_m2 is None or est.base_p_emitter_m is None:
            continue
        try:
            diff = np.asarray(est.base_p_emitter_m, dtype=float) - truth_emitters[emitter]
            emitter_nees[emitter] = nees(diff, est.covariance_m2)
        except RecordError:
            continue  # a degenerate covariance has no NEES; the error is still reported
    mean = float(np.mean(list(emitter_nees.values()))) if emitter_nees else None
    bounds = list(nees_bounds(len(emitter_nees))) if emitter_nees else None
    out: dict[str, Any] = {
        "ate_m": ate,
        "ate_aligned_m": ate_aligned,
        "emitter_error_m": errors,
        "emitter_nees": emitter_nees,
        "mean_nees": mean,
        "nees_bounds_95": bounds,
    }
    if result.clocks:  # a v1 result's evaluation is unchanged: no key at all
        from rfgraph.evaluation.clock_metrics import evaluate_clocks

        clocks = evaluate_clocks(result, truths)
        if clocks is not None:
            out["clocks"] = clocks
    skipped = sum(not usable_truth(t) for t in truths)
    if skipped:
        out["warnings"] = [
            f"{skipped} Truth record(s) not finite or beyond {MAX_TRUTH_M:g} m of the base "
            "left out of the evaluation"
        ]
    return out
