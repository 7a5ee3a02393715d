"""The FDOA factor (log format v1.2): numerical Jacobians, the model, the clock rate, edges."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from factor_checks import CONFIGS, LEVER_ARM, emitter_at, random_pose
from gtsam.symbol_shorthand import C, L, V, X
from test_factors_clock import assert_jacobians_match

from rfgraph.errors import RecordError
from rfgraph.factors import (
    fdoa_factor,
    fdoa_residual_and_jacobians,
    rate_difference_m_s,
    rate_sigma_m_s,
    velocity_prior_factor,
)
from rfgraph.model import SPEED_OF_LIGHT_M_S, Fdoa

SPEEDS = {"slow": 0.05, "fast": 40.0}  # m/s: a hovering drone, a fast one
"""Scale of the receivers' velocities."""


def _rot(rng):
    return random_pose(rng, np.zeros(3), 0.0).rotation().matrix()


def scene(rng, config, speed):
    spread, (lo, hi) = CONFIGS[config]
    centre = rng.uniform(-100, 100, size=3)
    values = gtsam.Values()
    a, b = random_pose(rng, centre, spread), random_pose(rng, centre, spread)
    values.insert(X(0), a)
    values.insert(X(1), b)
    values.insert(L(0), emitter_at(rng, a.translation(), lo, hi))
    for k in range(4):
        values.insert(V(k), rng.normal(scale=SPEEDS[speed], size=3))
    for k in range(2):
        values.insert(C(k), np.array([rng.uniform(-3000, 3000), rng.uniform(-15, 15)]))
    return values


VELOCITIES = {
    "one read each": ([(V(0), 1.0)], [(V(2), 1.0)]),
    "interpolated": ([(V(0), 0.3), (V(1), 0.7)], [(V(2), 0.9), (V(3), 0.1)]),
}


@pytest.mark.parametrize("reads", sorted(VELOCITIES))
@pytest.mark.parametrize("speed", sorted(SPEEDS))
@pytest.mark.parametrize("config", sorted(CONFIGS))
@pytest.mark.parametrize("extras", ["plain", "arm+rotation", "clocks"])
def test_fdoa_jacobians_match_numerical(reads, speed, config, extras):
    rng = np.random.default_rng([11, len(reads), len(speed), len(config), len(extras)])
    va, vb = VELOCITIES[reads]
    for _ in range(3):
        values = scene(rng, config, speed)
        kwargs: dict = {}
        if extras == "arm+rotation":
            kwargs = {
                "body_t_antenna": [LEVER_ARM, None],
                "key_R_body_a": _rot(rng),
                "key_R_body_b": _rot(rng),
            }
        elif extras == "clocks":
            kwargs = {"clock_a": [(C(0), 0.3)], "clock_b": [(C(1), 2.0)]}
        factor = fdoa_factor(X(0), X(1), L(0), 1.5, 0.07, velocity_a=va, velocity_b=vb, **kwargs)
        assert_jacobians_match(factor, values)


def test_jacobians_with_the_emitter_on_the_baseline():
    """Emitter on the line through both receivers (between them and beyond): u_a = ±u_b."""
    values = gtsam.Values()
    rot = gtsam.Rot3.Ypr(0.3, -0.1, 0.2)
    values.insert(X(0), gtsam.Pose3(rot, np.array([0.0, 0.0, 50.0])))
    values.insert(X(1), gtsam.Pose3(rot, np.array([100.0, 0.0, 50.0])))
    values.insert(V(0), np.array([5.0, 1.0, 0.0]))
    values.insert(V(1), np.array([-3.0, 2.0, 0.5]))
    for x in (40.0, 350.0, -200.0):
        v = gtsam.Values(values)
        v.insert(L(0), np.array([x, 0.0, 50.0]))
        f = fdoa_factor(
            X(0), X(1), L(0), 0.0, 0.1, velocity_a=[(V(0), 1.0)], velocity_b=[(V(1), 1.0)]
        )
        assert_jacobians_match(f, v)
        assert np.all(np.isfinite(f.whitenedError(v)))


