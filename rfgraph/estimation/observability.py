"""Is an emitter estimate fixed by the data? The checks behind an "ok" status.

A solver always returns a point, and the Laplace covariance at it can look confident where the
data fix the emitter only to a curve. Drones that never move measure the same two TDOA at
every emission (two equations, three unknowns: the emitter lies on a curve); a team flying in
line formation cannot tell an emitter from its rotation about that line. The estimate then
sits wherever the noise of the estimated trajectories tips it, and the Hessian turns that
noise (a few decimetres of apparent receiver motion) into a sigma of metres: 446 m off with a
sigma of 18 m on the shipped ``static`` preset.

:func:`judge` passes an estimate as "ok" only when every check below agrees that its
measurements fix it; otherwise it is "unobservable" with the reason. The checks use the
emitter's kept measurements with the trajectories held at their estimate (its *conditional*
cost, the model of :mod:`rfgraph.estimation.posterior`: the graph's sigmas, kernel and the
emitter's priors), the covariance the estimator reports, and never ground truth:

1. **The receivers' geometry.** Antennas that all lie near one line (the second principal
   spread of their positions below ``LINE_RATIO`` of the first) cannot tell an emitter from
   its rotation about that line, however the estimated trajectories wiggle.
2. **Information.** The conditional information must be positive definite and its weakest
   direction not diluted beyond ``MAX_DILUTION`` relative to the measurement noise, and the
   largest reported sigma must stay below ``MAX_SIGMA_FRACTION`` of the receivers' extent:
   beyond that a "position" says nothing the geometry of the team does not.
3. **The valley.** From the estimate the cost is followed along its weakest direction, the
   valley floor re-found at every step (a curve bends away from any straight probe). A
   position fixed by the data with the reported covariance costs about k^2 more at k of its
   sigmas; where the valley floor rises by less than (k / ``OVERCONFIDENCE``)^2 the data
   leave the emitter free along a curve its covariance does not describe.
4. **Other modes.** The placement's multi-start search (a grid around the receivers, and the
   mirror in the receivers' plane) is run again on the final trajectories: a distinct minimum
   whose cost is within ``AMBIGUITY_WINDOW`` of the estimate's makes it ambiguous.
5. **The posterior agrees.** When the estimate's own conditional mode lies more than
   ``MODE_SEPARATION`` reported sigmas away and fits better by ``BETTER_GAIN`` (an online
   estimate iSAM2 has not walked to its place), or when
   :func:`~rfgraph.estimation.posterior.check_emitter` still finds a mode that fits clearly
   better, the estimate is not the answer of its own data.

All costs are chi-square units (twice the negative log-likelihood).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rfgraph.config import InitParams
from rfgraph.estimation.fdoa_placement import fdoa_rows, judge_fdoa_only
from rfgraph.estimation.fit_rows import antenna_rows, mirror, prior_rows
from rfgraph.estimation.placement import COARSE_ROWS, distinct_minima, grid_starts
from rfgraph.estimation.posterior import GAUSSIAN, EmitterCost, Kernel, PosteriorCheck
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement
from rfgraph.model import EmitterPrior

MAX_DILUTION = 1000.0
"""Largest dilution of the weakest direction: its conditional sigma times sqrt(number of
measurements) over the median measurement sigma, i.e. how many times worse that direction is
known than a coordinate measured directly by every measurement. A bound on near-singular
information, not a quality gate: a weak but honest estimate (NEES as it should be) passes.
Measured on simulated flights: at most 56 over 60 emitters of the default preset (3 to 6
drones, 1 to 30 ns, 120 s), up to 576 on its first 40 s (errors of 20-120 m, NEES 0.4-13),
at most 12 for the ranging presets; 1587-3577 for the heights of a third of the coplanar
team's emitters."""
LINE_RATIO = 0.05
"""Receivers whose second principal spread is below this fraction of the first are on a
line (default flights: 0.5 to 1)."""
MAX_SIGMA_FRACTION = 0.5
"""The largest reported sigma may be at most this fraction of the receivers' extent (the
diagonal of the box holding the antennas of the emitter's measurements): a sanity bound, as
MAX_DILUTION (the first 40 s of a default flight give honest sigmas of 80 m over 300 m)."""
VALLEY_SIGMAS = (4.0, 8.0, 16.0)
"""Distances along the valley, in reported sigmas (along its weakest direction), at which its
floor is compared with what the reported covariance predicts."""
VALLEY_STEPS_PER_SIGMA = 1.0
"""Valley-following steps per reported sigma (the floor is re-found after each)."""
OVERCONFIDENCE = 3.0
"""The valley test fails when the floor at k sigmas rises by less than (k / this)^2: the
data's spread is more than this many times the reported sigma (NEES inflated ~9 times)."""
AMBIGUITY_WINDOW = 4.0
"""A distinct minimum whose cost is within this of the estimate's fits as well (relative
likelihood above e^-2, 13 %)."""
MODE_SEPARATION = 3.0
"""Minima closer than this many reported sigmas (Mahalanobis) are the estimate's own."""
BETTER_GAIN = 2.0
"""A mode of the posterior check lower than the estimate by this much fits clearly better
(as in :mod:`rfgraph.estimation.posterior`)."""


