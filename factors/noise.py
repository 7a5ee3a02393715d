"""Noise models for measurement factors: a Gaussian sigma, optionally behind a robust kernel.

The one place that turns ``(sigma, robust, robust_k)`` into a GTSAM noise model, used by every
factor constructor here and by the graph builder.

Robust kernels and their default thresholds ``robust_k`` (in sigmas of the whitened residual).
Each default is the textbook tuning constant that keeps 95 % asymptotic efficiency when the
noise really is Gaussian, so the kernel costs little on clean data and only bites on outliers:

=========  =========  ======================================================================
kernel     default k  behaviour beyond k sigmas
=========  =========  ======================================================================
huber      1.345      loss grows linearly (weight k/|r|); convex, never ignores a residual
cauchy     2.3849     loss grows logarithmically (weight 1/(1+(r/k)^2)); not convex
tukey      4.6851     loss is constant (weight 0): a residual beyond k is ignored entirely
=========  =========  ======================================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gtsam
import numpy as np

from rfgraph.config import RobustKernel
from rfgraph.errors import ConfigError, RecordError

__all__ = ["DEFAULT_ROBUST_K", "RobustKernel", "noise_model", "robust_estimator"]

DEFAULT_ROBUST_K: dict[str, float] = {"huber": 1.345, "cauchy": 2.3849, "tukey": 4.6851}
"""Default threshold of each robust kernel, in sigmas (95 % Gaussian efficiency)."""

_ESTIMATORS: dict[
    str,
    type[gtsam.noiseModel.mEstimator.Huber]
    | type[gtsam.noiseModel.mEstimator.Cauchy]
    | type[gtsam.noiseModel.mEstimator.Tukey],
] = {
    "huber": gtsam.noiseModel.mEstimator.Huber,
    "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
    "tukey": gtsam.noiseModel.mEstimator.Tukey,
}


def _sigmas(sigma: float | Sequence[float] | np.ndarray) -> np.ndarray:
    s = np.atleast_1d(np.asarray(sigma, dtype=float))
    if s.ndim != 1 or s.size == 0:
        raise RecordError(f"sigma must be a number or a 1-D list of numbers, got {sigma!r}")
    for i, x in enumerate(s):
        if not math.isfinite(x) or x <= 0.0:
            where = "sigma" if s.size == 1 else f"sigma[{i}]"
            raise RecordError(f"{where} must be positive and finite, got {x:g}")
    return s


def _threshold(robust_k: float) -> float:
    k = robust_k
    if isinstance(k, bool) or not isinstance(k, int | float) or not math.isfinite(k) or k <= 0:
        raise ConfigError(f"robust_k must be a positive number of sigmas, got {robust_k!r}")
    return float(k)


def robust_estimator(
    robust: str, robust_k: float | None = None, *, block: bool = False
) -> gtsam.noiseModel.mEstimator.Base:
    """The GTSAM M-estimator for a kernel name.

    Args:
        robust: ``"huber"``, ``"cauchy"`` or ``"tukey"``.
        robust_k: Threshold in sigmas; ``None`` takes :data:`DEFAULT_ROBUST_K`.
        block: Weight a vector residual by the kernel of its norm (``True``) instead of
            weighting each component by its own kernel (``False``, the default, so that each
            measurement stacked in a grouped factor is its own outlier candidate).

    Raises:
        ConfigError: Unknown kernel name or a threshold that is not a positive number.
    """
    if robust not in _ESTIMATORS:
        raise ConfigError(
            f"robust kernel must be one of {sorted(_ESTIMATORS)} or None, got {robust!r}"
        )
    k = DEFAULT_ROBUST_K[robust] if robust_k is None else _threshold(robust_k)
    scheme = gtsam.noiseModel.mEstimator.Base.ReweightScheme
    return _ESTIMATORS[robust].Create(k, scheme.Block if block else scheme.Scalar)


def noise_model(
    sigma: float | Sequence[float] | np.ndarray,
    robust: RobustKernel | None = None,
    robust_k: float | None = None,
    *,
    block: bool = False,
) -> gtsam.noiseModel.Base:
    """A Gaussian noise model, wrapped in a robust kernel if one is asked for.

    Args:
        sigma: Standard deviation of the residual, in the residual's unit (metres for every
            factor here). A number gives a 1-D model; a sequence gives one sigma per component.
        robust: ``None`` (plain least squares), ``"huber"``, ``"cauchy"`` or ``"tukey"``.
        robust_k: Kernel threshold in sigmas; ``None`` takes :data:`DEFAULT_ROBUST_K`.
            Ignored (but still validated) when ``robust`` is ``None``.
        block: For vector residuals only; see :func:`robust_estimator`.

    Returns:
        ``noiseModel.Isotropic`` (one sigma), ``noiseModel.Diagonal`` (several), or
        ``noiseModel.Robust`` around one of them.

    Raises:
        RecordError: A sigma that is not a positive finite number.
        ConfigError: Unknown kernel or bad threshold.
    """
    base: gtsam.noiseModel.Diagonal  # Isotropic is a Diagonal
    if type(sigma) is float and math.isfinite(sigma) and sigma > 0.0:
        base = gtsam.noiseModel.Isotropic.Sigma(1, sigma)  # the common case, without NumPy
    elif (
        type(sigma) is list
        and sigma
        and type(sigma[0]) is float
        and math.isfinite(sigma[0])
        and sigma[0] > 0.0
        and all(x == sigma[0] for x in sigma)
    ):  # n equal sigmas (grouped factors), without NumPy
        base = gtsam.noiseModel.Isotropic.Sigma(len(sigma), sigma[0])
    else:
        s = _sigmas(sigma)
        if s.size == 1 or bool(np.all(s == s[0])):
            base = gtsam.noiseModel.Isotropic.Sigma(int(s.size), float(s[0]))
        else:
            base = gtsam.noiseModel.Diagonal.Sigmas(s)
    if robust is None:
        if robust_k is not None:
            _threshold(robust_k)  # validated all the same, so a typo never goes unnoticed
        return base
    return gtsam.noiseModel.Robust.Create(robust_estimator(robust, robust_k, block=block), base)
