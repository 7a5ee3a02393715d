"""Closed-form trilateration and TDOA localisation (the paper's Theorems 2-4, corrected).

Pure NumPy and dimension-agnostic: points have 2 or 3 coordinates (metres), passed as arrays
of shape ``(n, d)``. Every solver returns a list of :class:`Fix`, best first (lowest
least-squares cost), because the geometry often leaves two answers (the mirror images across
the anchors' line or plane); the residual is reported, never hidden, so inconsistent input
shows. Candidates are closed-form solutions refined by damped Newton; saddle points and
duplicates are dropped, so every fix is a local minimum of the least-squares cost.

Degenerate or insufficient input (wrong shapes, NaN, non-positive distances, coincident or
collinear points, too few receivers for one TDOA snapshot) raises
:class:`rfgraph.errors.GeometryError` with a one-line message naming the problem.

Two noise models for range differences are supported (:class:`TdoaNoise`): each *arrival*
carries independent noise (so all differences against receiver 0 share that receiver's noise
and are correlated), or each *difference* carries independent noise (how log-format v1
``rfgraph.Tdoa`` records are weighted, one sigma per pair).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rfgraph.errors import GeometryError

FloatArray = NDArray[np.float64]
ResidualModel = Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]]
"""x -> (residuals, Jacobian, second-order term sum_k r_k hess(r_k))."""

_RANK_TOL = 1e-9
"""Relative singular-value tolerance below which a point set loses a dimension."""


@dataclass(frozen=True, eq=False)
class Fix:
    """One candidate position from a closed-form solver.

    ``eq=False``: arrays do not compare as a single bool; compare ``position`` explicitly.

    Attributes:
        position: the point, metres, shape ``(d,)`` (read-only copy).
        residual_m: RMS of the distance (trilateration) or range-difference (TDOA) residuals
            at ``position``, metres. Zero for consistent input.
    """

    position: FloatArray
    residual_m: float

    def __post_init__(self) -> None:
        p = np.array(self.position, dtype=float)
        p.setflags(write=False)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "residual_m", float(self.residual_m))


@dataclass(frozen=True)
class RefineParams:
    """Damped-Newton (Levenberg-Marquardt style) refinement of a closed-form start.

    Attributes:
        max_iterations: iteration cap (default 100; well-posed problems converge in < 10).
        relative_step_tol: stop when a step is below this times the problem's size in metres
            (default 1e-12).
        max_range_factor: a TDOA candidate whose refinement runs off farther than this many
            times the problem's size (receiver spread plus largest range difference) is
            dropped, and when all do, the closed-form candidates are returned unrefined
            (default 1000): with noisy differences from a far emitter the least-squares
            optimum can lie at infinity (only the direction is observable).
    """

    max_iterations: int = 100
    relative_step_tol: float = 1e-12
    max_range_factor: float = 1000.0


class TdoaNoise(enum.Enum):
    """Which noise a set of range differences against receiver 0 carries.

    ``ARRIVAL``: each arrival (range to each receiver) has independent noise of std sigma;
    the n-1 differences then have covariance ``sigma^2 (I + 1 1^T)`` (they share receiver 0).
    ``DIFFERENCE``: each difference has independent noise of std sigma (covariance
    ``sigma^2 I``), as log-format v1 ``rfgraph.Tdoa`` records state one sigma per pair.
    """

    ARRIVAL = "arrival"
    DIFFERENCE = "difference"


# --------------------------------------------------------------------------- validation


def _as_points(name: str, value: ArrayLike, min_count: int = 1) -> FloatArray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} is not an array of numbers ({exc})") from None
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise GeometryError(f"{name} must have shape (n, 2) or (n, 3), got {a.shape}")
    if a.shape[0] < min_count:
        raise GeometryError(f"{name} needs at least {min_count} points, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        i = int(np.argwhere(~np.isfinite(a))[0, 0])
        raise GeometryError(f"{name}[{i}] is not finite ({a[i].tolist()})")
    return a


def _as_vector(name: str, value: ArrayLike, length: int) -> FloatArray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} is not an array of numbers ({exc})") from None
    if v.shape != (length,):
        raise GeometryError(f"{name} must have shape ({length},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        i = int(np.argwhere(~np.isfinite(v))[0, 0])
        raise GeometryError(f"{name}[{i}] is not finite ({v[i]})")
    return v


@dataclass(frozen=True)
class _Frame:
    """The affine span of a point set: centroid, orthonormal directions, their count."""

    centroid: FloatArray
    basis: FloatArray  # (d, d) rows: principal directions, most spread first
    rank: int
    size_m: float  # largest extent, metres


def _affine_frame(points: FloatArray) -> _Frame:
    centroid = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - centroid, full_matrices=True)
    size = float(np.max(np.linalg.norm(points - centroid, axis=1)))
    rank = int(np.sum(s > _RANK_TOL * max(size, 1e-300) * np.sqrt(len(points))))
    if size == 0.0:
        rank = 0
    basis = vt.copy()
    # Orient the last direction (the plane's normal when rank = d-1) so that its largest
    # component is positive: +z for a horizontal plane, which fixes the order of mirror pairs.
    normal = basis[-1]
    if normal[int(np.argmax(np.abs(normal)))] < 0:
        basis[-1] = -normal
    return _Frame(centroid, basis, rank, size)


def _require_span(name: str, frame: _Frame, d: int) -> None:
    if frame.rank >= d - 1:
        return
    what = "coincide (span a point)" if frame.rank == 0 else "are collinear (span a line)"
    raise GeometryError(
        f"{name} {what} in {d}-D: the solution is a whole circle or sphere, not a point"
    )


# --------------------------------------------------------------------------- refinement


def _damped_newton(
    fn: ResidualModel, x0: FloatArray, scale_m: float, params: RefineParams
) -> FloatArray:
    """Minimise ``|r(x)|^2`` from ``x0`` by Newton steps damped Levenberg-Marquardt style.

    ``fn`` returns the residuals, their Jacobian and the second-order term
    ``sum_k r_k hess(r_k)``; using the full Hessian keeps convergence quadratic when the
    residuals stay large (inconsistent input), where plain Gauss-Newton crawls.
    """
    x = np.array(x0, dtype=float)
    r, j, curv = fn(x)
    cost = float(r @ r)
    lam = 1e-9
    tol = params.relative_step_tol * max(scale_m, 1.0)
    eye = np.eye(len(x))
    for _ in range(params.max_iterations):
        jtj = j.T @ j
        hess, grad = jtj + curv, j.T @ r
        unit = max(float(np.trace(jtj)) / len(x), 1e-300)
        while True:
            try:
                chol = np.linalg.cholesky(hess + lam * unit * eye)
            except np.linalg.LinAlgError:
                lam = max(lam * 10.0, 1e-9)
                if lam > 1e15 or not np.all(np.isfinite(hess)):
                    return x
                continue
            dx = -np.linalg.solve(chol.T, np.linalg.solve(chol, grad))
            r_new, j_new, curv_new = fn(x + dx)
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                break
            lam = max(lam * 10.0, 1e-9)
            if lam > 1e15:
                return x
        x, r, j, curv, cost = x + dx, r_new, j_new, curv_new, cost_new
        lam *= 0.1
        if np.linalg.norm(dx) <= tol or cost == 0.0:
            break
    return x


def _curvature(units: FloatArray, norms: FloatArray, weights: FloatArray) -> FloatArray:
    """``sum_i w_i hess(|x - p_i|)`` with ``hess = (I - u_i u_i^T) / |x - p_i|``."""
    keep = norms > 0.0
    u, rho, w = units[keep], norms[keep], weights[keep]
    k = w / rho
    return np.eye(units.shape[1]) * float(np.sum(k)) - (u * k[:, None]).T @ u


def _unit_rows(v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Row norms of ``v`` and its rows scaled to unit length (zero rows stay zero)."""
    norms = np.linalg.norm(v, axis=1)
    safe = np.where(norms > 0.0, norms, 1.0)
    return norms, v / safe[:, None]