@dataclass(frozen=True)
class Verdict:
    """Whether an emitter estimate may be reported "ok"."""

    status: str
    """"ok" or "unobservable"."""
    reason: str = ""
    """Why not, one line; empty when ok."""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


OK = Verdict("ok")


def judge(
    measurements: Sequence[Measurement],
    pose_of: Callable[[int], np.ndarray],
    priors: Sequence[EmitterPrior],
    estimate_m: np.ndarray,
    covariance_m2: np.ndarray | None,
    *,
    kernel: Kernel = GAUSSIAN,
    posterior: PosteriorCheck | None = None,
    init: InitParams | None = None,
) -> Verdict:
    """Run the checks of the module docstring on one emitter estimate.

    Args:
        measurements: the emitter's TDOA and range measurements the solver kept (others are
            ignored), with the graph's sigmas.
        pose_of: the 4x4 pose of a pose key at the current estimate (same frame as
            ``estimate_m``).
        priors: the emitter's EmitterPriors (in that frame).
        estimate_m: the estimate (3,), m.
        covariance_m2: the covariance the estimator reports (3, 3), m^2, or None when it
            has none (then only the checks that need no covariance run).
        kernel: the graph's robust kernel on these measurements.
        posterior: the posterior check at this estimate, if one was made.
        init: the placement's parameters (its search grid).

    Returns:
        ``Verdict("ok")`` or an "unobservable" verdict with its reason.
    """
    x0 = np.asarray(estimate_m, dtype=float).reshape(3)
    if not np.all(np.isfinite(x0)):
        return Verdict("unobservable", "the estimate is not finite")
    rows = antenna_rows(measurements, pose_of)
    pri = prior_rows(priors)
    if rows.value.size == 0:
        if pri[0].size and len(set(pri[0].tolist())) == 3:
            return OK  # a fully known prior fixes it alone
        if any(m.kind == MeasurementKind.FDOA for m in measurements):  # heard only via FDOA
            reason = judge_fdoa_only(measurements, pose_of)
            return OK if reason is None else Verdict("unobservable", reason)
        return Verdict("unobservable", "no TDOA or range measurement kept")
    fdoa = fdoa_rows(measurements, pose_of)
    model = EmitterCost(rows, pri, kernel, fdoa if fdoa.value.size else None)
    cov = None if covariance_m2 is None else np.asarray(covariance_m2, dtype=float)
    for check in (_geometry, _information, _valley, _modes):
        verdict = check(model, x0, cov, init or InitParams())
        if not verdict.ok:
            return verdict
    if posterior is not None and posterior.better_m is not None:
        if posterior.gain >= BETTER_GAIN:
            far = float(np.linalg.norm(posterior.better_m - x0))
            return Verdict(
                "unobservable",
                f"ambiguous: a position {far:.0f} m away fits better by {posterior.gain:.1f} "
                "(chi-square)",
            )
    return OK


def _unobservable(reason: str) -> Verdict:
    return Verdict("unobservable", reason)


