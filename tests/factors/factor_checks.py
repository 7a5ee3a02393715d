"""Shared helpers for the factor tests: numerical Jacobians and random configurations."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.utils.numerical_derivative import numericalDerivative11


def value_at(values: gtsam.Values, key: int) -> gtsam.Pose3 | np.ndarray | float:
    """The Pose3, Point3 or float stored at ``key`` (the variable types of rfgraph)."""
    for read in (values.atPose3, values.atPoint3, values.atDouble):
        try:
            return read(key)
        except RuntimeError:
            continue
    raise KeyError(key)


def dim_of(value: gtsam.Pose3 | np.ndarray | float) -> int:
    if isinstance(value, gtsam.Pose3):
        return 6
    return 1 if isinstance(value, float) else 3


def numerical_jacobians(
    factor: gtsam.NonlinearFactor, values: gtsam.Values, delta: float = 1e-5
) -> list[np.ndarray]:
    """d whitenedError / d tangent of each key, by central differences along retractions."""
    blocks = []
    for key in factor.keys():

        def err(x, key=key):
            v = gtsam.Values(values)
            v.update(key, x)
            return factor.whitenedError(v)

        x0 = value_at(values, key)
        if isinstance(x0, float):  # a scalar variable: central differences by hand
            blocks.append(((err(x0 + delta) - err(x0 - delta)) / (2 * delta)).reshape(-1, 1))
            continue
        blocks.append(numericalDerivative11(err, x0, delta))
    return blocks


def analytic_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> list[np.ndarray]:
    """The whitened Jacobian blocks of ``factor.linearize(values)``, in key order."""
    a, _ = factor.linearize(values).jacobian()
    dims = [dim_of(value_at(values, k)) for k in factor.keys()]
    return np.split(a, np.cumsum(dims)[:-1], axis=1)


def assert_jacobians_match(
    factor: gtsam.NonlinearFactor, values: gtsam.Values, atol: float = 1e-6
) -> None:
    """Analytic and numerical Jacobians agree (relative to the block's scale)."""
    for key, ana, num in zip(
        factor.keys(),
        analytic_jacobians(factor, values),
        numerical_jacobians(factor, values),
        strict=True,
    ):
        scale = max(1.0, float(np.abs(num).max()))
        np.testing.assert_allclose(
            ana, num, atol=atol * scale, err_msg=f"key {gtsam.DefaultKeyFormatter(key)}"
        )


def random_pose(rng: np.random.Generator, center: np.ndarray, spread_m: float) -> gtsam.Pose3:
    """A pose with a uniformly random rotation, within ``spread_m`` of ``center``."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    rot = gtsam.Rot3.Quaternion(q[3], q[0], q[1], q[2])
    return gtsam.Pose3(rot, center + rng.uniform(-spread_m, spread_m, size=3))


def emitter_at(rng: np.random.Generator, origin: np.ndarray, dist_lo: float, dist_hi: float):
    """A point at a random direction and a distance in [dist_lo, dist_hi] metres of origin."""
    d = rng.normal(size=3)
    return origin + d / np.linalg.norm(d) * rng.uniform(dist_lo, dist_hi)


CONFIGS = {
    # name: (receiver spread m, emitter distance range m from the first receiver)
    "random": (20.0, (5.0, 200.0)),
    "near": (0.3, (0.2, 0.9)),
    "far": (50.0, (1500.0, 5000.0)),
}
"""Geometries every factor is checked at: near (< 1 m), far (> 1 km) and in between."""

LEVER_ARM = np.array([0.12, -0.05, 0.31])
"""A lever arm (m, body frame) used in the tests."""
