"""Iterated variance-component estimation (VCE) on whitened rows, made safe.

Each group g has a variance scale ``s_g`` (1: the stated sigma is right). One iteration at
the current scales solves the weighted linear least squares, takes each group's squared
residuals ``Q_g`` (stated units) and its redundancy ``r_g = sum over its rows of (1 - h_ii)``
from the exact diagonal of the hat matrix, and sets

    s_g = (nu0 + Q_g) / (nu0 + r_g)

the mean-like estimate under a scaled inverse-chi-square prior of ``nu0`` pseudo-degrees of
freedom centred on the stated sigma: a group with little redundancy stays near 1, a group
with ``r_g < min_redundancy`` is frozen at 1 (it cannot be estimated). Rows of gated kinds
beyond ``gate_sigmas`` calibrated sigmas are left out, as the batch's gate would. The
iteration stops when no scale moves by more than the tolerance or the evidence stopped
rising; it reports divergence when a scale runs away, and keeps the iterate of the highest
evidence (intermediate ones can be better than the last).

A row whose variance is a sum of parts of several groups (a measurement between sparse
keyframes: its own sigma and the odometry's from the keyframe to its stamp, :mod:`.rows`)
is weighted by the sum of its parts at their scales, and its residual and redundancy are
shared among them in proportion (Foerstner's estimate, :func:`_components`). Such a row is
used only when its offset from its keyframe spans at most ``max_offset_messages`` odometry
messages (each group and emitter keeps a few, :func:`usable`): the odometry offset of a
measurement far from its keyframe is made of the messages that the keyframe's odometry
factor and the neighbouring measurements also contain, correlations the rows (like the
smoother) leave out. On the single ranging robot stated right, using all of them gave
odometry rotation 2.8, translation 0.67 and altitude 0.72 of the stated sigmas (chi-square
over redundancy 0.6-0.8 where the stated model is right), and the re-solve was worse. (A
rule on the variance share instead depends on the stated sigmas: with odometry stated 5x
too loose it left too few rows to solve.)

Each drone's odometry rotation and translation scales have their prior centred on each
other's current scale (``pair_odometry``): one odometry covariance is stated by one source,
and the rotation of a ground robot is seen only through lever arms (redundancy ~1 of 180
rows), so on its own it would stay at the stated sigma while the translation moved, which
unbalanced the solve more than the misstatement did.

The evidence is the Laplace marginal likelihood of the linearised model,
``-1/2 (sum w e^2 + sum log s + log det A'WA)`` up to a constant, over the rows kept under
both the stated and the calibrated model, so that the two are compared on the same data.

The exact hat diagonal needs the inverse normal matrix on the rows' pattern: banded where
the poses allow (:mod:`.normal`), dense otherwise; graphs beyond ``max_variables`` are
refused with a reason rather than approximated.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

from rfgraph.estimation.calibration.normal import TooLargeForDense, solve_normal
from rfgraph.estimation.calibration.rows import Rows

EVIDENCE_PATIENCE = 2
"""The iteration stops when this many updates in a row did not raise the evidence: the
iterate of the highest evidence is what is kept (on the ranging team, 12 iterations and 6
gave the same scales)."""
MAX_SCALE_VARIANCE = 1e6
"""A variance scale beyond this (or below its inverse) is a runaway: the iteration stops."""


@dataclass(frozen=True)
class VceSettings:
    prior_dof: float = 2.0
    min_redundancy: float = 1.0
    gate_sigmas: float = 5.0
    iterations: int = 12
    tolerance: float = 0.01
    max_variables: int = 6000
    max_offset_messages: int = 1
    pair_odometry: bool = True


@dataclass
class VceOutcome:
    """Variance scales per group (relative to the rows' sigmas) and the evidence."""

    status: str
    """"converged", "max_iterations", "diverged" or "skipped" (see ``reason``)."""
    reason: str = ""
    variance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    redundancy: np.ndarray = field(default_factory=lambda: np.zeros(0))
    chi2: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Squared residuals per group in the rows' (stated) units, at the final iterate."""
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    frozen: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    iterations: int = 0
    evidence_gain: float = 0.0
    """Log evidence (nats) of the calibrated model minus that of the rows' model."""
    stated_chi2_over_redundancy: np.ndarray = field(default_factory=lambda: np.zeros(0))
    loo_gain: float = 0.0
    """Leave-one-out log predictive density (nats) of the calibrated model minus that of
    the rows' model, summed over the rows both keep (:func:`_loo`)."""


@dataclass
class _Fit:
    active: np.ndarray
    residual: np.ndarray
    hat: np.ndarray
    logdet: float


def _fit(
    rows: Rows, w: np.ndarray, active: np.ndarray, with_hat: bool, max_dense: int = 6000
) -> _Fit | None:
    A = rows.A[active]
    sol = solve_normal(
        A, w[active], rows.b[active], rows.dense_columns, with_hat=with_hat, max_dense=max_dense
    )
    if sol is None:
        return None
    residual = rows.A @ sol.dx - rows.b
    hat = np.zeros(rows.A.shape[0])
    if sol.hat is not None:
        hat[active] = sol.hat
    return _Fit(active, residual, hat, sol.logdet)


def _weights(rows: Rows, variance: np.ndarray) -> np.ndarray:
    """Each row's weight: one over its variance, the sum of its parts' shares times their
    groups' variance scales (a part of no group keeps scale 1)."""
    if rows.parts_group is None:
        w = np.ones(rows.A.shape[0])
        mine = rows.group >= 0
        w[mine] = 1.0 / variance[rows.group[mine]]
        return w
    g, f = rows.parts()
    scale = np.append(np.asarray(variance, dtype=float), 1.0)[g]  # -1: the appended 1
    return 1.0 / np.sum(f * scale, axis=1)


def _components(
    rows: Rows,
    variance: np.ndarray,
    w: np.ndarray,
    on: np.ndarray,
    residual: np.ndarray,
    hat: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per group, the squared residuals ``Q_g`` (stated units) and the redundancy ``r_g``
    of the variance-component update ``s_g = Q_g / r_g`` (Foerstner's, for rows whose
    variance is a sum of parts ``s_g f_ig``):

        Q_g = s_g sum_i c_ig w_i e_i^2,   r_g = sum_i c_ig (1 - h_ii),   c_ig = s_g f_ig w_i

    (``c_ig`` is group g's share of row i's variance at the current scales; a row that is
    all one group's has c = 1, which is the plain ``sum e^2`` over ``sum 1 - h``)."""
    G = len(rows.groups)
    g, f = rows.parts()
    g, f = g[on], f[on]
    var = np.append(np.asarray(variance, dtype=float), 1.0)
    share = f * var[g] * w[on, None]
    mine = g >= 0
    ew = (w[on] * residual[on] ** 2)[:, None] * np.ones_like(share)
    red = (1.0 - hat[on])[:, None] * np.ones_like(share)
    chi2 = np.bincount(g[mine], weights=(share * ew)[mine], minlength=G) * var[:G]
    r = np.bincount(g[mine], weights=(share * red)[mine], minlength=G)
    return chi2, r


def _gate(rows: Rows, residual: np.ndarray, w: np.ndarray, gate_sigmas: float) -> np.ndarray:
    if not (gate_sigmas > 0 and math.isfinite(gate_sigmas)):
        return np.ones(rows.A.shape[0], dtype=bool)
    return ~rows.gated | (np.abs(residual) * np.sqrt(w) <= gate_sigmas)


MIN_ROWS = 30
"""Each group and each emitter keeps at least this many rows (those nearest their
keyframes) in the estimation: the measurements of one link or one emitter can all come at
one phase of the odometry, and would all be left out."""


def usable(rows: Rows, max_offset_messages: int) -> np.ndarray:
    """(m,) bool: the rows the estimation uses: all but the measurements whose offset from
    their sparse keyframe spans more than ``max_offset_messages`` odometry messages (an
    odometry offset error that the keyframe's odometry factor and the neighbouring
    measurements share: the rows treat those errors as independent, so their residuals
    and redundancies fit no scale, module docstring), except that each group and each
    emitter keeps its :data:`MIN_ROWS` nearest to their keyframes."""
    if rows.offset_messages is None:
        return np.ones(rows.A.shape[0], dtype=bool)
    span = rows.offset_messages
    keep = span <= max_offset_messages

    def at_least(members: np.ndarray) -> None:
        if members.size == 0 or np.count_nonzero(keep[members]) >= MIN_ROWS:
            return
        limit = np.sort(span[members])[min(MIN_ROWS, members.size) - 1]
        keep[members[span[members] <= limit]] = True

    order = np.argsort(rows.group, kind="stable")
    starts = np.searchsorted(rows.group[order], np.arange(len(rows.groups) + 1))
    for g in range(len(rows.groups)):
        at_least(order[starts[g] : starts[g + 1]])
    if rows.dense_columns is not None and rows.dense_columns.any():
        by_column = sparse.csc_matrix(rows.A)
        for c in np.flatnonzero(rows.dense_columns)[::3]:  # an emitter's first coordinate
            at_least(by_column.indices[by_column.indptr[c] : by_column.indptr[c + 1]])
    return keep


def _loo(fit: _Fit, w: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row's leave-one-out log predictive density (the held-out innovation of the row
    predicted by all the others: residual ``e / (1 - h)``, variance ``v / (1 - h)`` for a
    row of variance ``v = 1 / w`` and hat ``h``, exact for the linear model), and the rows
    it is defined on (active, with ``1 - h`` above 1e-3)."""
    free = 1.0 - fit.hat
    ok = active & (free > 1e-3)
    out = np.zeros(len(w))
    v, f, e = 1.0 / w[ok], free[ok], fit.residual[ok]
    out[ok] = -0.5 * (np.log(2.0 * math.pi * v / f) + e * e / (f * v))
    return out, ok


def _log_evidence(fit: _Fit, w: np.ndarray) -> float:
    a = fit.active
    e = fit.residual[a]
    return -0.5 * (float(np.sum(w[a] * e * e)) - float(np.sum(np.log(w[a]))) + fit.logdet)


def _evidence(rows: Rows, variance: np.ndarray, active: np.ndarray) -> float | None:
    w = _weights(rows, variance)
    fit = _fit(rows, w, active, with_hat=False)
    return None if fit is None else _log_evidence(fit, w)


def estimate(
    rows: Rows, settings: VceSettings, prior_centre: np.ndarray | None = None
) -> VceOutcome:
    """Variance scales of ``rows.groups`` relative to the rows' sigmas (module docstring).

    Args:
        prior_centre: per group, the variance scale the prior is centred on (default 1:
            the rows' sigmas; a later round centres it on the stated sigmas).
    """
    if not rows.groups:
        return VceOutcome("skipped", "no measurement group to calibrate")
    try:
        return _estimate(rows, settings, prior_centre)
    except TooLargeForDense as exc:
        return VceOutcome(
            "skipped",
            f"{exc}: more than calibrate.max_variables = {settings.max_variables} for the "
            "dense inverse the exact redundancy then needs",
        )


def _estimate(rows: Rows, settings: VceSettings, prior_centre: np.ndarray | None) -> VceOutcome:
    G = len(rows.groups)
    centre = np.ones(G) if prior_centre is None else np.asarray(prior_centre, dtype=float)
    counts = np.bincount(rows.group[rows.group >= 0], minlength=G)
    variance = np.ones(G)
    w = _weights(rows, variance)
    keep = usable(rows, settings.max_offset_messages)
    active = keep & _gate(rows, -rows.b, w, settings.gate_sigmas)
    converged = False
    previous: tuple[np.ndarray, np.ndarray] = (np.zeros(G), np.zeros(G))
    stated_cache: dict[bytes, float | None] = {}
    best: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
    status, it = "max_iterations", 0
    chi2: np.ndarray = np.zeros(G)
    red: np.ndarray = np.zeros(G)
    stated_ratio = np.full(G, math.nan)
    nu0 = settings.prior_dof
    stale = 0
    stated_loo = best_loo = (np.zeros(rows.A.shape[0]), np.zeros(rows.A.shape[0], dtype=bool))
    for it in range(1, settings.iterations + 1):  # noqa: B007 - reported
        fit = _fit(rows, w, active, True, settings.max_variables)
        if fit is None:
            why = "the normal matrix is not positive definite"
            return VceOutcome("skipped", why, iterations=it)
        if it > 1:  # the evidence of the previous update, on the rows it keeps
            key = np.packbits(active).tobytes()
            if key not in stated_cache:
                stated_cache[key] = _evidence(rows, np.ones(G), active)
            here, there = _log_evidence(fit, w), stated_cache[key]
            if there is not None and (best is None or here - there > best[0]):
                best, stale = (here - there, variance.copy(), *previous), 0
                best_loo = _loo(fit, w, active)
            else:
                stale += 1
            if converged or stale >= EVIDENCE_PATIENCE:
                status = "converged"
                break
        chi2, red = _components(rows, variance, w, active, fit.residual, fit.hat)
        if it == 1:
            with np.errstate(invalid="ignore", divide="ignore"):
                stated_ratio = chi2 / np.where(red > 0, red, math.nan)
            stated_loo = _loo(fit, w, active)
        frozen = red < settings.min_redundancy
        c = _paired_centre(rows.groups, centre, variance) if settings.pair_odometry else centre
        new = np.where(frozen, c, (nu0 * c + chi2) / (nu0 + np.maximum(red, 0.0)))
        if np.any(new > MAX_SCALE_VARIANCE) or np.any(new < 1.0 / MAX_SCALE_VARIANCE):
            worst = rows.groups[int(np.argmax(np.abs(np.log(new))))]
            return VceOutcome(
                "diverged", f"the scale of {worst} ran away (iteration {it})", iterations=it
            )
        step = float(np.max(np.abs(np.log(new / variance))))
        previous = (chi2, red)
        variance = new
        w = _weights(rows, variance)
        active = keep & _gate(rows, fit.residual, w, settings.gate_sigmas)
        if step < settings.tolerance:
            status, converged = "converged", True
    else:  # the last update's evidence
        final = _fit(rows, w, active, with_hat=True)
        there = _evidence(rows, np.ones(G), active)
        if final is not None and there is not None:
            here = _log_evidence(final, w)
            if best is None or here - there > best[0]:
                best = (here - there, variance.copy(), *previous)
                best_loo = _loo(final, w, active)
    if best is None:
        return VceOutcome("skipped", "the evidence could not be computed", iterations=it)
    gain, variance, chi2, red = best
    both = stated_loo[1] & best_loo[1]
    loo_gain = float(np.sum(best_loo[0][both] - stated_loo[0][both]))
    return VceOutcome(
        status,
        "",
        variance,
        red,
        chi2,
        counts,
        red < settings.min_redundancy,
        it,
        gain,
        stated_ratio,
        loo_gain,
    )


def evidence_gain(
    rows: Rows,
    scales: Mapping[str, float],
    stated: Mapping[str, float],
    gate_sigmas: float,
    max_offset_messages: int = 1,
) -> float | None:
    """Log evidence (nats) of the rows' own model over the stated one, at the rows'
    linearisation point: ``rows`` whitened with the sigmas ``scales`` gave (sigma factors per
    group), ``stated`` the factors of the model compared with (missing: 1)."""
    G = len(rows.groups)
    mine = np.ones(G)
    other = np.array([(_factor(stated, g) / _factor(scales, g)) ** 2 for g in rows.groups])
    active = usable(rows, max_offset_messages)
    active &= _gate(rows, -rows.b, _weights(rows, mine), gate_sigmas)
    active &= _gate(rows, -rows.b, _weights(rows, other), gate_sigmas)
    here, there = _evidence(rows, mine, active), _evidence(rows, other, active)
    return None if here is None or there is None else here - there


def _factor(scales: Mapping[str, float], group: str) -> float:
    return scales.get(group, scales.get(group.split("/", 1)[0], 1.0))


_PARTNER = {
    "odometry_rotation": "odometry_translation",
    "odometry_translation": "odometry_rotation",
}


def _paired_centre(groups: tuple[str, ...], centre: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """The prior centres with each drone's odometry rotation and translation centred on the
    other's current scale (relative to its own centre): one odometry covariance is stated by
    one source, so a group the data barely determine (a rotation seen only through lever
    arms) follows its well-determined partner rather than the stated sigma, and a pair the
    data determine both is left to them."""
    out = centre.copy()
    index = {g: i for i, g in enumerate(groups)}
    for g, i in index.items():
        family, _, drone = g.partition("/")
        other = _PARTNER.get(family)
        j = None if other is None else index.get(f"{other}/{drone}")
        if j is not None:
            out[i] = centre[i] * variance[j] / centre[j]
    return out
