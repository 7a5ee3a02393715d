"""The paper's two-step pipeline as a baseline estimator: no graph, closed forms and medians.

What "done as well as it can be" means here (every step uses only what the pipeline itself
would have in flight; Truth records are dropped on entry):

1. **Dead reckoning.** Each drone's odometry is anchored at its first PosePrior
   (``base_T_odom = base_T_body(prior) * odom_T_body(prior)^-1``) and composed, nothing else.
   When the drone has a barometer (Altitude), its vertical drift is removed: the offset
   ``altitude - z_dead_reckoned`` is smoothed by a centred moving average of
   ``altitude_window_s`` and added to z (a complementary filter; it does not lag in climbs).
   A drone without a PosePrior cannot be placed in the base frame: status "unobservable".
2. **Emitters, per emission.** The Tdoa messages of one emitter that share a stamp are one
   emission; the differences against the receiver that appears in most of its pairs are
   kept (other pairs are dropped). ``window_emissions`` consecutive emissions of the emitter
   are stacked into one nonlinear least-squares fix (multi-start grid, damped Gauss-Newton,
   then refits without the rows beyond 4 robust sigmas, so a late arrival does not spoil its
   window) from the dead-reckoned receiver positions: a 3-drone team gives 2 differences per
   emission for 3 unknowns, and the drones' motion between emissions supplies the missing
   geometry. The window length is a trade between geometry and drift (the figures behind
   the default: docs/decisions.md); the range to the emitter is what a window determines
   worst.
   With 4 or more receivers the paper locates each emission alone by its closed form
   (:func:`rfgraph.baselines.geometry.locate_tdoa`, Theorem 2); ``snapshot_only=True`` does exactly
   that, but the windows are the default because they locate emitters better with the
   paper's own noise (docs/decisions.md).
3. **Averaging.** The fixes of an emitter are combined by their geometric median (robust to
   bad snapshots and late arrivals); a fix with several candidates (mirror images) takes the
   one nearest the median of the best candidates. The covariance reported is the pipeline's
   own claim: the trimmed scatter of the fixes divided by their number (times pi/2, the
   median's efficiency), which assumes independent fixes (they share the drift, so it is
   optimistic and the NEES shows it).
4. **Team positions.** Where a drone has Range messages to located emitters, each epoch of
   ``epoch_s`` with at least 3 distinct emitters gives a trilateration
   (:func:`rfgraph.baselines.geometry.trilaterate`) of the drone's offset from its dead
    reckoning; that
   offset is then held until the next such epoch. Elsewhere the dead reckoning is kept. A
   drone with a barometer keeps its z and trilaterates only x, y (in 2-D, with the ranges
   projected): ground emitters seen from above fix the height about ten times worse.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from rfgraph.baselines.geometry import TdoaNoise, locate_tdoa, trilaterate
from rfgraph.errors import ConfigError, GeometryError
from rfgraph.model import Altitude, Odometry, PosePrior, Range, Record, Tdoa, Truth
from rfgraph.quaternions import matrix_from_quat, qconj, qmul
from rfgraph.results import DroneTrajectory, EmitterEstimate, Result, SolverReport


@dataclass(frozen=True)
class TwoStepParams:
    """Settings of the two-step baseline.

    Attributes:
        window_emissions: emissions stacked per fix (default 20, about 20 s at 1 Hz; see the module
            docstring).
        snapshot_only: locate each emission heard by 4 or more drones alone by the closed
            form (the paper's literal pipeline) instead of stacking windows; emissions with
            fewer receivers are still stacked (default False, see the module docstring).
        altitude_window_s: width of the moving average of the barometer-minus-dead-reckoning
            offset, s (default 10; 0 keeps the dead-reckoned z).
        epoch_s: width of the trilateration epochs, s (default 1).
        max_distance_m: fixes farther than this from the receivers' centroid are dropped, m
            (default 10 000: a runaway, not a position).
        grid_points: starts per horizontal axis of the stacked fix's multi-start grid
            (default 9).
        grid_radius_m: half-width of that grid around the receivers' centroid, m
            (default 1500).
        robust_rounds: refits of a stacked fix without its outlying rows (default 3).
        robust_sigmas: a row is outlying beyond this many robust residual scales
            (default 4).
    """

    window_emissions: int = 20
    snapshot_only: bool = False
    altitude_window_s: float = 10.0
    epoch_s: float = 1.0
    max_distance_m: float = 10_000.0
    grid_points: int = 9
    grid_radius_m: float = 1500.0
    robust_rounds: int = 3
    robust_sigmas: float = 4.0

    def __post_init__(self) -> None:
        if self.window_emissions < 2:
            raise ConfigError(
                f"TwoStepParams.window_emissions must be >= 2, got {self.window_emissions}"
            )
        for name in ("altitude_window_s", "epoch_s", "max_distance_m", "grid_radius_m"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0 or (v == 0 and name != "altitude_window_s"):
                raise ConfigError(f"TwoStepParams.{name} must be positive, got {v!r}")
        if self.grid_points < 2:
            raise ConfigError(f"TwoStepParams.grid_points must be >= 2, got {self.grid_points}")


# --------------------------------------------------------------------------- step 1


@dataclass(frozen=True)
class _Track:
    """A dead-reckoned trajectory in the base frame."""

    stamps_s: np.ndarray
    base_p_body_m: np.ndarray
    base_q_body_xyzw: np.ndarray

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """(n, 3) positions at stamps ``t_s`` (linear interpolation, clamped), m."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        return np.stack(
            [np.interp(t, self.stamps_s, self.base_p_body_m[:, i]) for i in range(3)], 1
        )