def _is_saddle(fn: ResidualModel, x: FloatArray) -> bool:
    """Whether the cost has a direction of clearly negative curvature at ``x``."""
    _, j, curv = fn(x)
    jtj = j.T @ j
    ev = np.linalg.eigvalsh(jtj + curv)
    return bool(ev[0] < -1e-6 * max(float(np.trace(jtj)), 1e-300))


def _rank_fixes(
    candidates: list[FloatArray],
    fn: ResidualModel,
    rms: Callable[[FloatArray], float],
    scale_m: float,
    unrefined: list[FloatArray] | None = None,
) -> list[Fix]:
    """Local minima by increasing cost ``|r|^2`` of ``fn`` (its weighted residuals), without
    saddles, non-finite points or duplicates.

    ``unrefined`` candidates (closed-form points whose refinement diverged) are kept as is.
    """
    finite = [c for c in candidates if np.all(np.isfinite(c))]
    minima = [c for c in finite if not _is_saddle(fn, c)] or finite
    minima += [c for c in unrefined or [] if np.all(np.isfinite(c))]
    minima.sort(key=lambda c: float(np.sum(fn(c)[0] ** 2)))
    fixes = [Fix(c, rms(c)) for c in minima]
    kept: list[Fix] = []
    tol = 1e-6 * max(scale_m, 1.0)
    for f in fixes:
        if all(np.linalg.norm(f.position - k.position) > tol for k in kept):
            kept.append(f)
    return kept