def _information(
    model: EmitterCost, x0: np.ndarray, cov: np.ndarray | None, _init: InitParams
) -> Verdict:
    H, _ = model.normal_equations(x0[None])
    eig = np.linalg.eigvalsh(H[0])
    if not np.all(np.isfinite(eig)) or eig[0] <= 0.0:
        return _unobservable("its measurements do not fix all three coordinates (singular)")
    rows = model.rows
    dilution = float(np.sqrt(rows.value.size / eig[0]) / np.median(rows.sigma))
    if dilution > MAX_DILUTION:
        _, vec = np.linalg.eigh(H[0])
        weak = vec[:, 0]
        where = "its height" if abs(weak[2]) > 0.9 else "one direction"
        return _unobservable(
            f"near-singular information: its measurements barely fix {where} (known "
            f"{dilution:.0f} times worse than one measurement's noise)"
        )
    if cov is None:
        return OK
    if not np.all(np.isfinite(cov)):
        return _unobservable("its covariance is not finite")
    sigma = float(np.sqrt(max(np.max(np.linalg.eigvalsh(cov)), 0.0)))
    pts = np.vstack([model.rows.a, model.rows.b])
    extent = float(np.linalg.norm(np.ptp(pts, axis=0)))
    if sigma > MAX_SIGMA_FRACTION * max(extent, 1.0):
        return _unobservable(
            f"poorly constrained: sigma {sigma:.0f} m against a receiver extent of {extent:.0f} m"
        )
    return OK


def _geometry(
    model: EmitterCost, x0: np.ndarray, cov: np.ndarray | None, _init: InitParams
) -> Verdict:
    if len(set(model.pri[0].tolist())) == 3:
        return OK  # a prior on every axis fixes what the line leaves free
    pts = np.vstack([model.rows.a, model.rows.b])
    spread = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False) / np.sqrt(len(pts))
    if len(spread) < 2 or spread[1] < LINE_RATIO * spread[0]:
        second = float(spread[1]) if len(spread) > 1 else 0.0
        return _unobservable(
            f"ambiguous: the receivers lie on a line ({2 * second:.0f} m wide over "
            f"{2 * spread[0]:.0f} m), and it is free to turn about it"
        )
    return OK


def _valley(
    model: EmitterCost, x0: np.ndarray, cov: np.ndarray | None, _init: InitParams
) -> Verdict:
    """Follow the cost's valley floor from the estimate both ways along its weakest
    direction (see the module docstring); fail where it is flatter than the covariance says."""
    if cov is None:
        return OK
    found, cost = model.descend(x0[None], 30)
    xm, c0 = found[0], float(cost[0])
    local = model.laplace(xm)
    if local is None or not np.isfinite(c0):
        return _unobservable("its measurements do not fix all three coordinates (singular)")
    _, vec = np.linalg.eigh(local)
    v = vec[:, -1]
    sigma = float(np.sqrt(max(v @ cov @ v, 0.0)))
    if not sigma > 0.0:
        return OK
    step = sigma / VALLEY_STEPS_PER_SIGMA
    n_steps = int(round(max(VALLEY_SIGMAS) * VALLEY_STEPS_PER_SIGMA))
    targets = {int(round(k * VALLEY_STEPS_PER_SIGMA)): k for k in VALLEY_SIGMAS}
    p = np.vstack([xm, xm])
    t = np.vstack([v, -v])
    alive = np.ones(2, dtype=bool)
    for i in range(1, n_steps + 1):
        p, t, rise = _valley_step(model, p, t, step, c0)
        alive &= np.isfinite(rise)
        k = targets.get(i)
        if k is not None:
            flat = alive & (rise < (k / OVERCONFIDENCE) ** 2)
            if flat.any():
                j = int(np.argmax(flat))
                far = float(np.linalg.norm(p[j] - xm))
                return _unobservable(
                    f"ambiguous: its measurements leave it free along a curve (the fit is "
                    f"{max(rise[j], 0.0):.1f} worse {far:.0f} m away; its sigma says "
                    f"{sigma:.0f} m)"
                )
        alive &= rise < (max(VALLEY_SIGMAS) / OVERCONFIDENCE) ** 2
        if not alive.any():
            break
    return OK