def dead_reckon(
    odometry: Sequence[Odometry],
    prior: PosePrior,
    altitude: Sequence[Altitude] = (),
    window_s: float = 0.0,
) -> _Track:
    """A drone's base-frame trajectory from its odometry anchored at a pose prior.

    Args:
        odometry: the drone's Odometry messages in stamp order (at least one).
        prior: its PosePrior; the odometry pose nearest the prior's stamp is mapped onto it.
        altitude: its Altitude messages; with ``window_s > 0`` they correct the z drift.
        window_s: moving-average width of that correction, s.

    Returns:
        The trajectory at the odometry stamps.
    """
    t = np.array([o.stamp for o in odometry])
    p_odom = np.array([o.odom_p_body_m for o in odometry])
    q_odom = np.array([o.odom_q_body_xyzw for o in odometry])
    k = int(np.argmin(np.abs(t - prior.stamp)))
    q_base_odom = qmul(np.asarray(prior.base_q_body_xyzw), qconj(q_odom[k]))
    rot = matrix_from_quat(q_base_odom)
    p_at_prior = np.array([np.interp(prior.stamp, t, p_odom[:, i]) for i in range(3)])
    offset = np.asarray(prior.base_p_body_m) - rot @ p_at_prior
    p_base = p_odom @ rot.T + offset
    q_base = qmul(np.broadcast_to(q_base_odom, q_odom.shape), q_odom)
    if altitude and window_s > 0:
        p_base[:, 2] += _altitude_offset(t, p_base[:, 2], altitude, window_s)
    return _Track(t, p_base, q_base / np.linalg.norm(q_base, axis=1, keepdims=True))


def _altitude_offset(
    t: np.ndarray, z: np.ndarray, altitude: Sequence[Altitude], window_s: float
) -> np.ndarray:
    """Smoothed (barometer - dead-reckoned z) at stamps ``t``, m."""
    ta = np.array([a.stamp for a in altitude])
    diff = np.array([a.altitude_m for a in altitude]) - np.interp(ta, t, z)
    cums = np.concatenate([[0.0], np.cumsum(diff)])
    lo = np.searchsorted(ta, ta - 0.5 * window_s, side="left")
    hi = np.searchsorted(ta, ta + 0.5 * window_s, side="right")
    smooth = (cums[hi] - cums[lo]) / np.maximum(hi - lo, 1)
    return np.interp(t, ta, smooth)


