"""Metrics: truth tracks, interpolation, ATE (with alignment), emitter error, NEES and bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from rfgraph.errors import RecordError
from rfgraph.evaluation.metrics import (
    align_rigid,
    ate_m,
    chi2_quantile,
    emitter_errors_m,
    evaluate,
    interpolate_positions,
    nees,
    nees_bounds,
    truth_tracks,
)
from rfgraph.model import Truth
from rfgraph.results import DroneTrajectory, EmitterEstimate, Result, SolverReport


def _helix(n: int = 50) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 10.0, n)
    p = np.stack([10 * np.cos(t), 5 * np.sin(t), 0.5 * t], axis=1)
    return t, p


def _result(drones: dict[str, DroneTrajectory], emitters: dict[str, EmitterEstimate]) -> Result:
    return Result(drones, emitters, SolverReport("converged", 3, 10.0, 1.0))


def test_truth_tracks_sorts_drones_and_averages_emitters() -> None:
    truths = [
        Truth(stamp=2.0, base_p_m=(2.0, 0.0, 0.0), drone="d1"),
        Truth(stamp=0.0, base_p_m=(0.0, 0.0, 0.0), drone="d1"),
        Truth(stamp=1.0, base_p_m=(1.0, 0.0, 0.0), drone="d1"),
        Truth(stamp=0.0, base_p_m=(5.0, 5.0, 5.0), drone="d2"),
        Truth(stamp=0.0, base_p_m=(1.0, 2.0, 3.0), emitter="e1"),
        Truth(stamp=9.0, base_p_m=(3.0, 2.0, 1.0), emitter="e1"),
    ]
    drones, emitters = truth_tracks(truths)
    assert set(drones) == {"d1", "d2"}
    stamps, positions = drones["d1"]
    np.testing.assert_array_equal(stamps, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(positions[:, 0], [0.0, 1.0, 2.0])
    assert drones["d2"][1].shape == (1, 3)
    np.testing.assert_allclose(emitters["e1"], [2.0, 2.0, 2.0])


def test_interpolate_is_linear_and_nan_outside_span() -> None:
    stamps = np.array([0.0, 1.0, 3.0])
    positions = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [3.0, 2.0, 1.0]])
    out = interpolate_positions(stamps, positions, np.array([-0.1, 0.5, 2.0, 3.0, 3.1]))
    assert np.all(np.isnan(out[0])) and np.all(np.isnan(out[4]))
    np.testing.assert_allclose(out[1], [0.5, 1.0, 1.5])
    np.testing.assert_allclose(out[2], [2.0, 2.0, 2.0])
    np.testing.assert_allclose(out[3], [3.0, 2.0, 1.0])


def test_interpolate_rejects_mismatched_shapes() -> None:
    with pytest.raises(RecordError, match="positions"):
        interpolate_positions(np.arange(3.0), np.zeros((4, 3)), np.arange(2.0))


def test_ate_of_constant_offset_is_the_offset_and_zero_aligned() -> None:
    t, p = _helix()
    offset = np.array([0.6, 0.0, -0.8])  # |offset| = 1 m
    assert ate_m(t, p + offset, t, p) == pytest.approx(1.0)
    assert ate_m(t, p + offset, t, p, align=True) == pytest.approx(0.0, abs=1e-9)


def test_ate_interpolates_truth_at_estimate_stamps() -> None:
    t, p = _helix(400)
    t_est = (t[:-1] + t[1:]) / 2  # half-way stamps: truth must be interpolated
    p_est = interpolate_positions(t, p, t_est) + [0.0, 0.0, 2.0]
    assert ate_m(t_est, p_est, t, p) == pytest.approx(2.0)


def test_ate_ignores_estimates_outside_truth_span_and_is_nan_without_overlap() -> None:
    t, p = _helix()
    est = p.copy()
    est[-10:] += 100.0  # these will fall outside the (shortened) truth
    assert ate_m(t, est, t[:-10], p[:-10]) == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(ate_m(t + 100.0, p, t, p))


def test_alignment_recovers_known_rotation_and_translation() -> None:
    _, p = _helix()
    rotation = Rotation.from_euler("zyx", [40.0, -15.0, 10.0], degrees=True).as_matrix()
    translation = np.array([3.0, -7.0, 1.5])
    moved = p @ rotation.T + translation
    r_est, t_est = align_rigid(p, moved)
    np.testing.assert_allclose(r_est, rotation, atol=1e-9)
    np.testing.assert_allclose(t_est, translation, atol=1e-9)
    t = np.arange(len(p), dtype=float)
    assert ate_m(t, p, t, moved) > 1.0
    assert ate_m(t, p, t, moved, align=True) == pytest.approx(0.0, abs=1e-9)


def test_alignment_is_a_proper_rotation_for_mirrored_points() -> None:
    _, p = _helix()
    mirrored = p * [1.0, 1.0, -1.0]
    r_est, _ = align_rigid(p, mirrored)
    assert np.linalg.det(r_est) == pytest.approx(1.0)


def test_nees_of_known_cases() -> None:
    cov = np.diag([1.0, 4.0, 9.0])
    assert nees(np.array([1.0, 2.0, 3.0]), cov) == pytest.approx(3.0)
    rng = np.random.default_rng(1)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T + 0.1 * np.eye(3)
    z = np.array([0.3, -1.2, 2.0])
    error = np.linalg.cholesky(cov) @ z  # whitening this error gives z back
    assert nees(error, cov) == pytest.approx(float(z @ z))


def test_nees_rejects_bad_covariances() -> None:
    with pytest.raises(RecordError, match="positive definite"):
        nees(np.ones(3), np.diag([1.0, 0.0, -1.0]))
    with pytest.raises(RecordError, match="covariance must be"):
        nees(np.ones(3), np.eye(2))


@pytest.mark.parametrize("dof", [1, 2, 3, 7, 60, 3000])
@pytest.mark.parametrize("q", [0.001, 0.025, 0.5, 0.975, 0.999])
def test_chi2_quantile_matches_scipy(q: float, dof: int) -> None:
    assert chi2_quantile(q, dof) == pytest.approx(chi2.ppf(q, dof), rel=1e-8)


@pytest.mark.parametrize("n", [1, 2, 5, 30, 500])
def test_nees_bounds_match_scipy_chi2(n: int) -> None:
    lo, hi = nees_bounds(n, dof=3, p=0.95)
    assert lo == pytest.approx(chi2.ppf(0.025, 3 * n) / n, rel=1e-8)
    assert hi == pytest.approx(chi2.ppf(0.975, 3 * n) / n, rel=1e-8)
    assert lo < 3.0 < hi


def test_nees_bounds_narrow_with_more_samples_and_reject_bad_input() -> None:
    lo1, hi1 = nees_bounds(2)
    lo2, hi2 = nees_bounds(200)
    assert lo1 < lo2 < 3.0 < hi2 < hi1
    with pytest.raises(RecordError):
        nees_bounds(0)
    with pytest.raises(RecordError):
        nees_bounds(3, p=1.0)


def test_nees_bounds_cover_95_percent_of_consistent_averages() -> None:
    rng = np.random.default_rng(7)
    cov = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.2], [0.0, 0.2, 0.5]])
    trials, n = 1000, 20
    errors = rng.multivariate_normal(np.zeros(3), cov, size=(trials, n))
    values = np.einsum("tni,ij,tnj->tn", errors, np.linalg.inv(cov), errors)
    assert nees(errors[0, 0], cov) == pytest.approx(values[0, 0])
    means = values.mean(axis=1)
    lo, hi = nees_bounds(n)
    coverage = np.mean((means > lo) & (means < hi))
    assert 0.93 < coverage < 0.97
    # An over-confident covariance (4x too small) is flagged almost always.
    assert np.mean(4.0 * means > hi) > 0.99


def test_emitter_errors_only_for_ok_emitters_with_truth() -> None:
    result = _result(
        {},
        {
            "e1": EmitterEstimate("e1", "ok", np.array([3.0, 4.0, 0.0]), np.eye(3)),
            "e2": EmitterEstimate("e2", "unobservable", reason="one receiver"),
            "e3": EmitterEstimate("e3", "ok", np.zeros(3), np.eye(3)),
        },
    )
    truth = {"e1": np.zeros(3), "e2": np.zeros(3)}
    assert emitter_errors_m(result, truth) == {"e1": pytest.approx(5.0)}


def test_evaluate_reports_every_metric() -> None:
    t, p = _helix()
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    drones = {
        "d1": DroneTrajectory("d1", "ok", t, p + [1.0, 0.0, 0.0], quats),
        "d2": DroneTrajectory("d2", "unobservable", t, p, quats),
    }
    emitters = {
        "e1": EmitterEstimate("e1", "ok", np.array([1.0, 2.0, 3.0]), np.diag([1.0, 4.0, 9.0])),
        "e2": EmitterEstimate("e2", "unobservable"),
    }
    truths = [
        Truth(stamp=s, base_p_m=tuple(x), drone=d)
        for d in ("d1", "d2")
        for s, x in zip(t, p, strict=True)
    ]
    truths.append(Truth(stamp=0.0, base_p_m=(0.0, 0.0, 0.0), emitter="e1"))
    truths.append(Truth(stamp=0.0, base_p_m=(0.0, 0.0, 0.0), emitter="e2"))
    ev = evaluate(_result(drones, emitters), truths)
    assert set(ev) >= {"ate_m", "ate_aligned_m", "emitter_error_m", "emitter_nees", "mean_nees"}
    assert ev["ate_m"] == {"d1": pytest.approx(1.0)}
    assert ev["ate_aligned_m"]["d1"] == pytest.approx(0.0, abs=1e-9)
    assert ev["emitter_error_m"] == {"e1": pytest.approx(math.sqrt(14.0))}
    assert ev["emitter_nees"] == {"e1": pytest.approx(3.0)}
    assert ev["mean_nees"] == pytest.approx(3.0)
    lo, hi = ev["nees_bounds_95"]
    assert lo == pytest.approx(chi2.ppf(0.025, 3)) and hi == pytest.approx(chi2.ppf(0.975, 3))


def test_evaluate_without_overlap_gives_none_not_nan() -> None:
    t, p = _helix()
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    drones = {"d1": DroneTrajectory("d1", "ok", t + 1000.0, p, quats)}
    truths = [Truth(stamp=s, base_p_m=tuple(x), drone="d1") for s, x in zip(t, p, strict=True)]
    ev = evaluate(_result(drones, {}), truths)
    assert ev["ate_m"] == {"d1": None}
    assert ev["mean_nees"] is None and ev["nees_bounds_95"] is None
