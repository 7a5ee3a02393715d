"""Residual signs and units, pure-NumPy models vs factors, C++ vs Python, degenerate cases."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from factor_checks import LEVER_ARM, analytic_jacobians, emitter_at, random_pose
from gtsam.symbol_shorthand import L, X

from rfgraph.errors import ConfigError, RecordError
from rfgraph.factors import (
    MIN_DISTANCE_M,
    altitude_factor,
    altitude_residual_and_jacobian,
    peer_range_factor,
    peer_range_residual_and_jacobians,
    range_factor,
    range_residual_and_jacobians,
    tdoa_emission_residuals_and_jacobians,
    tdoa_factor,
    tdoa_pairs_factor,
    tdoa_residual_and_jacobians,
)


def _values(poses, emitter=None):
    v = gtsam.Values()
    for i, p in enumerate(poses):
        v.insert(X(i), p)
    if emitter is not None:
        v.insert(L(0), np.asarray(emitter, float))
    return v


def _at(t, rot=None):
    return gtsam.Pose3(rot or gtsam.Rot3(), np.asarray(t, float))


# --- signs and units -------------------------------------------------------------------------


def test_tdoa_residual_is_negative_when_the_emitter_is_closer_to_a():
    v = _values([_at([0, 0, 0]), _at([10, 0, 0])], emitter=[2.0, 0.0, 0.0])
    r = tdoa_factor(X(0), X(1), L(0), 0.0, 1.0).unwhitenedError(v)
    assert r[0] == pytest.approx(2.0 - 8.0)


def test_tdoa_residual_subtracts_the_measured_range_difference_in_metres():
    v = _values([_at([0, 0, 0]), _at([0, 0, 4])], emitter=[3.0, 0.0, 0.0])  # 3 m and 5 m
    r = tdoa_factor(X(0), X(1), L(0), -1.5, 0.25).unwhitenedError(v)
    assert r[0] == pytest.approx((3.0 - 5.0) - (-1.5))


def test_range_residual_is_distance_minus_measurement():
    v = _values([_at([1, 1, 1])], emitter=[4.0, 5.0, 1.0])
    for native in (True, False):
        assert range_factor(X(0), L(0), 4.5, 1.0, native=native).unwhitenedError(v)[0] == (
            pytest.approx(5.0 - 4.5)
        )


def test_peer_range_and_altitude_residuals():
    v = _values([_at([0, 0, 2]), _at([6, 8, 2])])
    for native in (True, False):
        peer = peer_range_factor(X(0), X(1), 11.0, 1.0, native=native)
        assert peer.unwhitenedError(v)[0] == pytest.approx(10.0 - 11.0)
        alt = altitude_factor(X(0), 2.5, 0.3, native=native)
        assert alt.whitenedError(v)[-1] == pytest.approx((2.0 - 2.5) / 0.3)


def test_lever_arm_is_rotated_into_the_base_frame():
    yaw90 = gtsam.Rot3.Yaw(np.pi / 2)
    v = _values([_at([0, 0, 0], yaw90)], emitter=[0.0, 5.0, 0.0])
    # body x (1 m) points along base y after a 90 degree yaw: the antenna is 1 m closer.
    for native in (True, False):
        f = range_factor(X(0), L(0), 0.0, 1.0, body_t_antenna=[1.0, 0, 0], native=native)
        assert f.unwhitenedError(v)[0] == pytest.approx(4.0)
    pitch = gtsam.Rot3.Pitch(np.pi / 2)  # body x points along base -z
    v = _values([_at([0, 0, 10], pitch)])
    for native in (True, False):
        f = altitude_factor(X(0), 0.0, 1.0, body_t_antenna=[2.0, 0, 0], native=native)
        assert f.whitenedError(v)[-1] == pytest.approx(8.0)


# --- the pure NumPy models are the factors' models -------------------------------------------


@pytest.mark.parametrize("arm", [None, LEVER_ARM], ids=["no-arm", "arm"])
def test_numpy_models_match_the_factors(arm):
    rng = np.random.default_rng(7)
    poses = [random_pose(rng, np.zeros(3), 30.0) for _ in range(3)]
    e = emitter_at(rng, poses[0].translation(), 10.0, 100.0)
    v = _values(poses, e)
    mats = [p.matrix() for p in poses]

    r, ja, jb, je = tdoa_residual_and_jacobians(mats[0], mats[1], e, 0.4, arm)
    f = tdoa_factor(X(0), X(1), L(0), 0.4, 1.0, body_t_antenna=arm)
    assert f.unwhitenedError(v)[0] == pytest.approx(r)
    for got, want in zip(analytic_jacobians(f, v), (ja, jb, je), strict=True):
        np.testing.assert_allclose(got[0], want, atol=1e-12)

    r, j_ref, j_other, j_e = tdoa_emission_residuals_and_jacobians(
        mats[0], mats[1:], e, [0.4, -0.2], arm
    )
    f = tdoa_pairs_factor(
        [(X(0), X(1)), (X(0), X(2))], L(0), [0.4, -0.2], 1.0, body_t_antenna=[arm, arm]
    )
    np.testing.assert_allclose(f.unwhitenedError(v), r, atol=1e-12)
    blocks = analytic_jacobians(f, v)
    np.testing.assert_allclose(blocks[0], j_ref, atol=1e-12)
    np.testing.assert_allclose(blocks[1], [j_other[0], np.zeros(6)], atol=1e-12)
    np.testing.assert_allclose(blocks[2], [np.zeros(6), j_other[1]], atol=1e-12)
    np.testing.assert_allclose(blocks[3], j_e, atol=1e-12)

    r, jp, je = range_residual_and_jacobians(mats[0], e, 9.0, arm)
    f = range_factor(X(0), L(0), 9.0, 1.0, body_t_antenna=arm)
    assert f.unwhitenedError(v)[0] == pytest.approx(r)
    for got, want in zip(analytic_jacobians(f, v), (jp, je), strict=True):
        np.testing.assert_allclose(got[0], want, atol=1e-9)

    r, ja, jb = peer_range_residual_and_jacobians(mats[0], mats[1], 9.0, arm)
    f = peer_range_factor(X(0), X(1), 9.0, 1.0, body_t_antenna=arm)
    assert f.unwhitenedError(v)[0] == pytest.approx(r)
    for got, want in zip(analytic_jacobians(f, v), (ja, jb), strict=True):
        np.testing.assert_allclose(got[0], want, atol=1e-9)

    r, jp = altitude_residual_and_jacobian(mats[0], 3.0, arm)
    f = altitude_factor(X(0), 3.0, 1.0, body_t_antenna=arm)
    assert f.whitenedError(v)[-1] == pytest.approx(r)
    np.testing.assert_allclose(analytic_jacobians(f, v)[0][-1], jp, atol=1e-12)


@pytest.mark.parametrize("robust", [None, "huber"])
def test_pairs_factor_linearises_as_its_pair_factors_stacked(robust):
    rng = np.random.default_rng(5)
    poses = [random_pose(rng, np.zeros(3), 30.0) for _ in range(4)]
    v = _values(poses, emitter_at(rng, np.zeros(3), 50.0, 300.0))
    pairs = [(X(0), X(1)), (X(0), X(2)), (X(2), X(1)), (X(3), X(0))]
    arm = np.array([0.1, -0.2, 0.05])
    arms = [[arm, None], None, [arm, 2 * arm], [None, arm]]
    singles = [
        tdoa_factor(a, b, L(0), 0.0, 1.0, body_t_antenna=w)
        for (a, b), w in zip(pairs, arms, strict=True)
    ]
    # measured so that the second pair is an outlier for the kernel, the others are not
    offsets = [0.3, 40.0, -0.5, 1.0]
    tdoa = [f.unwhitenedError(v)[0] + d for f, d in zip(singles, offsets, strict=True)]
    sigma = [1.0, 1.0, 0.5, 2.0]
    group = tdoa_pairs_factor(pairs, L(0), tdoa, sigma, robust=robust, body_t_antenna=arms)
    singles = [
        tdoa_factor(a, b, L(0), m, s, robust=robust, body_t_antenna=w)
        for (a, b), m, s, w in zip(pairs, tdoa, sigma, arms, strict=True)
    ]
    order = [X(0), X(1), X(2), X(3), L(0)]
    want = sum(_information(f, v, order) for f in singles)
    np.testing.assert_allclose(_information(group, v, order), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        group.whitenedError(v), [f.whitenedError(v)[0] for f in singles], rtol=1e-12
    )
    if robust is None:  # under a kernel GTSAM's scalar error() acts on the norm
        assert group.error(v) == pytest.approx(sum(f.error(v) for f in singles))
    assert list(group.keys()) == [X(0), X(1), X(2), X(3), L(0)]


def _information(factor, values, order):
    """Dense A^T A of the linearised factor, columns laid out in ``order``."""
    dims = {k: (3 if k == L(0) else 6) for k in order}
    offsets = dict(zip(order, np.cumsum([0] + [dims[k] for k in order]), strict=False))
    blocks = analytic_jacobians(factor, values)
    a = np.zeros((blocks[0].shape[0], sum(dims.values())))
    for key, block in zip(factor.keys(), blocks, strict=True):
        a[:, offsets[key] : offsets[key] + dims[key]] = block
    return a.T @ a


# --- C++ and Python agree --------------------------------------------------------------------


@pytest.mark.parametrize("arm", [None, LEVER_ARM, [LEVER_ARM, None], [None, LEVER_ARM]])
def test_cpp_and_python_factors_agree(arm):
    rng = np.random.default_rng(11)
    single = None if arm is None else LEVER_ARM
    for _ in range(5):
        poses = [random_pose(rng, np.zeros(3), 50.0) for _ in range(2)]
        v = _values(poses, emitter_at(rng, np.zeros(3), 1.0, 2000.0))
        pairs = [
            [
                range_factor(X(0), L(0), 42.0, 0.7, body_t_antenna=single, native=n)
                for n in (True, False)
            ],
            [
                peer_range_factor(X(0), X(1), 42.0, 0.7, body_t_antenna=arm, native=n)
                for n in (True, False)
            ],
            [
                altitude_factor(X(1), 4.0, 0.7, body_t_antenna=single, native=n)
                for n in (True, False)
            ],
        ]
        for cpp, py in pairs:
            assert cpp.error(v) == pytest.approx(py.error(v), rel=1e-12)
            order = [X(0), X(1), L(0)]
            np.testing.assert_allclose(
                _information(cpp, v, order), _information(py, v, order), atol=1e-9
            )
    # The native factors really are GTSAM's C++ classes where the brief asks for them.
    assert isinstance(range_factor(X(0), L(0), 1.0, 1.0), gtsam.RangeFactor3D)
    assert isinstance(peer_range_factor(X(0), X(1), 1.0, 1.0), gtsam.RangeFactorPose3)
    assert isinstance(altitude_factor(X(0), 1.0, 1.0), gtsam.PoseTranslationPrior3D)
    lever = altitude_factor(X(0), 1.0, 1.0, body_t_antenna=[0.5, -1.0, 2.0])
    assert isinstance(lever, gtsam.GPSFactorArm)


def test_native_altitude_gives_no_information_on_x_and_y():
    v = _values([_at([1e4, -3e4, 7.0], gtsam.Rot3.RzRyRx(0.3, -0.2, 1.0))])
    f = altitude_factor(X(0), 5.0, 0.1)
    a, b = f.linearize(v).jacobian()
    assert np.all(a[:2] == 0.0) and np.all(b[:2] == 0.0)
    assert f.error(v) == pytest.approx(0.5 * (2.0 / 0.1) ** 2)
    # with a lever arm (GPSFactorArm) too; its z row is the Python model's
    arm = [3.0, -2.0, 1.5]
    f = altitude_factor(X(0), 5.0, 0.1, body_t_antenna=arm)
    a, b = f.linearize(v).jacobian()
    assert np.all(a[:2] == 0.0) and np.all(b[:2] == 0.0)
    py = altitude_factor(X(0), 5.0, 0.1, body_t_antenna=arm, native=False)
    np.testing.assert_allclose(a[2], py.linearize(v).jacobian()[0][0], rtol=1e-12)
    assert f.error(v) == pytest.approx(py.error(v), rel=1e-12)


# --- degenerate geometry ---------------------------------------------------------------------


def test_emitter_at_an_antenna_gives_finite_values():
    rot = gtsam.Rot3.RzRyRx(0.1, 0.2, 0.3)
    pose = _at([1.0, 2.0, 3.0], rot)
    arm = np.array([0.0, 0.5, 0.0])
    antenna = pose.transformFrom(arm)
    v = _values([pose, _at([5.0, 2.0, 3.0])], emitter=antenna)
    factors = [
        tdoa_factor(X(0), X(1), L(0), 0.0, 1.0, body_t_antenna=arm),
        tdoa_pairs_factor([(X(0), X(1))], L(0), [0.0], 1.0, body_t_antenna=[[arm, None]]),
        range_factor(X(0), L(0), 1.0, 1.0, body_t_antenna=arm, native=False),
        range_factor(X(0), L(0), 1.0, 1.0, body_t_antenna=arm),
    ]
    for f in factors:
        a, b = f.linearize(v).jacobian()
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    # The Python model takes the unit vector to a coincident emitter as zero.
    r, j_pose, j_e = range_residual_and_jacobians(pose.matrix(), antenna, 1.0, arm)
    assert r == pytest.approx(-1.0) and not np.any(j_pose) and not np.any(j_e)
    b_matrix = v.atPose3(X(1)).matrix()
    _, ja, jb, je = tdoa_residual_and_jacobians(pose.matrix(), b_matrix, antenna, 0.0, [arm, None])
    u_b = (antenna - b_matrix[:3, 3]) / np.linalg.norm(antenna - b_matrix[:3, 3])
    np.testing.assert_allclose(je, -u_b, atol=1e-12)  # only b's term is left
    assert not np.any(ja) and np.any(jb)


def test_coincident_peers_and_tiny_distances_are_finite():
    pose = _at([1.0, 2.0, 3.0])
    v = _values([pose, pose])
    f = peer_range_factor(X(0), X(1), 2.0, 1.0, body_t_antenna=[LEVER_ARM, LEVER_ARM])
    a, b = f.linearize(v).jacobian()
    assert np.all(np.isfinite(a)) and b[0] == pytest.approx(2.0)
    tiny = pose.translation() + np.array([1e-200, 0.0, 0.0])  # squares underflow to zero
    r, jp, je = range_residual_and_jacobians(pose.matrix(), tiny, 0.0)
    assert np.isfinite(r) and np.all(np.isfinite(jp)) and np.all(np.isfinite(je))
    assert MIN_DISTANCE_M > 0


# --- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "build, error",
    [
        (lambda: tdoa_factor(X(0), X(0), L(0), 1.0, 1.0), RecordError),
        (lambda: tdoa_factor(X(0), X(1), L(0), float("nan"), 1.0), RecordError),
        (lambda: tdoa_factor(X(0), X(1), L(0), 1.0, 0.0), RecordError),
        (lambda: tdoa_factor(X(0), X(1), L(0), 1.0, 1.0, robust="l1"), ConfigError),
        (lambda: tdoa_factor(X(0), X(1), L(0), 1.0, 1.0, body_t_antenna=[1, 2]), ConfigError),
        (lambda: tdoa_pairs_factor([], L(0), [], 1.0), RecordError),
        (lambda: tdoa_pairs_factor([(X(0), X(1))], L(0), [1.0, 2.0], 1.0), RecordError),
        (lambda: tdoa_pairs_factor([(X(0), X(0))], L(0), [1.0], 1.0), RecordError),
        (lambda: tdoa_pairs_factor([(X(0), X(1))], L(0), [float("nan")], 1.0), RecordError),
        (lambda: tdoa_pairs_factor([(X(0), X(1))], L(0), [1.0], [1.0, 2.0]), RecordError),
        (lambda: tdoa_pairs_factor([(X(0), X(1))], L(0), [1.0], -1.0), RecordError),
        (
            lambda: tdoa_pairs_factor([(X(0), X(1))], L(0), [1.0], 1.0, body_t_antenna=[]),
            ConfigError,
        ),
        (lambda: tdoa_pairs_factor([(X(0), X(1))] * 2, L(0), [1, 2], [1, 2, 3]), RecordError),
        (lambda: tdoa_pairs_factor([(X(0), L(0))], L(0), [1.0], 1.0), RecordError),
        (lambda: range_factor(X(0), L(0), float("inf"), 1.0), RecordError),
        (lambda: range_factor(X(0), L(0), 1.0, -1.0), RecordError),
        (
            lambda: range_factor(X(0), L(0), 1.0, 1.0, body_t_antenna=[0, float("nan"), 0]),
            ConfigError,
        ),
        (lambda: peer_range_factor(X(1), X(1), 1.0, 1.0), RecordError),
        (lambda: altitude_factor(X(0), "high", 1.0), RecordError),
        (lambda: altitude_factor(X(0), 1.0, 1.0, robust="huber", robust_k=-2.0), ConfigError),
    ],
)
def test_bad_input_raises_a_project_error(build, error):
    with pytest.raises(error):
        build()


@pytest.mark.parametrize("kind", ["tdoa-pairs", "peer-two-arms"])
def test_a_factor_called_again_at_the_same_point_linearises_the_same(kind):
    """The Python factors keep their last linearisation (factors.LINEARISATION_MEMO): a call
    at the same point returns it, a call anywhere else recomputes."""
    rng = np.random.default_rng(8)
    poses = [random_pose(rng, np.zeros(3), 30.0) for _ in range(3)]
    v1 = _values(poses, emitter_at(rng, np.zeros(3), 50.0, 300.0))
    arm = np.array([0.1, -0.2, 0.05])
    if kind == "tdoa-pairs":
        make = lambda: tdoa_pairs_factor(  # noqa: E731
            [(X(0), X(1)), (X(0), X(2))], L(0), [1.0, -2.0], 1.0, body_t_antenna=[arm, arm]
        )
    else:
        make = lambda: peer_range_factor(X(0), X(1), 9.0, 0.5, body_t_antenna=[arm, -arm])  # noqa: E731
    v2 = gtsam.Values(v1)
    v2.update(X(1), poses[1].compose(gtsam.Pose3(gtsam.Rot3.Rz(0.1), np.array([0.5, 0.0, 0.0]))))
    memo = make()
    for v in (v1, v1, v2, v2, v1):
        got, want = memo.linearize(v).jacobian(), make().linearize(v).jacobian()
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