# --------------------------------------------------------------------------- step 2


@dataclass(frozen=True)
class _Emission:
    """One emission: pairs as (a, b, c*tdoa) rows with a and b receiver positions."""

    stamp: float
    p_a: np.ndarray  # (k, 3)
    p_b: np.ndarray  # (k, 3)
    d_m: np.ndarray  # (k,) |e - p_a| - |e - p_b|
    sigma_m: float  # the largest sigma of its messages


def _emissions(tdoas: list[Tdoa], tracks: dict[str, _Track]) -> list[_Emission]:
    """Group one emitter's Tdoa by stamp; keep the pairs that contain the main reference."""
    by_stamp: dict[float, list[Tdoa]] = {}
    for r in tdoas:
        if r.receiver_a in tracks and r.receiver_b in tracks:
            by_stamp.setdefault(r.stamp, []).append(r)
    out = []
    for stamp in sorted(by_stamp):
        group = by_stamp[stamp]
        ref = Counter(x for r in group for x in (r.receiver_a, r.receiver_b)).most_common(1)[0][0]
        rows: dict[str, float] = {}
        for r in group:  # one row per other receiver, oriented (other, ref)
            if r.receiver_b == ref:
                rows.setdefault(r.receiver_a, r.range_difference_m)
            elif r.receiver_a == ref:
                rows.setdefault(r.receiver_b, -r.range_difference_m)
        others = sorted(rows)
        p_ref = tracks[ref].at(np.array([stamp]))[0]
        p_a = np.array([tracks[o].at(np.array([stamp]))[0] for o in others]).reshape(-1, 3)
        p_b = np.broadcast_to(p_ref, p_a.shape).copy()
        sigma = max(r.sigma_m for r in group)
        out.append(_Emission(stamp, p_a, p_b, np.array([rows[o] for o in others]), sigma))
    return out


def _snapshot_candidates(em: _Emission) -> list[np.ndarray]:
    """locate_tdoa candidates (best first) of one emission; receivers[0] is the reference."""
    receivers = np.vstack([em.p_b[:1], em.p_a])
    try:
        fixes = locate_tdoa(receivers, em.d_m, noise=TdoaNoise.DIFFERENCE)
    except GeometryError:
        return []
    return [np.asarray(f.position) for f in fixes]