# --------------------------------------------------------------------------- trilateration


def _distance_model(anchors: FloatArray, distances: FloatArray) -> ResidualModel:
    def fn(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        norms, units = _unit_rows(x - anchors)
        r = norms - distances
        return r, units, _curvature(units, norms, r)

    return fn


def _linear_start(anchors: FloatArray, distances: FloatArray, frame: _Frame) -> FloatArray:
    """Least-squares solution of the distance equations differenced against their mean."""
    a = anchors - frame.centroid
    sq = np.sum(a * a, axis=1)
    lhs = 2.0 * a
    rhs = (sq - sq.mean()) - (distances**2 - np.mean(distances**2))
    x, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    return frame.centroid + x


def _mirror_starts(
    anchors: FloatArray, distances: FloatArray, frame: _Frame, params: RefineParams
) -> list[FloatArray]:
    """Starts for anchors spanning a hyperplane: mirror pairs, or the closest in-plane point."""
    d = anchors.shape[1]
    plane, normal = frame.basis[: d - 1], frame.basis[-1]
    w = (anchors - frame.centroid) @ plane.T  # in-plane coordinates, (n, d-1)
    sq = np.sum(w * w, axis=1)
    rhs = (sq - sq.mean()) - (distances**2 - np.mean(distances**2))
    u_lin, *_ = np.linalg.lstsq(2.0 * w, rhs, rcond=None)
    starts: list[FloatArray] = []
    h2 = float(np.mean(distances**2 - np.sum((u_lin - w) ** 2, axis=1)))
    if h2 > 0.0:
        foot = frame.centroid + u_lin @ plane
        starts += [foot + np.sqrt(h2) * normal, foot - np.sqrt(h2) * normal]
    # The best point in the plane; a minimum unless lifting it off the plane lowers the cost
    # (curvature sum_i r_i / rho_i < 0), in which case the minima are a mirror pair.
    fn = _distance_model(w, distances)
    cands = [_damped_newton(fn, u0, frame.size_m, params) for u0 in (u_lin, np.zeros(d - 1))]
    u = min(cands, key=lambda c: float(np.sum(fn(c)[0] ** 2)))
    rho = np.maximum(np.linalg.norm(u - w, axis=1), 1e-300)
    t = -2.0 * float(np.sum((rho - distances) / rho)) / float(np.sum(1.0 / rho**2))
    foot = frame.centroid + u @ plane
    if t <= 0.0:
        return starts + [foot]
    return starts + [foot + np.sqrt(t) * normal, foot - np.sqrt(t) * normal]


def trilaterate(
    anchors: ArrayLike, distances: ArrayLike, *, params: RefineParams | None = None
) -> list[Fix]:
    """Position from distances to known anchors (the paper's Theorem 3, in 2-D or 3-D).

    With ``n = d`` anchors (3 in 3-D, 2 in 2-D), or more anchors all on one hyperplane (a line
    in 2-D, a plane in 3-D), the answer is a mirror pair across that hyperplane and both are
    returned (the one on the side of the normal whose largest component is positive, e.g.
    +z for a horizontal plane, first when residuals tie). When the spheres do not meet, the
    closest point(s) are returned with their residual. With anchors spanning the space, a
    linear least-squares start is refined by damped Newton on the distance residuals;
    the reflection of that answer across the anchors' best-fit plane is refined too and kept
    when it converges to a different local minimum (after the best, with its own residual).

    Args:
        anchors: known points, metres, shape ``(n, d)`` with d in {2, 3} and n >= d.
            Duplicated anchors are allowed as long as the rest span at least a hyperplane.
        distances: measured distance to each anchor, metres, shape ``(n,)``, all > 0.
        params: refinement settings (default :class:`RefineParams`).

    Returns:
        Fixes, best first; ``residual_m`` is the RMS distance residual in metres.

    Raises:
        GeometryError: bad shapes or values, fewer than d anchors, anchors that coincide
            (or are collinear in 3-D) so that a whole circle or sphere fits.
    """
    params = params or RefineParams()
    a = _as_points("anchors", anchors)
    n, d = a.shape
    r = _as_vector("distances", distances, n)
    if np.any(r <= 0.0):
        i = int(np.argmax(r <= 0.0))
        raise GeometryError(f"distances[{i}] must be positive, got {r[i]:g} m")
    if n < d:
        raise GeometryError(f"trilaterate needs at least {d} anchors in {d}-D, got {n}")
    frame = _affine_frame(a)
    _require_span("anchors", frame, d)
    fn = _distance_model(a, r)
    scale = frame.size_m + float(np.max(r))
    if frame.rank == d - 1:
        starts = _mirror_starts(a, r, frame, params)
    else:
        x = _damped_newton(fn, _linear_start(a, r, frame), scale, params)
        normal = frame.basis[-1]
        starts = [x, x - 2.0 * float((x - frame.centroid) @ normal) * normal, frame.centroid]
    refined = [_damped_newton(fn, s, scale, params) for s in starts]
    return _rank_fixes(refined, fn, lambda x: _rms(fn(x)[0]), scale)


def _rms(residuals: FloatArray) -> float:
    return float(np.sqrt(np.mean(residuals**2)))


# --------------------------------------------------------------------------- TDOA


def _difference_covariance(sigma: FloatArray, noise: TdoaNoise) -> FloatArray:
    """Covariance of the range differences against receiver 0, metres^2.

    ``sigma`` holds one std per arrival (``ARRIVAL``) or one per difference (``DIFFERENCE``).
    """
    if noise is TdoaNoise.ARRIVAL:
        return np.diag(sigma[1:] ** 2) + sigma[0] ** 2
    return np.diag(sigma**2)


def _tdoa_differences(receivers: FloatArray, tdoa_m: FloatArray, e: FloatArray) -> FloatArray:
    """Unweighted range-difference residuals at ``e``, metres."""
    norms = np.linalg.norm(e - receivers, axis=1)
    return norms[1:] - norms[0] - tdoa_m


def _tdoa_model(receivers: FloatArray, tdoa_m: FloatArray, whitener: FloatArray) -> ResidualModel:
    """Whitened range-difference residuals ``W g`` with ``W^T W`` the inverse covariance."""

    def fn(e: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        norms, units = _unit_rows(e - receivers)
        r = whitener @ (norms[1:] - norms[0] - tdoa_m)
        w = whitener.T @ r
        weights = np.concatenate([[-np.sum(w)], w])
        return r, whitener @ (units[1:] - units[0]), _curvature(units, norms, weights)

    return fn


def _reference_range_roots(p: FloatArray, s: FloatArray) -> list[float]:
    """Non-negative R0 with ``|p + s R0| = R0`` (closest R0 when there is no root)."""
    qa, qb, qc = float(s @ s) - 1.0, 2.0 * float(p @ s), float(p @ p)
    if abs(qa) < 1e-12:
        roots = [-qc / qb] if qb != 0.0 else [0.0]
    else:
        disc = qb * qb - 4.0 * qa * qc
        if disc < 0.0:
            roots = [-qb / (2.0 * qa)]
        else:
            sq = np.sqrt(disc)
            roots = [(-qb + sq) / (2.0 * qa), (-qb - sq) / (2.0 * qa)]
    good = [r for r in roots if r >= 0.0]
    return good or [0.0]


def _tdoa_starts(receivers: FloatArray, tdoa_m: FloatArray, frame: _Frame) -> list[FloatArray]:
    """Closed-form emitter candidates (spherical intersection; Chan-Ho when overdetermined).

    With receiver 0 at the origin, ``q_i = r_i - r_0`` and ``R0 = |e - r_0|``, the squared
    range equations become linear: ``q_i . e + m_i R0 = (|q_i|^2 - m_i^2) / 2``.
    """
    n, d = receivers.shape
    q = receivers[1:] - receivers[0]
    m = tdoa_m
    c = 0.5 * (np.sum(q * q, axis=1) - m * m)
    if frame.rank == d:
        pinv = np.linalg.pinv(q)
        p, s = pinv @ c, -(pinv @ m)
        starts = [receivers[0] + p + s * r0 for r0 in _reference_range_roots(p, s)]
        if n - 1 >= d + 1:
            sol, *_ = np.linalg.lstsq(np.column_stack([q, m]), c, rcond=None)
            starts.append(receivers[0] + sol[:d])
        return starts
    # Receivers on one hyperplane: in-plane position and R0 are linear, height is +-.
    plane, normal = frame.basis[: d - 1], frame.basis[-1]
    lhs = np.column_stack([q @ plane.T, m])
    sv = np.linalg.svd(lhs, compute_uv=False)
    if sv[-1] <= _RANK_TOL * sv[0]:
        raise GeometryError(
            "receivers lie on one "
            + ("line" if d == 2 else "plane")
            + " and these range differences leave the emitter's distance from it undetermined"
        )
    sol, *_ = np.linalg.lstsq(lhs, c, rcond=None)
    u, r0 = sol[: d - 1], sol[-1]
    foot = receivers[0] + u @ plane
    h2 = r0 * r0 - float(u @ u)
    if h2 > 0.0:
        return [foot + np.sqrt(h2) * normal, foot - np.sqrt(h2) * normal]
    # Inconsistent differences: the in-plane point may be a saddle, so also start off-plane.
    lifts = (np.sqrt(-h2), frame.size_m)
    return [foot] + [foot + sign * h * normal for h in lifts for sign in (1.0, -1.0)]


def locate_tdoa(
    receivers: ArrayLike,
    tdoa_m: ArrayLike,
    *,
    noise: TdoaNoise = TdoaNoise.ARRIVAL,
    params: RefineParams | None = None,
) -> list[Fix]:
    """Emitter position from one snapshot of range differences (the paper's Theorem 2).

    Sign convention (the same as log-format v1 ``rfgraph.Tdoa`` with receiver_a = i and
    receiver_b = 0): ``tdoa_m[i-1] = |e - r_i| - |e - r_0|`` for i = 1..n-1, i.e.
    c * (arrival time at receiver i - arrival time at receiver 0). Positive means the
    emitter is farther from receiver i than from receiver 0. (The paper's
    ``d_12 = c (t_1 - t_2)`` is the opposite sign.)

    Closed form by spherical intersection (with the unconstrained Chan & Ho 1994 linear
    solution as an extra start when n >= d + 2), each candidate refined by damped Newton
    on the range-difference residuals weighted by the inverse covariance of ``noise``. Both
    roots are returned where the closed form has two (with n = d + 1 both often fit exactly;
    one snapshot cannot tell them apart). Receivers on one plane (3-D) or line (2-D) give a
    mirror pair across it.

    Args:
        receivers: receiver positions at the snapshot, metres, shape ``(n, d)``, n >= d + 1.
        tdoa_m: range differences against receiver 0, metres, shape ``(n - 1,)``.
        noise: noise model used to weight the refinement (equal sigmas assumed).
        params: refinement settings (default :class:`RefineParams`).

    Returns:
        Fixes, best first: lowest weighted least-squares cost under ``noise`` (for
        ``DIFFERENCE``, simply the lowest ``residual_m``); ``residual_m`` is the RMS of the
        unweighted range-difference residuals in metres.

    Raises:
        GeometryError: bad shapes or values; fewer than d + 1 receivers (one snapshot cannot
            fix the emitter: d unknowns, n - 1 equations); collinear receivers in 3-D or
            coincident receivers.
    """
    params = params or RefineParams()
    rx = _as_points("receivers", receivers)
    n, d = rx.shape
    if n < d + 1:
        raise GeometryError(
            f"locate_tdoa needs at least {d + 1} receivers in {d}-D, got {n}: "
            f"{n - 1} range difference(s) for {d} unknowns, one snapshot cannot fix the "
            "emitter (stack snapshots over time instead)"
        )
    m = _as_vector("tdoa_m", tdoa_m, n - 1)
    frame = _affine_frame(rx)
    _require_span("receivers", frame, d)
    cov = _difference_covariance(np.ones(n if noise is TdoaNoise.ARRIVAL else n - 1), noise)
    fn = _tdoa_model(rx, m, np.linalg.inv(np.linalg.cholesky(cov)))
    starts = _tdoa_starts(rx, m, frame)
    scale = frame.size_m + max(float(np.max(np.abs(m))), 1.0)
    limit = params.max_range_factor * scale
    refined = [_damped_newton(fn, start, scale, params) for start in starts]
    bounded = [x for x in refined if np.linalg.norm(x - frame.centroid) <= limit]
    rms = lambda e: _rms(_tdoa_differences(rx, m, e))  # noqa: E731
    if bounded:
        return _rank_fixes(bounded, fn, rms, scale)
    # Every refinement ran off to infinity (far emitter, noisy differences): the best
    # closed-form candidate (and its mirror image when tied), unrefined.
    fixes = _rank_fixes([], fn, rms, scale, unrefined=starts)
    return [f for f in fixes if f.residual_m <= fixes[0].residual_m * (1 + 1e-9)]


# --------------------------------------------------------------------------- direction, CRLB


def mean_direction(receivers: ArrayLike, emitter: ArrayLike) -> FloatArray:
    """The receivers' averaged unit direction towards the emitter (Theorem 2, step 7).

    Args:
        receivers: receiver positions, metres, shape ``(n, d)``.
        emitter: emitter position, metres, shape ``(d,)``.

    Returns:
        ``mean_i (e - r_i) / |e - r_i|``, normalised to unit length, shape ``(d,)``.

    Raises:
        GeometryError: bad shapes or values, the emitter on a receiver, or directions that
            cancel out (no general direction exists).
    """
    rx = _as_points("receivers", receivers)
    e = _as_vector("emitter", emitter, rx.shape[1])
    norms, units = _unit_rows(e - rx)
    if np.any(norms == 0.0):
        i = int(np.argmin(norms))
        raise GeometryError(f"emitter {e.tolist()} coincides with receivers[{i}]")
    mean = units.mean(axis=0)
    length = float(np.linalg.norm(mean))
    if length < 1e-12:
        raise GeometryError(
            f"directions from the receivers to emitter {e.tolist()} cancel out: no mean direction"
        )
    return mean / length


def _sigma_vector(sigma_m: ArrayLike, n: int, noise: TdoaNoise) -> FloatArray:
    count = n if noise is TdoaNoise.ARRIVAL else n - 1
    s = np.asarray(sigma_m, dtype=float)
    s = np.full(count, float(s)) if s.ndim == 0 else _as_vector("sigma_m", s, count)
    if not np.all(np.isfinite(s)) or np.any(s <= 0.0):
        raise GeometryError(f"sigma_m must be positive and finite, got {s.tolist()}")
    return s


def tdoa_fisher(
    receivers: ArrayLike,
    emitter: ArrayLike,
    sigma_m: ArrayLike,
    *,
    noise: TdoaNoise = TdoaNoise.ARRIVAL,
) -> FloatArray:
    """Fisher information of the emitter position from one snapshot of range differences.

    Differences are against receiver 0 (as in :func:`locate_tdoa`); the Jacobian row of
    difference i is ``u_i - u_0`` with ``u_i`` the unit vector from receiver i to the
    emitter. Information matrices of independent snapshots add, so this is the building
    block for several snapshots even though one alone may be singular.

    Args:
        receivers: receiver positions, metres, shape ``(n, d)``, n >= 2.
        emitter: emitter position, metres, shape ``(d,)``.
        sigma_m: noise std, metres (c * seconds): per arrival (scalar or ``(n,)``) for
            ``TdoaNoise.ARRIVAL``, per difference (scalar or ``(n - 1,)``) for
            ``TdoaNoise.DIFFERENCE``.
        noise: which noise model ``sigma_m`` describes (see :class:`TdoaNoise`).

    Returns:
        The ``(d, d)`` information matrix, 1/m^2.

    Raises:
        GeometryError: bad shapes or values, or the emitter on a receiver.
    """
    rx = _as_points("receivers", receivers, min_count=2)
    n, d = rx.shape
    e = _as_vector("emitter", emitter, d)
    sigma = _sigma_vector(sigma_m, n, noise)
    norms, units = _unit_rows(e - rx)
    if np.any(norms == 0.0):
        i = int(np.argmin(norms))
        raise GeometryError(f"emitter {e.tolist()} coincides with receivers[{i}]")
    j = units[1:] - units[0]
    return j.T @ np.linalg.solve(_difference_covariance(sigma, noise), j)


def tdoa_crlb(
    receivers: ArrayLike,
    emitter: ArrayLike,
    sigma_m: ArrayLike,
    *,
    noise: TdoaNoise = TdoaNoise.ARRIVAL,
) -> FloatArray:
    """Cramér-Rao bound on the emitter position from one snapshot of range differences.

    The inverse of :func:`tdoa_fisher` (see there for the arguments and noise models).

    Returns:
        The ``(d, d)`` covariance bound, m^2.

    Raises:
        GeometryError: as :func:`tdoa_fisher`, and when the snapshot leaves a direction
            unobservable (fewer than d + 1 receivers, or a degenerate geometry).
    """
    info = tdoa_fisher(receivers, emitter, sigma_m, noise=noise)
    d = info.shape[0]
    n = np.asarray(receivers).shape[0]
    if n < d + 1:
        raise GeometryError(
            f"one snapshot from {n} receivers in {d}-D leaves the emitter unobservable "
            f"(needs {d + 1}); sum tdoa_fisher over snapshots instead"
        )
    ev = np.linalg.eigvalsh(info)
    if ev[0] <= 1e-12 * ev[-1]:
        raise GeometryError(
            f"the receiver geometry leaves the emitter unobservable (Fisher eigenvalues "
            f"{ev.tolist()})"
        )
    # info is float64, so is its inverse (NumPy's stubs only say "floating").
    return cast(FloatArray, np.linalg.inv(info))
