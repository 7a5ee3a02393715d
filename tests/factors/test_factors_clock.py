"""Receiver-clock factors (log format v1.1): Jacobians, exactness of the linear ones, edges."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from factor_checks import CONFIGS, LEVER_ARM, emitter_at, random_pose
from gtsam.symbol_shorthand import C, L, X

from rfgraph.errors import RecordError
from rfgraph.factors import (
    clock_offset_factor,
    clock_prior_factor,
    clock_reading_prior_factor,
    clock_transition_factor,
    clock_wander_start_factor,
    tdoa_clock_factor,
    tdoa_clock_residual_and_jacobians,
    tdoa_factor,
)
from rfgraph.factors.clock import (
    KNOWN_SIGMA_M,
    STATE_UNIT_M,
    clock_densities_m,
    clock_state_prior_m,
    process_noise_m2,
    state_m,
    state_of_m,
    transition_matrix,
    transition_whitener,
)
from rfgraph.model import SPEED_OF_LIGHT_M_S, Clock

C_M_S = SPEED_OF_LIGHT_M_S
TCXO_M = (C_M_S * 6e-10, C_M_S * 1.2e-9)  # the densities, in metres of light travel


def _dims(values: gtsam.Values) -> dict[int, int]:
    zero = values.zeroVectors()
    return {k: zero.at(k).size for k in values.keys()}


def _delta(dims: dict[int, int], key: int, step: np.ndarray) -> gtsam.VectorValues:
    delta = gtsam.VectorValues()
    for k, n in dims.items():
        delta.insert(k, step if k == key else np.zeros(n))
    return delta


def numerical_jacobians(factor, values: gtsam.Values, h: float = 1e-4) -> list[np.ndarray]:
    """d whitenedError / d tangent of each key, central differences along ``retract``."""
    dims = _dims(values)
    blocks = []
    for key in factor.keys():
        cols = []
        for i in range(dims[key]):
            step = np.zeros(dims[key])
            step[i] = h
            plus = factor.whitenedError(values.retract(_delta(dims, key, step)))
            minus = factor.whitenedError(values.retract(_delta(dims, key, -step)))
            cols.append((plus - minus) / (2 * h))
        blocks.append(np.stack(cols, axis=1))
    return blocks


def analytic_jacobians(factor, values: gtsam.Values) -> list[np.ndarray]:
    a, _ = factor.linearize(values).jacobian()
    dims = _dims(values)
    return np.split(a, np.cumsum([dims[k] for k in factor.keys()])[:-1], axis=1)


def assert_jacobians_match(factor, values: gtsam.Values, rtol: float = 1e-6) -> None:
    for key, ana, num in zip(
        factor.keys(),
        analytic_jacobians(factor, values),
        numerical_jacobians(factor, values),
        strict=True,
    ):
        scale = max(1.0, float(np.abs(num).max()))
        np.testing.assert_allclose(
            ana, num, atol=rtol * scale, err_msg=gtsam.DefaultKeyFormatter(key)
        )


def scene(rng: np.random.Generator, config: str) -> gtsam.Values:
    spread, (lo, hi) = CONFIGS[config]
    centre = rng.uniform(-100, 100, size=3)
    values = gtsam.Values()
    a, b = random_pose(rng, centre, spread), random_pose(rng, centre, spread)
    values.insert(X(0), a)
    values.insert(X(1), b)
    values.insert(L(0), emitter_at(rng, a.translation(), lo, hi))
    for k in range(4):  # clock states: km-scale offsets and m/s-scale rates, as a TCXO drifts
        values.insert(C(k), state_of_m([rng.uniform(-3000, 3000), rng.uniform(-15, 15)]))
    return values


CLOCKS = {
    # name: (reads of a, reads of b)
    "both": ([(C(0), 0.37)], [(C(1), 0.05)]),
    "a only (b on the base clock)": ([(C(0), 0.37)], []),
    "b only (a on the base clock)": ([], [(C(1), 0.9)]),
    "at the keyframe (dt = 0)": ([(C(0), 0.0)], [(C(1), 0.0)]),
    "long dt (600 s)": ([(C(0), 600.0)], [(C(1), 587.5)]),
    "anchored (x0 + w_k) on both": ([(C(0), 61.2), (C(2), 0.2)], [(C(1), 61.2), (C(3), 0.7)]),
}


@pytest.mark.parametrize("clocks", sorted(CLOCKS))
@pytest.mark.parametrize("config", sorted(CONFIGS))
@pytest.mark.parametrize("arm", [None, LEVER_ARM], ids=["no arm", "lever arm"])
def test_tdoa_clock_jacobians_match_numerical(clocks, config, arm):
    rng = np.random.default_rng([7, len(clocks), len(config)])
    reads_a, reads_b = CLOCKS[clocks]
    for _ in range(3):
        values = scene(rng, config)
        factor = tdoa_clock_factor(
            X(0), X(1), L(0), 12.5, 0.9, clock_a=reads_a, clock_b=reads_b, body_t_antenna=arm
        )
        assert_jacobians_match(factor, values)


def test_tdoa_clock_is_the_shared_clock_residual_plus_the_clock_difference():
    rng = np.random.default_rng(3)
    values = scene(rng, "random")
    shared = tdoa_factor(X(0), X(1), L(0), 12.5, 1.0).unwhitenedError(values)[0]
    reads_a, reads_b = [(C(0), 0.4)], [(C(1), 0.1)]
    clocked = tdoa_clock_factor(X(0), X(1), L(0), 12.5, 1.0, clock_a=reads_a, clock_b=reads_b)
    xa, xb = state_m(values.atVector(C(0))), state_m(values.atVector(C(1)))
    bias = (xa[0] + 0.4 * xa[1]) - (xb[0] + 0.1 * xb[1])
    assert clocked.unwhitenedError(values)[0] == pytest.approx(shared + bias, abs=1e-9)
    base_clock = tdoa_clock_factor(X(0), X(1), L(0), 12.5, 1.0)
    assert base_clock.unwhitenedError(values)[0] == pytest.approx(shared, abs=1e-12)


def test_the_numpy_model_is_the_factors():
    rng = np.random.default_rng(4)
    values = scene(rng, "random")
    a, b = values.atPose3(X(0)).matrix(), values.atPose3(X(1)).matrix()
    e = values.atPoint3(L(0))
    xa, xb = values.atVector(C(0)), values.atVector(C(1))
    r, j_a, j_b, j_e, j_ca, j_cb = tdoa_clock_residual_and_jacobians(
        a, b, e, 12.5, [(xa, 0.4)], [(xb, 0.1)], body_t_antenna=LEVER_ARM
    )
    factor = tdoa_clock_factor(
        X(0), X(1), L(0), 12.5, 1.0, clock_a=[(C(0), 0.4)], clock_b=[(C(1), 0.1)],
        body_t_antenna=LEVER_ARM,
    )  # fmt: skip
    assert r == pytest.approx(factor.unwhitenedError(values)[0], abs=1e-9)
    blocks = analytic_jacobians(factor, values)
    for mine, theirs in zip([j_a, j_b, j_e, *j_ca, *j_cb], blocks, strict=True):
        np.testing.assert_allclose(mine, theirs[0], atol=1e-12)


def test_tdoa_clock_refuses_a_clock_key_used_twice():
    with pytest.raises(RecordError, match="appears twice"):
        tdoa_clock_factor(X(0), X(1), L(0), 1.0, 1.0, clock_a=[(C(0), 0.0)], clock_b=[(C(0), 0)])


# -- the transition ----------------------------------------------------------------------


@pytest.mark.parametrize("dt_s", [1e-3, 0.1, 10.0, 600.0])
def test_the_transition_whitener_whitens_the_exact_process_noise(dt_s):
    w = transition_whitener(dt_s, *TCXO_M)
    q = process_noise_m2(dt_s, *TCXO_M)
    np.testing.assert_allclose(w @ q @ w.T, np.eye(2), atol=1e-9)


def test_the_process_noise_is_what_a_simulated_random_walk_accumulates():
    # integrate the continuous model finely; compare the sample covariance with Q(dt)
    rng = np.random.default_rng(0)
    dt_s, n_steps, n_runs = 2.0, 200, 20000
    h = dt_s / n_steps
    s1, s2 = 0.5, 0.3
    x = np.zeros((n_runs, 2))
    for _ in range(n_steps):
        x[:, 0] += x[:, 1] * h + rng.normal(0, s1 * math.sqrt(h), n_runs)
        x[:, 1] += rng.normal(0, s2 * math.sqrt(h), n_runs)
    np.testing.assert_allclose(np.cov(x.T), process_noise_m2(dt_s, s1, s2), rtol=0.05)


@pytest.mark.parametrize("dt_s", [0.1, 600.0])
def test_the_transition_factor_is_exactly_the_linear_model(dt_s):
    rng = np.random.default_rng(1)
    factor = clock_transition_factor(C(0), C(1), dt_s, *TCXO_M)
    q = process_noise_m2(dt_s, *TCXO_M)
    for _ in range(5):
        values = gtsam.Values()
        x0 = np.array([rng.uniform(-3e3, 3e3), rng.uniform(-15, 15)])
        x1 = transition_matrix(dt_s) @ x0 + rng.normal(0, 1, 2) * np.sqrt(np.diag(q))
        values.insert(C(0), state_of_m(x0))
        values.insert(C(1), state_of_m(x1))
        r = x1 - transition_matrix(dt_s) @ x0
        assert factor.error(values) == pytest.approx(0.5 * r @ np.linalg.solve(q, r), rel=1e-9)
        a, b = factor.linearize(values).jacobian()
        w = transition_whitener(dt_s, *TCXO_M)
        expected = np.hstack([-w @ transition_matrix(dt_s), w]) * STATE_UNIT_M
        np.testing.assert_allclose(a, expected, rtol=1e-12)
        np.testing.assert_allclose(-b, w @ r, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    ("dt_s", "densities", "reason"),
    [
        (0.0, TCXO_M, "dt_s must be positive"),
        (-1.0, TCXO_M, "dt_s must be positive"),
        (1.0, (TCXO_M[0], 0.0), "both densities must be positive"),
        (1.0, (0.0, TCXO_M[1]), "both densities must be positive"),
        (math.nan, TCXO_M, "dt_s is nan"),
    ],
)
def test_a_singular_transition_is_refused_with_the_reason(dt_s, densities, reason):
    with pytest.raises(RecordError, match=reason):
        clock_transition_factor(C(0), C(1), dt_s, *densities)


def test_a_stiff_chain_still_whitens():
    # drift density 1e-11 /sqrt(s) (an OCXO in a thermostat) over 0.1 s: 3e-3 m/s/sqrt(s)
    w = transition_whitener(0.1, C_M_S * 1e-11, C_M_S * 1e-11)
    q = process_noise_m2(0.1, C_M_S * 1e-11, C_M_S * 1e-11)
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(w @ q @ w.T, np.eye(2), atol=1e-6)


# -- the prior and the offset ------------------------------------------------------------


def clock_record(**changes) -> Clock:
    kwargs: dict = dict(
        stamp=0.0,
        drone="d1",
        offset_sigma_s=20e-9,
        drift_sigma=50e-9,
        offset_density_s_per_sqrt_s=6e-10,
        drift_density_per_sqrt_s=1.2e-9,
        offset_s=1e-7,
        drift=-2e-8,
    )
    kwargs.update(changes)
    return Clock(**kwargs)


def test_a_clock_record_in_the_states_units():
    mean, sigma = clock_state_prior_m(clock_record())
    np.testing.assert_allclose(mean, [C_M_S * 1e-7, C_M_S * -2e-8])
    assert sigma == pytest.approx([C_M_S * 20e-9, C_M_S * 50e-9])
    assert clock_densities_m(clock_record()) == pytest.approx(TCXO_M)
    assert clock_state_prior_m(clock_record(offset_sigma_s=None))[1][0] is None


def test_the_prior_is_exact_and_a_null_sigma_leaves_its_component_free():
    values = gtsam.Values()
    values.insert(C(0), state_of_m(np.array([40.0, 3.0])))
    full = clock_prior_factor(C(0), [30.0, 1.0], [6.0, 15.0])
    assert full.error(values) == pytest.approx(0.5 * ((10 / 6) ** 2 + (2 / 15) ** 2))
    rate_only = clock_prior_factor(C(0), [30.0, 1.0], [None, 15.0])
    assert rate_only.error(values) == pytest.approx(0.5 * (2 / 15) ** 2)
    a, _ = rate_only.linearize(values).jacobian()
    np.testing.assert_array_equal(a[0], [0.0, 0.0])  # no information on the offset at all
    assert clock_prior_factor(C(0), [0.0, 0.0], [None, None]) is None


def test_a_prior_known_exactly_gets_a_tiny_finite_sigma():
    values = gtsam.Values()
    values.insert(C(0), state_of_m(np.array([KNOWN_SIGMA_M, 0.0])))
    exact = clock_prior_factor(C(0), [0.0, 0.0], [0.0, 1.0])
    assert exact.error(values) == pytest.approx(0.5)
    with pytest.raises(RecordError, match="must not be negative"):
        clock_prior_factor(C(0), [0.0, 0.0], [-1.0, 1.0])


def test_the_offset_factor_between_two_drones_and_against_the_base():
    values = gtsam.Values()
    values.insert(C(0), state_of_m(np.array([100.0, 2.0])))
    values.insert(C(1), state_of_m(np.array([-50.0, -1.0])))
    between = clock_offset_factor([(C(0), 0.5)], [(C(1), 0.25)], 150.0, 0.6)
    r = (100.0 + 2.0 * 0.5) - (-50.0 - 0.25) - 150.0
    assert between.error(values) == pytest.approx(0.5 * (r / 0.6) ** 2)
    a, _ = between.linearize(values).jacobian()
    expected = np.array([[1 / 0.6, 0.5 / 0.6, -1 / 0.6, -0.25 / 0.6]]) * STATE_UNIT_M
    np.testing.assert_allclose(a, expected)
    sync = clock_offset_factor([(C(0), 0.0)], [], 100.0, 0.6)
    assert sync.error(values) == pytest.approx(0.0)
    with pytest.raises(RecordError, match="nothing is measured"):
        clock_offset_factor([], [], 0.0, 1.0)


def test_the_offset_factor_between_two_anchored_clocks_has_four_keys():
    values = gtsam.Values()
    for k, x in enumerate([[100.0, 2.0], [1.0, 0.1], [-50.0, -1.0], [-2.0, 0.3]]):
        values.insert(C(k), state_of_m(np.array(x)))
    factor = clock_offset_factor(
        [(C(0), 30.0), (C(1), 0.5)], [(C(2), 30.0), (C(3), 0.25)], 9.0, 2.0
    )
    r = (100 + 60 + 1 + 0.05) - (-50 - 30 - 2 + 0.075) - 9.0
    assert factor.error(values) == pytest.approx(0.5 * (r / 2.0) ** 2)
    assert_jacobians_match(factor, values)


def test_a_clock_chain_with_priors_and_syncs_solves_in_gtsams_optimisers():
    # a two-drone chain: priors at take-off, one sync against the base and one between the
    # drones, the exact transition between 10 states each; LM and iSAM2 both accept it
    graph = gtsam.NonlinearFactorGraph()
    initial = gtsam.Values()
    n, dt = 10, 1.0
    for d in range(2):
        key = lambda k, d=d: C(10 * d + k)  # noqa: E731
        graph.add(clock_prior_factor(key(0), [0.0, 0.0], [6.0, 15.0]))
        for k in range(n):
            initial.insert(key(k), np.zeros(2))
            if k:
                graph.add(clock_transition_factor(key(k - 1), key(k), dt, *TCXO_M))
    graph.add(clock_offset_factor([(C(5), 0.0)], [], 30.0, 0.3))
    graph.add(clock_offset_factor([(C(5), 0.5)], [(C(15), 0.5)], 12.0, 0.3))
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
    assert clock_offset_factor([(C(5), 0.0)], [], 30.0, 0.3).error(result) < 1e-3
    isam = gtsam.ISAM2()
    isam.update(graph, initial)
    est = isam.calculateEstimate()
    for k in range(n):
        np.testing.assert_allclose(est.atVector(C(k)), result.atVector(C(k)), atol=1e-6)


# -- the anchored form: the wander's start and a prior read through the states -------------


@pytest.mark.parametrize("dt_s", [0.05, 1.0, 60.0])
def test_the_wander_starts_as_the_process_noise_from_zero(dt_s):
    factor = clock_wander_start_factor(C(1), dt_s, *TCXO_M)
    q = process_noise_m2(dt_s, *TCXO_M)
    values = gtsam.Values()
    w = np.array([0.3, -0.02])
    values.insert(C(1), state_of_m(w))
    assert factor.error(values) == pytest.approx(0.5 * w @ np.linalg.solve(q, w), rel=1e-9)
    with pytest.raises(RecordError, match="dt_s must be positive"):
        clock_wander_start_factor(C(1), 0.0, *TCXO_M)


def test_a_prior_read_through_anchor_and_wander_is_exact():
    values = gtsam.Values()
    values.insert(C(0), state_of_m(np.array([100.0, 2.0])))  # take-off state
    values.insert(C(1), state_of_m(np.array([1.0, 0.1])))  # wander at a keyframe
    reads = [(C(0), 30.0), (C(1), 0.5)]
    factor = clock_reading_prior_factor(reads, [150.0, 2.5], [3.0, 0.2])
    offset = 100.0 + 2.0 * 30.0 + 1.0 + 0.1 * 0.5
    rate = 2.0 + 0.1
    expected = 0.5 * (((offset - 150.0) / 3.0) ** 2 + ((rate - 2.5) / 0.2) ** 2)
    assert factor.error(values) == pytest.approx(expected)
    a, _ = factor.linearize(values).jacobian()  # linear: the Jacobian is the model's rows
    expected = np.array([[1 / 3, 30 / 3, 1 / 3, 0.5 / 3], [0, 1 / 0.2, 0, 1 / 0.2]])
    np.testing.assert_allclose(a, expected * STATE_UNIT_M)
    rate_only = clock_reading_prior_factor(reads, [0.0, 2.5], [None, 0.2])
    assert rate_only.error(values) == pytest.approx(0.5 * ((rate - 2.5) / 0.2) ** 2)
    assert clock_reading_prior_factor(reads, [0.0, 0.0], [None, None]) is None
    with pytest.raises(RecordError, match="no clock state"):
        clock_reading_prior_factor([], [0.0, 0.0], [1.0, 1.0])
    with pytest.raises(RecordError, match="must not be negative"):
        clock_reading_prior_factor(reads, [0.0, 0.0], [-1.0, 1.0])