def _lm(x: np.ndarray, pa: np.ndarray, pb: np.ndarray, d: np.ndarray, iterations: int = 40):
    """Damped Gauss-Newton on ``|e - p_a| - |e - p_b| - d`` from every start in (s, 3) ``x``.

    Returns:
        The refined (s, 3) points and their (s,) costs (sum of squared residuals, m^2).
    """
    x = np.array(x, dtype=float)
    lam = np.full(len(x), 1e-3)

    def residuals(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        va, vb = e[:, None, :] - pa, e[:, None, :] - pb
        na, nb = np.linalg.norm(va, axis=2), np.linalg.norm(vb, axis=2)
        jac = va / np.maximum(na, 1e-9)[..., None] - vb / np.maximum(nb, 1e-9)[..., None]
        return na - nb - d, jac

    r, jac = residuals(x)
    cost = np.sum(r * r, axis=1)
    for _ in range(iterations):
        jtj = np.einsum("ski,skj->sij", jac, jac)
        grad = np.einsum("ski,sk->si", jac, r)
        scale = np.trace(jtj, axis1=1, axis2=2)[:, None, None] / 3.0 + 1e-12
        step = -np.linalg.solve(jtj + lam[:, None, None] * scale * np.eye(3), grad[..., None])
        x_new = x + step[..., 0]
        r_new, jac_new = residuals(x_new)
        cost_new = np.sum(r_new * r_new, axis=1)
        better = cost_new < cost
        x[better], r[better], jac[better], cost[better] = (
            x_new[better], r_new[better], jac_new[better], cost_new[better]
        )  # fmt: skip
        lam = np.where(better, lam * 0.3, lam * 10.0)
    return x, cost


def _stacked_fix(ems: list[_Emission], p: TwoStepParams) -> np.ndarray | None:
    """Least-squares emitter position from several emissions' range differences, m.

    Multi-start (a horizontal grid at ground level and at the team's height), then up to
    ``robust_rounds`` refits without the rows whose residual exceeds ``robust_sigmas`` times
    the larger of the residuals' robust scale (1.4826 MAD) and the messages' sigma: a late
    arrival is one such row.
    """
    pa = np.vstack([e.p_a for e in ems])
    pb = np.vstack([e.p_b for e in ems])
    d = np.concatenate([e.d_m for e in ems])
    sigma = max(e.sigma_m for e in ems)
    centre = np.vstack([pa, pb]).mean(axis=0)
    g = np.linspace(-p.grid_radius_m, p.grid_radius_m, p.grid_points)
    gx, gy, gz = np.meshgrid(g, g, [-centre[2], 0.0])
    x, cost = _lm(centre + np.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1), pa, pb, d)
    ok = np.isfinite(cost) & (np.linalg.norm(x - centre, axis=1) <= p.max_distance_m)
    if not np.any(ok):
        return None
    best = x[ok][int(np.argmin(cost[ok]))]
    keep = np.ones(len(d), dtype=bool)
    for _ in range(p.robust_rounds):
        r = np.linalg.norm(best - pa, axis=1) - np.linalg.norm(best - pb, axis=1) - d
        scale = max(1.4826 * float(np.median(np.abs(r[keep]))), sigma)
        new = np.abs(r) <= p.robust_sigmas * scale
        if np.array_equal(new, keep) or new.sum() < 4:
            break
        keep = new
        x1, _ = _lm(best[None], pa[keep], pb[keep], d[keep])
        best = x1[0]
    if not np.all(np.isfinite(best)) or np.linalg.norm(best - centre) > p.max_distance_m:
        return None
    return best


def geometric_median(points: np.ndarray, iterations: int = 100) -> np.ndarray:
    """Weiszfeld's geometric median of (n, 3) points, m (the mean when n <= 2)."""
    pts = np.asarray(points, dtype=float)
    x = np.median(pts, axis=0)
    if len(pts) <= 2:
        return pts.mean(axis=0)
    for _ in range(iterations):
        dist = np.maximum(np.linalg.norm(pts - x, axis=1), 1e-9)
        x_new = (pts / dist[:, None]).sum(axis=0) / np.sum(1.0 / dist)
        if np.linalg.norm(x_new - x) < 1e-6:
            return x_new
        x = x_new
    return x


def _combine(candidates: list[list[np.ndarray]]) -> tuple[np.ndarray, np.ndarray, int]:
    """Median of the fixes (candidate nearest the first median), its claimed covariance."""
    centre = geometric_median(np.array([c[0] for c in candidates]))
    chosen = np.array([min(c, key=lambda x: float(np.linalg.norm(x - centre))) for c in candidates])
    centre = geometric_median(chosen)
    dist = np.linalg.norm(chosen - centre, axis=1)
    kept = chosen[dist <= 3.0 * max(float(np.median(dist)), 1e-6)]
    n = len(kept)
    scatter = np.cov(kept.T) if n >= 4 else np.eye(3) * float(np.median(dist)) ** 2
    cov = scatter * (math.pi / 2.0) / max(n, 1) + np.eye(3) * 1e-6
    return centre, cov, len(chosen)