def _valley_step(
    model: EmitterCost, p: np.ndarray, t: np.ndarray, step: float, c0: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of both valley walks: move ``step`` along the tangents t (k, 3), re-find the
    floor in the plane normal to each tangent (damped Gauss-Newton), take the new tangent
    as the local weakest direction (same sense). Returns positions, tangents, cost rises."""
    q = p + step * t
    eye = np.eye(3)[None]
    tt = t[:, :, None] * t[:, None, :]
    proj = eye - tt
    cost = model.cost(q)
    lam = np.full(len(q), 1e-3)
    for _ in range(12):
        H, g = model.normal_equations(q)
        Hp = proj @ H @ proj
        scale = np.trace(H, axis1=1, axis2=2)[:, None, None]
        Hp = Hp + tt * scale + (lam[:, None, None] * np.einsum("kii->ki", Hp)[:, :, None]) * eye
        dq = -np.linalg.solve(Hp + 1e-12 * scale * eye, proj @ g[..., None])[..., 0]
        cand = q + dq
        new = model.cost(cand)
        better = new < cost
        q = np.where(better[:, None], cand, q)
        done = ~better | (cost - new <= 1e-6 * (1.0 + np.abs(cost)))
        cost = np.where(better, new, cost)
        lam = np.clip(np.where(better, lam * 0.3, lam * 10.0), 1e-9, 1e9)
        if np.all(done & better | (lam >= 1e9)):
            break
    H, _ = model.normal_equations(q)
    new_t = np.empty_like(t)
    for j in range(len(q)):
        w, vec = np.linalg.eigh(H[j])
        d = vec[:, 0]
        new_t[j] = d if d @ t[j] >= 0 else -d
    return q, new_t, cost - c0


def _modes(model: EmitterCost, x0: np.ndarray, cov: np.ndarray | None, init: InitParams) -> Verdict:
    """The placement's grid of starts and the mirror in the receivers' plane, descended on
    the final trajectories: a distinct minimum as good as the estimate makes it ambiguous."""
    if cov is None:
        return OK
    try:
        info = np.linalg.inv(cov)
    except np.linalg.LinAlgError:
        return OK  # _information has judged the covariance
    rows = model.rows
    starts = [grid_starts(rows, model.pri, init)]
    mirrored = mirror(rows, x0)
    if mirrored is not None:
        starts.append(mirrored[None])
    # As the placement: every start on a subsample of the rows, the survivors on all of them.
    fdoa = None if model.fdoa is None else model.fdoa.subsample(COARSE_ROWS)
    coarse = EmitterCost(rows.subsample(COARSE_ROWS), model.pri, model.kernel, fdoa)
    found, cost = coarse.descend(np.vstack(starts), 10)
    keep = [i for i, _ in distinct_minima(found, cost)[:6]]
    found, cost = model.descend(np.vstack([x0[None], found[keep]]), 30)
    xm, c0 = found[0], float(cost[0])  # the estimate's own conditional mode
    away = xm - x0
    gain = float(model.cost(x0[None])[0]) - c0
    if float(away @ info @ away) > MODE_SEPARATION**2 and gain >= BETTER_GAIN:
        # An estimator that stopped short (iSAM2 held in a flat valley): the estimate is not
        # where its own measurements put it.
        return _unobservable(
            f"not settled: its measurements put it {np.linalg.norm(away):.0f} m from the "
            f"estimate, where they fit better by {gain:.0f} (chi-square)"
        )
    for x, c in zip(found[1:], cost[1:], strict=True):
        if not np.isfinite(c) or c > c0 + AMBIGUITY_WINDOW:
            continue
        d = x - xm
        if float(d @ info @ d) <= MODE_SEPARATION**2:
            continue
        how = f"better by {c0 - c:.1f}" if c < c0 else f"as well ({c - c0:+.1f})"
        return _unobservable(
            f"ambiguous: a position {np.linalg.norm(d):.0f} m away fits {how} (chi-square)"
        )
    return OK
