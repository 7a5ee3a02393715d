"""Every factor's analytic Jacobians against numerical derivatives, in many geometries."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from factor_checks import CONFIGS, LEVER_ARM, assert_jacobians_match, emitter_at, random_pose
from gtsam.symbol_shorthand import L, X

from rfgraph.factors import (
    altitude_factor,
    peer_range_factor,
    range_factor,
    tdoa_factor,
    tdoa_pairs_factor,
)


def _scene(rng, config: str, n_poses: int):
    spread, (lo, hi) = CONFIGS[config]
    center = rng.uniform(-100, 100, size=3)
    values = gtsam.Values()
    poses = [random_pose(rng, center, spread) for _ in range(n_poses)]
    for i, p in enumerate(poses):
        values.insert(X(i), p)
    values.insert(L(0), emitter_at(rng, poses[0].translation(), lo, hi))
    return values


def _tdoa(values, arm, native):
    return tdoa_factor(X(0), X(1), L(0), 0.7, 1.0, body_t_antenna=arm)


def _tdoa_per_receiver_arms(values, arm, native):
    arms = None if arm is None else [arm, -2.0 * arm]
    return tdoa_factor(X(0), X(1), L(0), 0.7, 1.0, body_t_antenna=arms)


def _pairs(values, arm, native):
    # the pairs of one emission heard by three drones, and one more on a fourth pose
    arms = None if arm is None else [[arm, None], [arm, 0.5 * arm], None, [-arm, arm]]
    return tdoa_pairs_factor(
        [(X(0), X(1)), (X(0), X(2)), (X(1), X(2)), (X(3), X(1))],
        L(0),
        [0.3, -1.0, 2.0, 0.1],
        [1.0, 2.0, 0.5, 1.0],
        body_t_antenna=arms,
    )


def _range(values, arm, native):
    return range_factor(X(0), L(0), 10.0, 1.0, body_t_antenna=arm, native=native)


def _peer(values, arm, native):
    return peer_range_factor(X(0), X(1), 3.0, 1.0, body_t_antenna=arm, native=native)


def _peer_two_arms(values, arm, native):
    arms = None if arm is None else [arm, [0.0, 0.2, -0.1]]
    return peer_range_factor(X(0), X(1), 3.0, 1.0, body_t_antenna=arms, native=native)


def _peer_arm_on_b_only(values, arm, native):
    arms = None if arm is None else [None, arm]
    return peer_range_factor(X(0), X(1), 3.0, 1.0, body_t_antenna=arms, native=native)


def _altitude(values, arm, native):
    return altitude_factor(X(0), 12.0, 0.5, body_t_antenna=arm, native=native)


BUILDERS = {
    "tdoa": _tdoa,
    "tdoa-arms-ab": _tdoa_per_receiver_arms,
    "tdoa-pairs": _pairs,
    "range": _range,
    "peer": _peer,
    "peer-two-arms": _peer_two_arms,
    "peer-arm-b": _peer_arm_on_b_only,
    "altitude": _altitude,
}


@pytest.mark.parametrize("native", [True, False], ids=["native", "python"])
@pytest.mark.parametrize("arm", [None, LEVER_ARM], ids=["no-arm", "arm"])
@pytest.mark.parametrize("config", sorted(CONFIGS))
@pytest.mark.parametrize("kind", sorted(BUILDERS))
def test_analytic_jacobians_match_numerical(kind, config, arm, native):
    if not native and kind.startswith("tdoa"):
        pytest.skip("TDOA has only the Python implementation")
    rng = np.random.default_rng(abs(hash((kind, config, native, arm is None))) % 2**32)
    for _ in range(3):
        values = _scene(rng, config, 4)
        factor = BUILDERS[kind](values, arm, native)
        assert_jacobians_match(factor, values)