def locate_emitter(
    tdoas: list[Tdoa], tracks: dict[str, _Track], params: TwoStepParams
) -> EmitterEstimate | None:
    """Step 2-3 for one emitter: per-emission (or windowed) fixes, then their median."""
    ems = _emissions(tdoas, tracks)
    if not ems:
        return None
    emitter = tdoas[0].emitter
    candidates: list[list[np.ndarray]] = []
    window: list[_Emission] = []
    for em in ems:
        if params.snapshot_only and len(em.d_m) + 1 >= 4:
            cands = _snapshot_candidates(em)
        else:
            window.append(em)
            if len(window) < params.window_emissions:
                continue
            fix = _stacked_fix(window, params)
            window = []
            cands = [] if fix is None else [fix]
        centroid = np.vstack([em.p_a, em.p_b]).mean(axis=0)
        cands = [c for c in cands if np.linalg.norm(c - centroid) <= params.max_distance_m]
        if cands:
            candidates.append(cands)
    if len(window) >= 2 and (len(window) >= params.window_emissions // 2 or not candidates):
        fix = _stacked_fix(window, params)
        if fix is not None:
            candidates.append([fix])
    if not candidates:
        reason = "no emission or window of emissions gave a TDOA fix"
        return EmitterEstimate(emitter, "unobservable", reason=reason)
    centre, cov, _ = _combine(candidates)
    return EmitterEstimate(emitter, "ok", centre, cov)


# --------------------------------------------------------------------------- step 4


def _offset_fix(anchors: np.ndarray, r: np.ndarray, horizontal: bool) -> list[np.ndarray]:
    """Candidate offsets ``x`` with ``|x - a_k| = r_k`` (z of x held at 0 if ``horizontal``)."""
    if not horizontal:
        return [np.asarray(f.position) for f in trilaterate(anchors, r)[:2]]
    flat = r**2 - anchors[:, 2] ** 2
    keep = flat > 0
    fixes = trilaterate(anchors[keep, :2], np.sqrt(flat[keep]))
    return [np.r_[f.position, 0.0] for f in fixes[:2]]


def _trilaterated_offsets(
    ranges: list[Range],
    track: _Track,
    emitters: dict[str, np.ndarray],
    epoch_s: float,
    horizontal: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Per epoch with >= 3 located emitters: (epoch end stamps, (k, 3) offsets from DR), m.

    The offset ``x`` of an epoch solves ``|p_dr(t_k) + x - e_k| = r_k`` over its ranges, i.e.
    a trilateration with anchors ``e_k - p_dr(t_k)`` (exact for ranges at different stamps).
    ``horizontal`` keeps the z of the dead reckoning (barometer-corrected): ground emitters
    seen from above fix the height badly. Of a mirror pair, the candidate nearest the
    previous offset is taken.
    """
    usable = [r for r in ranges if r.emitter in emitters and r.range_m > 0]
    if not usable:
        return np.zeros(0), np.zeros((0, 3))
    t0 = track.stamps_s[0]
    bins: dict[int, list[Range]] = {}
    for r in usable:
        bins.setdefault(int((r.stamp - t0) // epoch_s), []).append(r)
    stamps, offsets = [], []
    previous = np.zeros(3)
    for b in sorted(bins):
        group = bins[b]
        if len({r.emitter for r in group}) < 3:
            continue
        dr = track.at(np.array([r.stamp for r in group]))
        # usable keeps only ranges whose emitter is in ``emitters``, so never None here.
        anchors = np.array([emitters[cast(str, r.emitter)] for r in group]) - dr
        try:
            cands = _offset_fix(anchors, np.array([r.range_m for r in group]), horizontal)
        except GeometryError:
            continue
        previous = min(cands, key=lambda c: float(np.linalg.norm(c - previous)))
        stamps.append(max(r.stamp for r in group))
        offsets.append(previous)
    return np.array(stamps), np.array(offsets).reshape(-1, 3)


def _apply_offsets(track: _Track, stamps: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Dead reckoning plus the latest offset fixed at or before each stamp, m."""
    if len(stamps) == 0:
        return track.base_p_body_m
    idx = np.searchsorted(stamps, track.stamps_s, side="right") - 1
    shift = np.where(idx[:, None] >= 0, offsets[np.clip(idx, 0, None)], 0.0)
    return track.base_p_body_m + shift


# --------------------------------------------------------------------------- pipeline


def two_step(records: Iterable[Record], params: TwoStepParams | None = None) -> Result:
    """The paper's two-step pipeline (see the module docstring for each step).

    Args:
        records: the flight's records, any order; Truth records are ignored.
        params: settings (defaults documented in :class:`TwoStepParams`).

    Returns:
        A :class:`~rfgraph.results.Result`: drone trajectories at their odometry stamps
        (no position sigmas), emitters with the covariance the pipeline claims, solver status
        "converged" when at least one emitter was located, else "failed". Nothing is
        rejected (``rejected`` is empty).
    """
    t_start = time.perf_counter()
    p = params or TwoStepParams()
    recs = sorted((r for r in records if not isinstance(r, Truth)), key=lambda r: r.stamp)
    odom: dict[str, list[Odometry]] = {}
    priors: dict[str, PosePrior] = {}
    alt: dict[str, list[Altitude]] = {}
    tdoa: dict[str, list[Tdoa]] = {}
    ranges: dict[str, list[Range]] = {}
    for r in recs:
        if isinstance(r, Odometry):
            odom.setdefault(r.drone, []).append(r)
        elif isinstance(r, PosePrior):
            priors.setdefault(r.drone, r)
        elif isinstance(r, Altitude):
            alt.setdefault(r.drone, []).append(r)
        elif isinstance(r, Tdoa):
            tdoa.setdefault(r.emitter, []).append(r)
        elif isinstance(r, Range) and r.emitter is not None:
            ranges.setdefault(r.drone, []).append(r)
    warnings: list[str] = []
    tracks: dict[str, _Track] = {}
    for drone, msgs in odom.items():
        if drone in priors:
            tracks[drone] = dead_reckon(
                msgs, priors[drone], alt.get(drone, []), p.altitude_window_s
            )
        else:
            warnings.append(f"drone {drone} unobservable: no PosePrior ties it to the base")
    emitters: dict[str, EmitterEstimate] = {}
    for name in sorted(tdoa):
        est = locate_emitter(tdoa[name], tracks, p)
        emitters[name] = est or EmitterEstimate(
            name, "unobservable", reason="no Tdoa between two placed drones"
        )
    located = {
        e: est.base_p_emitter_m
        for e, est in emitters.items()
        if est.status == "ok" and est.base_p_emitter_m is not None  # ok => a position
    }
    drones = {}
    for drone, msgs in odom.items():
        track = tracks.get(drone)
        if track is None:
            stamps = np.array([o.stamp for o in msgs])
            drones[drone] = DroneTrajectory(
                drone, "unobservable", stamps, np.zeros((0, 3)), np.zeros((0, 4))
            )
            continue
        fix_t, fix_off = _trilaterated_offsets(
            ranges.get(drone, []), track, located, p.epoch_s, horizontal=bool(alt.get(drone))
        )
        xyz = _apply_offsets(track, fix_t, fix_off)
        drones[drone] = DroneTrajectory(drone, "ok", track.stamps_s, xyz, track.base_q_body_xyzw)
    ok = bool(located)
    solver = SolverReport(
        "converged" if ok else "failed",
        0,
        math.nan,
        math.nan,
        "two-step closed form (no graph)" if ok else "no emitter could be located",
    )
    for name, est in emitters.items():
        if est.status != "ok":
            warnings.append(f"emitter {name} unobservable: {est.reason}")
    return Result(drones, emitters, solver, warnings, [], {"wall_s": time.perf_counter() - t_start})
