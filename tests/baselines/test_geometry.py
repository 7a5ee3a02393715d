"""Tests of rfgraph.baselines.geometry: the paper's worked examples (corrected), TDOA vs its CRLB,
random well-conditioned geometries, and degenerate input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares

from rfgraph.baselines.geometry import (
    Fix,
    TdoaNoise,
    locate_tdoa,
    mean_direction,
    tdoa_crlb,
    tdoa_fisher,
    trilaterate,
)
from rfgraph.errors import GeometryError


def _ranges(points: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x - points, axis=1)


def _tdoa(receivers: np.ndarray, e: np.ndarray) -> np.ndarray:
    r = _ranges(receivers, e)
    return r[1:] - r[0]


def _near(fixes: list[Fix], x: np.ndarray, tol: float) -> bool:
    return any(np.linalg.norm(f.position - x) < tol for f in fixes)


# --------------------------------------------------------------------------- paper examples


def test_paper_3d_trilateration_gives_both_mirror_roots() -> None:
    fixes = trilaterate([[0, 0, 0], [500, 0, 0], [0, 500, 0]], [300, 400, 500])
    assert len(fixes) == 2
    z = np.sqrt(300**2 - 180**2 - 90**2)
    np.testing.assert_allclose(z, 222.486, atol=1e-3)
    np.testing.assert_allclose(fixes[0].position, [180, 90, z], atol=1e-9)
    np.testing.assert_allclose(fixes[1].position, [180, 90, -z], atol=1e-9)
    assert all(f.residual_m < 1e-9 for f in fixes)


def test_paper_2d_trilateration_consistent_distances() -> None:
    fixes = trilaterate([[0, 0], [10, 0], [5, 10]], [6.25, 6.25, 6.25])
    np.testing.assert_allclose(fixes[0].position, [5.0, 3.75], atol=1e-9)
    assert fixes[0].residual_m < 1e-9


def test_paper_2d_inconsistent_example_is_least_squares_not_5_5() -> None:
    anchors = np.array([[0, 0], [10, 0], [5, 10]], dtype=float)
    d = np.array([5.0, 5.0, 5.0])
    best = trilaterate(anchors, d)[0]
    np.testing.assert_allclose(best.position, [5.0, 3.622], atol=1e-3)
    assert best.residual_m == pytest.approx(1.25, abs=0.01)
    # The residual is the RMS at the returned point, and the point is the global minimum.
    rms = np.sqrt(np.mean((_ranges(anchors, best.position) - d) ** 2))
    assert best.residual_m == pytest.approx(rms, rel=1e-12)
    assert np.linalg.norm([5.0, 5.0] - anchors[0]) == pytest.approx(7.071, abs=1e-3)
    grid = np.stack(np.meshgrid(np.linspace(-5, 15, 201), np.linspace(-5, 15, 201)), -1)
    cost = np.sqrt(np.mean((np.linalg.norm(grid[..., None, :] - anchors, axis=-1) - d) ** 2, -1))
    assert best.residual_m <= cost.min() + 1e-9


def test_two_anchors_in_2d_give_both_circle_intersections() -> None:
    fixes = trilaterate([[0, 0], [10, 0]], [7.0, 7.0])
    assert len(fixes) == 2
    y = np.sqrt(49 - 25)
    np.testing.assert_allclose(fixes[0].position, [5, y], atol=1e-9)
    np.testing.assert_allclose(fixes[1].position, [5, -y], atol=1e-9)


@pytest.mark.parametrize(
    ("distances", "closest", "rms"),
    [([3.0, 3.0], [5.0, 0.0], 2.0), ([1.0, 20.0], [-5.5, 0.0], 4.5)],
)
def test_circles_that_do_not_meet_give_the_closest_point(
    distances: list[float], closest: list[float], rms: float
) -> None:
    fixes = trilaterate([[0, 0], [10, 0]], distances)
    assert len(fixes) == 1
    np.testing.assert_allclose(fixes[0].position, closest, atol=1e-6)
    assert fixes[0].residual_m == pytest.approx(rms, rel=1e-9)


def test_coplanar_anchors_in_3d_give_a_mirror_pair() -> None:
    anchors = np.array([[0, 0, 0], [400, 0, 0], [0, 400, 0], [350, 300, 0]], dtype=float)
    truth = np.array([120.0, 80.0, 60.0])
    fixes = trilaterate(anchors, _ranges(anchors, truth))
    assert len(fixes) == 2
    np.testing.assert_allclose(fixes[0].position, truth, atol=1e-7)
    np.testing.assert_allclose(fixes[1].position, truth * [1, 1, -1], atol=1e-7)


def test_overdetermined_trilateration_is_exact_and_inconsistency_shows() -> None:
    anchors = np.array([[0, 0, 0], [500, 0, 20], [0, 500, 40], [300, 300, 400], [-50, 200, 150]])
    truth = np.array([150.0, 210.0, 95.0])
    d = _ranges(anchors, truth)
    best = trilaterate(anchors, d)[0]
    np.testing.assert_allclose(best.position, truth, atol=1e-7)
    assert best.residual_m < 1e-8
    d_bad = d + np.array([0.0, 0.0, 0.0, 30.0, 0.0])
    bad = trilaterate(anchors, d_bad)[0]
    assert bad.residual_m > 1.0
    fit = least_squares(lambda x: _ranges(anchors, x) - d_bad, truth)
    assert bad.residual_m == pytest.approx(np.sqrt(2 * fit.cost / len(d)), rel=1e-6)


def _best_of_starts(residuals, rng: np.random.Generator, d: int, starts: int = 12) -> float:
    """The lowest cost 0.5 |r|^2 scipy finds from random starts within 10 km (a reference)."""
    fits = [least_squares(residuals, rng.uniform(-800, 800, d)) for _ in range(starts)]
    costs = [f.cost for f in fits if np.linalg.norm(f.x) < 1e4]
    assume(costs)
    return float(min(costs))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    d=st.sampled_from([2, 3]),
    extra=st.integers(0, 1),
    flat=st.booleans(),
)
def test_inconsistent_distances_give_the_least_squares_point(
    seed: int, d: int, extra: int, flat: bool
) -> None:
    rng = np.random.default_rng(seed)
    anchors = rng.uniform(-300, 300, (d + extra, d))
    if flat:
        anchors[:, -1] = 0.0  # on one line (2-D) or plane (3-D): mirror pairs
    dist = rng.uniform(10, 500, d + extra)
    fixes = trilaterate(anchors, dist)
    reference = _best_of_starts(lambda x: _ranges(anchors, x) - dist, rng, d)
    best = fixes[0].residual_m
    assert 0.5 * len(dist) * best**2 <= reference * (1 + 1e-6) + 1e-9
    for f in fixes:
        assert f.residual_m == pytest.approx(
            np.sqrt(np.mean((_ranges(anchors, f.position) - dist) ** 2)), abs=1e-9
        )


# --------------------------------------------------------------------------- TDOA


RX3 = np.array([[0, 0, 0], [300, 0, 0], [0, 300, 0], [0, 0, 300]], dtype=float)
E3 = np.array([100.0, 120.0, 80.0])
RX2 = np.array([[0, 0], [300, 0], [0, 300]], dtype=float)
E2 = np.array([100.0, 120.0])


@pytest.mark.parametrize(("rx", "e"), [(RX3, E3), (RX2, E2)])
def test_tdoa_minimal_receivers_recover_emitter_exactly(rx: np.ndarray, e: np.ndarray) -> None:
    fixes = locate_tdoa(rx, _tdoa(rx, e))
    np.testing.assert_allclose(fixes[0].position, e, atol=1e-7)
    assert fixes[0].residual_m < 1e-9


def test_tdoa_sign_convention_is_receiver_i_minus_receiver_0() -> None:
    e = np.array([290.0, 10.0])  # next to receiver 1: it hears first, so tdoa[0] < 0
    tdoa = _tdoa(RX2, e)
    assert tdoa[0] < 0
    np.testing.assert_allclose(locate_tdoa(RX2, tdoa)[0].position, e, atol=1e-7)
    assert np.linalg.norm(locate_tdoa(RX2, -tdoa)[0].position - e) > 1.0


def test_tdoa_far_emitter_returns_both_exact_roots() -> None:
    e = np.array([821.77, -1381.28, -2754.16])
    fixes = locate_tdoa(RX3, _tdoa(RX3, e))
    exact = [f for f in fixes if f.residual_m < 1e-8]
    assert len(exact) == 2
    assert _near(exact, e, 1e-5)
    assert np.linalg.norm(exact[0].position - exact[1].position) > 100


def test_tdoa_coplanar_receivers_give_a_mirror_pair() -> None:
    rx = np.array([[0, 0, 50], [400, 0, 50], [0, 400, 50], [400, 400, 50], [200, -100, 50]])
    e = np.array([150.0, 260.0, 0.0])
    fixes = locate_tdoa(rx, _tdoa(rx, e))
    assert len(fixes) == 2
    assert _near(fixes, e, 1e-6)
    assert _near(fixes, np.array([150.0, 260.0, 100.0]), 1e-6)


def test_one_snapshot_from_three_drones_in_3d_is_refused() -> None:
    with pytest.raises(GeometryError, match=r"at least 4 receivers in 3-D, got 3.*one snapshot"):
        locate_tdoa(RX3[:3], [10.0, 20.0])
    with pytest.raises(GeometryError, match="unobservable"):
        tdoa_crlb(RX3[:3], E3, 1.0)


def _monte_carlo_ratio(
    rx: np.ndarray, e: np.ndarray, noise: TdoaNoise, draws: int = 300
) -> tuple[float, float]:
    """(trace of empirical error covariance / trace of CRLB, |mean error| / CRLB scale)."""
    rng = np.random.default_rng(7)
    sigma = 1.0
    r = _ranges(rx, e)
    errors = []
    for _ in range(draws):
        if noise is TdoaNoise.ARRIVAL:
            noisy = r + rng.normal(0.0, sigma, len(r))
            tdoa = noisy[1:] - noisy[0]
        else:
            tdoa = r[1:] - r[0] + rng.normal(0.0, sigma, len(r) - 1)
        errors.append(locate_tdoa(rx, tdoa, noise=noise)[0].position - e)
    err = np.array(errors)
    bound = tdoa_crlb(rx, e, sigma, noise=noise)
    ratio = np.trace(err.T @ err / draws) / np.trace(bound)
    bias = np.linalg.norm(err.mean(axis=0)) / np.sqrt(np.trace(bound))
    return float(ratio), float(bias)


@pytest.mark.parametrize(
    ("rx", "e", "noise"),
    [
        (RX3, E3, TdoaNoise.ARRIVAL),
        (RX2, E2, TdoaNoise.ARRIVAL),
        (np.vstack([RX3, [[300, 300, 250]]]), E3, TdoaNoise.ARRIVAL),
        (np.vstack([RX3, [[300, 300, 250]]]), E3, TdoaNoise.DIFFERENCE),
    ],
    ids=["3d-4rx", "2d-3rx", "3d-5rx-arrival", "3d-5rx-difference"],
)
def test_tdoa_noise_error_is_near_the_snapshot_crlb(
    rx: np.ndarray, e: np.ndarray, noise: TdoaNoise
) -> None:
    ratio, bias = _monte_carlo_ratio(rx, e, noise)
    assert 0.8 < ratio < 1.2
    assert bias < 0.2


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), d=st.sampled_from([2, 3]), extra=st.integers(0, 2))
def test_noisy_tdoa_reaches_the_weighted_least_squares_optimum(
    seed: int, d: int, extra: int
) -> None:
    rng = np.random.default_rng(seed)
    rx = rng.uniform(-300, 300, (d + 1 + extra, d))
    e = rng.uniform(-400, 400, d)
    assume(_well_conditioned(rx, 0.15) and np.min(_ranges(rx, e)) > 10.0)
    # Keep to emitters a 5 m snapshot can place: far ones have their optimum at infinity.
    assume(np.sqrt(np.trace(tdoa_crlb(rx, e, 5.0))) < 0.2 * np.min(_ranges(rx, e)))
    noisy = _ranges(rx, e) + rng.normal(0.0, 5.0, len(rx))
    tdoa = noisy[1:] - noisy[0]
    n = len(rx)
    # Arrival noise: the differences' inverse covariance is I - 1 1^T / n (Sherman-Morrison).
    info = np.eye(n - 1) - np.ones((n - 1, n - 1)) / n
    white = np.linalg.cholesky(info).T

    def residuals(x: np.ndarray) -> np.ndarray:
        return white @ (_tdoa(rx, x) - tdoa)

    fixes = locate_tdoa(rx, tdoa)
    ours = 0.5 * float(np.sum(residuals(fixes[0].position) ** 2))
    assert ours <= _best_of_starts(residuals, rng, d) * (1 + 1e-6) + 1e-9
    r = _tdoa(rx, fixes[0].position) - tdoa
    assert fixes[0].residual_m == pytest.approx(np.sqrt(np.mean(r**2)), abs=1e-9)


def test_fisher_arrival_model_equals_pseudorange_form() -> None:
    rx = np.vstack([RX3, [[300, 300, 250]]])
    sigma = 0.7
    u = (E3 - rx) / _ranges(rx, E3)[:, None]
    # Independent derivation: ranges with a common unknown offset b (one per snapshot);
    # eliminating b projects the unit vectors onto the complement of the ones vector.
    p = np.eye(len(rx)) - np.ones((len(rx), len(rx))) / len(rx)
    expected = u.T @ p @ u / sigma**2
    np.testing.assert_allclose(tdoa_fisher(rx, E3, sigma), expected, rtol=1e-12, atol=1e-15)
    j = u[1:] - u[0]
    np.testing.assert_allclose(
        tdoa_fisher(rx, E3, sigma, noise=TdoaNoise.DIFFERENCE), j.T @ j / sigma**2, rtol=1e-12
    )


def test_fisher_of_moving_snapshots_adds_up_to_an_observable_emitter() -> None:
    rx_a = RX3[:3]
    rx_b = rx_a + np.array([150.0, -80.0, 120.0])
    info = tdoa_fisher(rx_a, E3, 1.0) + tdoa_fisher(rx_b, E3, 1.0)
    assert np.linalg.matrix_rank(tdoa_fisher(rx_a, E3, 1.0)) == 2
    assert np.linalg.eigvalsh(info)[0] > 1e-9


# --------------------------------------------------------------------------- mean direction


def test_mean_direction_averages_unit_vectors() -> None:
    rx = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 5.0]])
    e = np.array([100.0, 50.0, 20.0])
    direction = mean_direction(rx, e)
    units = (e - rx) / _ranges(rx, e)[:, None]
    assert np.linalg.norm(direction) == pytest.approx(1.0)
    np.testing.assert_allclose(np.cross(direction, units.mean(axis=0)), 0.0, atol=1e-12)
    assert direction @ units.mean(axis=0) > 0


def test_mean_direction_refuses_cancelling_or_coincident_directions() -> None:
    rx = np.array([[-1.0, 0.0], [1.0, 0.0]])
    with pytest.raises(GeometryError, match="cancel"):
        mean_direction(rx, [0.0, 0.0])
    with pytest.raises(GeometryError, match="coincides with receivers\\[1\\]"):
        mean_direction(rx, [1.0, 0.0])


# --------------------------------------------------------------------------- random geometry


def _well_conditioned(points: np.ndarray, spread: float) -> bool:
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    return bool(s[-1] > spread * s[0])


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), d=st.sampled_from([2, 3]), extra=st.integers(0, 3))
def test_trilateration_recovers_random_points(seed: int, d: int, extra: int) -> None:
    rng = np.random.default_rng(seed)
    anchors = rng.uniform(-500, 500, (d + extra, d))
    truth = rng.uniform(-500, 500, d)
    span = anchors if extra else np.vstack([anchors, truth])
    assume(_well_conditioned(span, 0.15))
    assume(np.min(_ranges(anchors, truth)) > 10.0)
    fixes = trilaterate(anchors, _ranges(anchors, truth))
    assert fixes[0].residual_m < 1e-6
    assert _near([f for f in fixes if f.residual_m < 1e-6], truth, 1e-5)
    if extra:
        np.testing.assert_allclose(fixes[0].position, truth, atol=1e-5)
    else:
        assert len(fixes) == 2


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), d=st.sampled_from([2, 3]), extra=st.integers(0, 3))
def test_tdoa_recovers_random_emitters(seed: int, d: int, extra: int) -> None:
    rng = np.random.default_rng(seed)
    rx = rng.uniform(-500, 500, (d + 1 + extra, d))
    e = rng.uniform(-1500, 1500, d)
    assume(_well_conditioned(rx, 0.15))
    assume(np.min(_ranges(rx, e)) > 10.0)
    assume(np.sqrt(np.trace(tdoa_crlb(rx, e, 1.0))) < 30.0)  # geometric dilution < 30
    fixes = locate_tdoa(rx, _tdoa(rx, e))
    assert fixes[0].residual_m < 1e-6
    assert _near([f for f in fixes if f.residual_m < 1e-6], e, 1e-4)
    if extra:
        np.testing.assert_allclose(fixes[0].position, e, atol=1e-4)


# --------------------------------------------------------------------------- degenerate input


@pytest.mark.parametrize(
    ("anchors", "distances", "message"),
    [
        ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [1, 1, 1], "collinear"),
        ([[1, 1, 1], [1, 1, 1], [1, 1, 1]], [1, 2, 3], "coincide"),
        ([[1, 1], [1, 1]], [1, 2], "coincide"),
        ([[0, 0, 0], [1, 0, 0]], [1, 1], "at least 3 anchors in 3-D, got 2"),
        ([[0, 0], [1, 0], [0, 1]], [1, 0, 1], r"distances\[1\] must be positive, got 0"),
        ([[0, 0], [1, 0], [0, 1]], [1, -2, 1], r"distances\[1\] must be positive, got -2"),
        ([[0, 0], [1, 0], [0, 1]], [1, np.nan, 1], r"distances\[1\] is not finite"),
        ([[0, 0], [1, np.inf], [0, 1]], [1, 1, 1], r"anchors\[1\] is not finite"),
        ([[0, 0], [1, 0], [0, 1]], [1, 1], r"distances must have shape \(3,\)"),
        ([0, 1, 2], [1, 1, 1], r"shape \(n, 2\) or \(n, 3\), got \(3,\)"),
        ([[0, 0, 0, 0]] * 4, [1, 1, 1, 1], r"got \(4, 4\)"),
        ([["a", "b"], ["c", "d"]], [1, 1], "not an array of numbers"),
    ],
)
def test_trilaterate_rejects_degenerate_input(
    anchors: object, distances: object, message: str
) -> None:
    with pytest.raises(GeometryError, match=message):
        trilaterate(anchors, distances)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("receivers", "tdoa", "message"),
    [
        ([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], [1, 1, 1], "collinear"),
        ([[0, 0], [0, 0], [0, 0]], [0, 0], "coincide"),
        ([[0, 0], [1, 0], [0, 1]], [0.1], r"tdoa_m must have shape \(2,\)"),
        ([[0, 0], [1, 0], [0, 1]], [0.1, np.nan], r"tdoa_m\[1\] is not finite"),
        ([[0, 0], [10, 0]], [1.0], "at least 3 receivers in 2-D, got 2"),
        (
            [[-10, 0, 0], [10, 0, 0], [0, 10, 0], [0, -10, 0]],
            [0, 0, 0],
            "undetermined",
        ),
    ],
)
def test_locate_tdoa_rejects_degenerate_input(
    receivers: object, tdoa: object, message: str
) -> None:
    with pytest.raises(GeometryError, match=message):
        locate_tdoa(receivers, tdoa)  # type: ignore[arg-type]


def test_crlb_rejects_bad_sigma_and_emitter_on_receiver() -> None:
    with pytest.raises(GeometryError, match="sigma_m must be positive"):
        tdoa_crlb(RX3, E3, 0.0)
    with pytest.raises(GeometryError, match=r"sigma_m must have shape \(4,\)"):
        tdoa_crlb(RX3, E3, [1.0, 1.0])
    with pytest.raises(GeometryError, match="coincides"):
        tdoa_crlb(RX3, RX3[2], 1.0)


def test_fix_is_immutable() -> None:
    fix = trilaterate([[0, 0], [10, 0], [5, 10]], [6.25] * 3)[0]
    with pytest.raises(ValueError):
        fix.position[0] = 1.0
    with pytest.raises(AttributeError):
        fix.residual_m = 0.0  # type: ignore[misc]