def test_the_model_is_the_spec_formula():
    """fdoa = −(carrier/c)(u_a·v_a − u_b·v_b) − carrier(β_a − β_b), with v = R·v_body."""
    rng = np.random.default_rng(3)
    values = scene(rng, "random", "fast")
    a, b = values.atPose3(X(0)), values.atPose3(X(1))
    e = values.atPoint3(L(0))
    va, vb = values.atPoint3(V(0)), values.atPoint3(V(2))
    carrier = 433e6
    beta_a, beta_b = (
        values.atVector(C(0))[1] / SPEED_OF_LIGHT_M_S,
        values.atVector(C(1))[1] / SPEED_OF_LIGHT_M_S,
    )

    def u(p):
        return (p - e) / np.linalg.norm(p - e)

    rate_a = u(a.translation()) @ (a.rotation().matrix() @ va)
    rate_b = u(b.translation()) @ (b.rotation().matrix() @ vb)
    fdoa_hz = -(carrier / SPEED_OF_LIGHT_M_S) * (rate_a - rate_b) - carrier * (beta_a - beta_b)
    record = Fdoa(0.0, "e", "a", "b", fdoa_hz, 0.1, carrier)
    f = fdoa_factor(
        X(0), X(1), L(0), rate_difference_m_s(record.fdoa_hz, carrier),
        rate_sigma_m_s(record.sigma_hz, carrier),
        velocity_a=[(V(0), 1.0)], velocity_b=[(V(2), 1.0)],
        clock_a=[(C(0), 0.0)], clock_b=[(C(1), 5.0)],
    )  # fmt: skip
    assert abs(f.unwhitenedError(values)[0]) < 1e-9
    # the NumPy form is the same model
    r, *_ = fdoa_residual_and_jacobians(
        a.matrix(), b.matrix(), e, rate_difference_m_s(fdoa_hz, carrier),
        [(va, 1.0)], [(vb, 1.0)], rate_a_m_s=[beta_a * SPEED_OF_LIGHT_M_S],
        rate_b_m_s=[beta_b * SPEED_OF_LIGHT_M_S],
    )  # fmt: skip
    assert abs(r) < 1e-9
    # and a wrong measurement is a residual of its size (m/s)
    wrong = fdoa_factor(
        X(0), X(1), L(0), rate_difference_m_s(fdoa_hz, carrier) + 0.5, 0.1,
        velocity_a=[(V(0), 1.0)], velocity_b=[(V(2), 1.0)],
        clock_a=[(C(0), 0.0)], clock_b=[(C(1), 5.0)],
    )  # fmt: skip
    assert wrong.unwhitenedError(values)[0] == pytest.approx(-0.5, abs=1e-9)


def test_the_numpy_jacobians_are_the_factors():
    rng = np.random.default_rng(5)
    values = scene(rng, "random", "fast")
    rot_a = _rot(rng)
    f = fdoa_factor(
        X(0), X(1), L(0), 0.8, 1.0, velocity_a=[(V(0), 0.4), (V(1), 0.6)],
        velocity_b=[(V(2), 1.0)], key_R_body_a=rot_a,
    )  # fmt: skip
    a, _ = f.linearize(values).jacobian()
    r, ja, jb, je, jva, jvb = fdoa_residual_and_jacobians(
        values.atPose3(X(0)).matrix(), values.atPose3(X(1)).matrix(), values.atPoint3(L(0)), 0.8,
        [(values.atPoint3(V(0)), 0.4), (values.atPoint3(V(1)), 0.6)],
        [(values.atPoint3(V(2)), 1.0)], key_R_body_a=rot_a,
    )  # fmt: skip
    np.testing.assert_allclose(a[0], np.concatenate([ja, jb, je, *jva, *jvb]), atol=1e-12)
    assert r == pytest.approx(f.unwhitenedError(values)[0], abs=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sigma_m_s": 0.0}, "sigma must be positive"),
        ({"sigma_m_s": -0.1}, "sigma must be positive"),
        ({"rate_difference": float("nan")}, "rate_difference is nan"),
        ({"velocity_b": []}, "needs its velocity"),
        ({"velocity_b": [(V(0), 1.0)]}, "appears twice"),
    ],
)
def test_bad_arguments_are_a_clear_error(kwargs, match):
    args = {"rate_difference": 0.0, "sigma_m_s": 0.1, "velocity_a": [(V(0), 1.0)],
            "velocity_b": [(V(1), 1.0)]} | kwargs  # fmt: skip
    with pytest.raises(RecordError, match=match):
        fdoa_factor(X(0), X(1), L(0), **args)


def test_the_velocity_prior_is_the_odometry_velocity():
    f = velocity_prior_factor(V(0), (1.0, 2.0, 3.0), (0.05, 0.05, 0.1))
    values = gtsam.Values()
    values.insert(V(0), np.array([1.05, 2.0, 3.1]))
    np.testing.assert_allclose(f.whitenedError(values), [1.0, 0.0, 1.0], atol=1e-12)
    with pytest.raises(RecordError, match="sigma must be positive"):
        velocity_prior_factor(V(0), (1.0, 2.0, 3.0), (0.05, 0.0, 0.1))
