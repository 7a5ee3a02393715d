"""Chi-square quantiles and the band of a mean NEES (dimensionless).

Computed here (regularised incomplete gamma function, inverted by bisection) so that SciPy is
not a runtime dependency.
"""

from __future__ import annotations

import math
from statistics import NormalDist

from rfgraph.errors import RecordError


def _gamma_p(a: float, x: float) -> float:
    """Regularised lower incomplete gamma P(a, x) (series or continued fraction)."""
    if x <= 0.0:
        return 0.0
    log_prefix = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:  # series, converges fast here
        term = total = 1.0 / a
        n = a
        while abs(term) > abs(total) * 1e-15:
            n += 1.0
            term *= x / n
            total += term
        return total * math.exp(log_prefix)
    # Lentz's continued fraction for Q(a, x) = 1 - P(a, x).
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return 1.0 - math.exp(log_prefix) * h


def chi2_quantile(q: float, dof: float) -> float:
    """Quantile of the chi-square distribution with ``dof`` degrees of freedom.

    Inverts the CDF ``P(dof/2, x/2)`` by bisection, bracketed around the Wilson-Hilferty
    approximation; accurate to ~1e-10 relative.

    Args:
        q: probability in (0, 1).
        dof: degrees of freedom, > 0.
    """
    if not 0.0 < q < 1.0:
        raise RecordError(f"chi2_quantile: probability must be in (0, 1), got {q}")
    if dof <= 0:
        raise RecordError(f"chi2_quantile: degrees of freedom must be positive, got {dof}")
    z = NormalDist().inv_cdf(q)
    wh = dof * max(1.0 - 2.0 / (9.0 * dof) + z * math.sqrt(2.0 / (9.0 * dof)), 0.0) ** 3
    lo, hi = 0.0, max(2.0 * wh, dof + 10.0 * math.sqrt(2.0 * dof) + 50.0)
    while _gamma_p(dof / 2.0, hi / 2.0) < q:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _gamma_p(dof / 2.0, mid / 2.0) < q:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * max(hi, 1e-300):
            break
    return 0.5 * (lo + hi)


def nees_bounds(n_samples: int, dof: int = 3, p: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the average NEES of ``n_samples`` consistent estimates.

    If the estimator is consistent, ``n_samples * mean NEES`` is chi-square with
    ``n_samples * dof`` degrees of freedom; the average NEES lies within the returned bounds
    with probability ``p``.

    Args:
        n_samples: number of independent NEES values averaged (>= 1).
        dof: dimension of each error (3 for a position).
        p: two-sided probability of the interval, in (0, 1).

    Returns:
        ``(lower, upper)`` bounds of the average NEES (dimensionless).
    """
    if n_samples < 1:
        raise RecordError(f"nees_bounds: need at least one sample, got {n_samples}")
    if not 0.0 < p < 1.0:
        raise RecordError(f"nees_bounds: probability must be in (0, 1), got {p}")
    k = n_samples * dof
    lower = chi2_quantile((1.0 - p) / 2.0, k) / n_samples
    upper = chi2_quantile((1.0 + p) / 2.0, k) / n_samples
    return lower, upper
