"""TDOA as two C++ range-plus-offset factors: Jacobians, and the same cost as the pair factor."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from factor_checks import (
    CONFIGS,
    LEVER_ARM,
    analytic_jacobians,
    assert_jacobians_match,
    emitter_at,
    random_pose,
)
from gtsam.symbol_shorthand import B, L, X

from rfgraph.errors import ConfigError, RecordError
from rfgraph.factors import tdoa_factor, tdoa_offset_initial, tdoa_pseudorange_factors

TDOA_M, SIGMA_M = 0.7, 0.4


def _scene(rng: np.random.Generator, config: str) -> gtsam.Values:
    spread, (lo, hi) = CONFIGS[config]
    center = rng.uniform(-100, 100, size=3)
    v = gtsam.Values()
    pa, pb = random_pose(rng, center, spread), random_pose(rng, center, spread)
    v.insert(X(0), pa)
    v.insert(X(1), pb)
    v.insert(L(0), emitter_at(rng, pa.translation(), lo, hi))
    v.insert(B(0), float(rng.normal(0.0, 50.0)))
    return v


def _antenna(pose: gtsam.Pose3, arm) -> np.ndarray:
    return pose.transformFrom(np.zeros(3) if arm is None else np.asarray(arm, float))


def _with_offset_at_its_minimum(v: gtsam.Values, arms) -> gtsam.Values:
    e = v.atPoint3(L(0))
    da = np.linalg.norm(e - _antenna(v.atPose3(X(0)), arms[0]))
    db = np.linalg.norm(e - _antenna(v.atPose3(X(1)), arms[1]))
    out = gtsam.Values(v)
    out.update(B(0), tdoa_offset_initial(da, db, TDOA_M))
    return out


ARMS = {"no-arm": (None, None), "shared-arm": (LEVER_ARM, LEVER_ARM), "a-only": (LEVER_ARM, None)}


def _factors(arms, **kw) -> gtsam.NonlinearFactorGraph:
    body_t_antenna = None if all(a is None for a in arms) else [arms[0], arms[1]]
    return tdoa_pseudorange_factors(
        X(0), X(1), L(0), B(0), TDOA_M, SIGMA_M, body_t_antenna=body_t_antenna, **kw
    )


def _pair(arms, **kw) -> gtsam.NonlinearFactor:
    body_t_antenna = None if all(a is None for a in arms) else [arms[0], arms[1]]
    return tdoa_factor(X(0), X(1), L(0), TDOA_M, SIGMA_M, body_t_antenna=body_t_antenna, **kw)


@pytest.mark.parametrize("arms", sorted(ARMS))
@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_jacobians_match_numerical(config, arms):
    rng = np.random.default_rng(abs(hash((config, arms))) % 2**32)
    for _ in range(3):
        v = _scene(rng, config)
        graph = _factors(ARMS[arms])
        assert graph.size() == 2
        for i in range(2):
            assert not isinstance(graph.at(i), gtsam.CustomFactor)
            assert_jacobians_match(graph.at(i), v)


@pytest.mark.parametrize("arms", sorted(ARMS))
@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_residual_difference_is_the_tdoa_residual_and_the_minimum_is_the_pair_cost(config, arms):
    rng = np.random.default_rng(7)
    for _ in range(5):
        v = _scene(rng, config)
        graph, pair = _factors(ARMS[arms]), _pair(ARMS[arms])
        fa, fb = (graph.at(i).unwhitenedError(v)[0] for i in range(2))
        assert fa - fb == pytest.approx(pair.unwhitenedError(v)[0], abs=1e-9)
        at_min = _with_offset_at_its_minimum(v, ARMS[arms])
        fa, fb = (graph.at(i).unwhitenedError(at_min)[0] for i in range(2))
        assert fa == pytest.approx(-fb, abs=1e-9)
        assert graph.error(at_min) == pytest.approx(pair.error(v), rel=1e-9, abs=1e-12)
        assert graph.error(v) >= graph.error(at_min) - 1e-12  # it is the minimum over b


@pytest.mark.parametrize("kernel", ["huber", "cauchy", "tukey"])
def test_kernels_act_on_the_pair_residual(kernel):
    """Huber is exact for any residual; the redescending kernels are exact on inliers."""
    rng = np.random.default_rng(3)
    for scale in (0.1, 0.5, 1.0, 3.0, 30.0):
        v = _scene(rng, "random")
        e, pa, pb = v.atPoint3(L(0)), v.atPose3(X(0)), v.atPose3(X(1))
        # move the emitter so that the pair residual is `scale` sigmas
        geometric = np.linalg.norm(e - pa.translation()) - np.linalg.norm(e - pb.translation())
        tdoa = geometric - scale * SIGMA_M
        graph = tdoa_pseudorange_factors(X(0), X(1), L(0), B(0), tdoa, SIGMA_M, robust=kernel)
        pair = tdoa_factor(X(0), X(1), L(0), tdoa, SIGMA_M, robust=kernel)
        da = np.linalg.norm(e - pa.translation())
        db = np.linalg.norm(e - pb.translation())
        at_min = gtsam.Values(v)
        at_min.update(B(0), tdoa_offset_initial(da, db, tdoa))
        if kernel == "huber" or scale <= 1.0:
            assert graph.error(at_min) == pytest.approx(pair.error(v), rel=1e-9)
        else:  # never more than the pair's cost
            assert graph.error(at_min) <= pair.error(v) * (1 + 1e-9)


def test_eliminating_the_offset_gives_the_pair_information():
    """Schur complement of b in the linearised pair == information of the TDOA factor."""
    rng = np.random.default_rng(11)
    v = _scene(rng, "random")
    graph, pair = _factors(ARMS["a-only"]), _pair(ARMS["a-only"])
    rows = []
    for i in range(2):
        f = graph.at(i)
        blocks = dict(zip(f.keys(), analytic_jacobians(f, v), strict=True))
        rows.append(
            np.hstack(
                [blocks.get(k, np.zeros((1, 6 if k != L(0) else 3))) for k in (X(0), X(1), L(0))]
                + [blocks[B(0)]]
            )
        )
    A = np.vstack(rows)
    H = A.T @ A
    n = H.shape[0] - 1
    schur = H[:n, :n] - np.outer(H[:n, n], H[n, :n]) / H[n, n]
    J = np.hstack(analytic_jacobians(pair, v))
    np.testing.assert_allclose(schur, J.T @ J, atol=1e-9 * max(1.0, np.abs(J.T @ J).max()))


def test_emitter_at_an_antenna_is_finite():
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, 0.2, 0.3), np.array([1.0, 2.0, 3.0]))
    v = gtsam.Values()
    v.insert(X(0), pose)
    v.insert(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([5.0, 2.0, 3.0])))
    v.insert(L(0), pose.translation())
    v.insert(B(0), 0.0)
    graph = tdoa_pseudorange_factors(X(0), X(1), L(0), B(0), 0.0, 1.0)
    for i in range(2):
        a, b = graph.at(i).linearize(v).jacobian()
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))


def test_offset_initial_is_the_midpoint():
    assert tdoa_offset_initial(10.0, 4.0, 2.0) == pytest.approx(-6.0)
    fa, fb = 10.0 - 6.0 - 2.0, 4.0 - 6.0
    assert fa == pytest.approx(-fb) and fa - fb == pytest.approx(10.0 - 4.0 - 2.0)
    assert math.isfinite(tdoa_offset_initial(0.0, 0.0, 0.0))


@pytest.mark.parametrize(
    "build, error",
    [
        (lambda: tdoa_pseudorange_factors(X(0), X(0), L(0), B(0), 1.0, 1.0), RecordError),
        (lambda: tdoa_pseudorange_factors(X(0), X(1), L(0), L(0), 1.0, 1.0), RecordError),
        (lambda: tdoa_pseudorange_factors(X(0), X(1), L(0), B(0), math.nan, 1.0), RecordError),
        (lambda: tdoa_pseudorange_factors(X(0), X(1), L(0), B(0), 1.0, 0.0), RecordError),
        (
            lambda: tdoa_pseudorange_factors(X(0), X(1), L(0), B(0), 1.0, 1.0, robust="l1"),
            ConfigError,
        ),
        (
            lambda: tdoa_pseudorange_factors(
                X(0), X(1), L(0), B(0), 1.0, 1.0, robust="huber", robust_k=-1.0
            ),
            ConfigError,
        ),
        (
            lambda: tdoa_pseudorange_factors(
                X(0), X(1), L(0), B(0), 1.0, 1.0, body_t_antenna=[1, 2]
            ),
            ConfigError,
        ),
    ],
)
def test_bad_input_raises_a_project_error(build, error):
    with pytest.raises(error):
        build()
