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
iteration stops when no scale moves by more than the tolerance; it reports divergence when a
scale runs away, and keeps the iterate of the highest evidence (intermediate ones can be
better than the last).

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

from rfgraph.estimation.calibration.normal import TooLargeForDense, solve_normal
from rfgraph.estimation.calibration.rows import Rows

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
    w = np.ones(rows.A.shape[0])
    mine = rows.group >= 0
    w[mine] = 1.0 / variance[rows.group[mine]]
    return w


def _gate(rows: Rows, residual: np.ndarray, w: np.ndarray, gate_sigmas: float) -> np.ndarray:
    if not (gate_sigmas > 0 and math.isfinite(gate_sigmas)):
        return np.ones(rows.A.shape[0], dtype=bool)
    return ~rows.gated | (np.abs(residual) * np.sqrt(w) <= gate_sigmas)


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
    active = _gate(rows, -rows.b, w, settings.gate_sigmas)
    converged = False
    previous: tuple[np.ndarray, np.ndarray] = (np.zeros(G), np.zeros(G))
    stated_cache: dict[bytes, float | None] = {}
    best: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
    status, it = "max_iterations", 0
    chi2: np.ndarray = np.zeros(G)
    red: np.ndarray = np.zeros(G)
    stated_ratio = np.full(G, math.nan)
    nu0 = settings.prior_dof
    for it in range(1, settings.iterations + 1):  # noqa: B007 - reported
        fit = _fit(rows, w, active, not converged, settings.max_variables)
        if fit is None:
            why = "the normal matrix is not positive definite"
            return VceOutcome("skipped", why, iterations=it)
        if it > 1:  # the evidence of the previous update, on the rows it keeps
            key = np.packbits(active).tobytes()
            if key not in stated_cache:
                stated_cache[key] = _evidence(rows, np.ones(G), active)
            here, there = _log_evidence(fit, w), stated_cache[key]
            if there is not None and (best is None or here - there > best[0]):
                best = (here - there, variance.copy(), *previous)
            if converged:
                break
        on = active & (rows.group >= 0)
        chi2 = np.bincount(rows.group[on], weights=fit.residual[on] ** 2, minlength=G)
        red = np.bincount(rows.group[on], weights=1.0 - fit.hat[on], minlength=G)
        if it == 1:
            with np.errstate(invalid="ignore", divide="ignore"):
                stated_ratio = chi2 / np.where(red > 0, red, math.nan)
        frozen = red < settings.min_redundancy
        new = np.where(frozen, centre, (nu0 * centre + chi2) / (nu0 + np.maximum(red, 0.0)))
        if np.any(new > MAX_SCALE_VARIANCE) or np.any(new < 1.0 / MAX_SCALE_VARIANCE):
            worst = rows.groups[int(np.argmax(np.abs(np.log(new))))]
            return VceOutcome(
                "diverged", f"the scale of {worst} ran away (iteration {it})", iterations=it
            )
        step = float(np.max(np.abs(np.log(new / variance))))
        previous = (chi2, red)
        variance = new
        w = _weights(rows, variance)
        active = _gate(rows, fit.residual, w, settings.gate_sigmas)
        if step < settings.tolerance:
            status, converged = "converged", True
    else:  # the last update's evidence
        final = _fit(rows, w, active, with_hat=False)
        there = _evidence(rows, np.ones(G), active)
        if final is not None and there is not None:
            here = _log_evidence(final, w)
            if best is None or here - there > best[0]:
                best = (here - there, variance.copy(), *previous)
    if best is None:
        return VceOutcome("skipped", "the evidence could not be computed", iterations=it)
    gain, variance, chi2, red = best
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
    )


def evidence_gain(
    rows: Rows,
    scales: Mapping[str, float],
    stated: Mapping[str, float],
    gate_sigmas: float,
) -> float | None:
    """Log evidence (nats) of the rows' own model over the stated one, at the rows'
    linearisation point: ``rows`` whitened with the sigmas ``scales`` gave (sigma factors per
    group), ``stated`` the factors of the model compared with (missing: 1)."""
    G = len(rows.groups)
    mine = np.ones(G)
    other = np.array([(_factor(stated, g) / _factor(scales, g)) ** 2 for g in rows.groups])
    active = _gate(rows, -rows.b, _weights(rows, mine), gate_sigmas)
    active &= _gate(rows, -rows.b, _weights(rows, other), gate_sigmas)
    here, there = _evidence(rows, mine, active), _evidence(rows, other, active)
    return None if here is None or there is None else here - there


def _factor(scales: Mapping[str, float], group: str) -> float:
    return scales.get(group, scales.get(group.split("/", 1)[0], 1.0))
