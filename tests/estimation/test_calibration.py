"""Noise self-calibration (rfgraph.estimation.calibration): batch only, by design."""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib

import numpy as np
import pytest
from scipy import sparse

from rfgraph.config import CalibrateParams, SmootherParams, params_from_dict
from rfgraph.datasets import misstated, preset, simulate
from rfgraph.errors import ConfigError
from rfgraph.estimation.calibration.groups import scale_records
from rfgraph.estimation.calibration.rows import Rows
from rfgraph.estimation.calibration.solve import calibrated_smooth, noise_toml
from rfgraph.estimation.calibration.vce import VceSettings, estimate
from rfgraph.model import Odometry, Range, Tdoa, Truth

CALIBRATING = dataclasses.replace(SmootherParams(), calibrate=CalibrateParams(enabled=True))


@functools.cache
def _flight(duration: float = 60.0, seed: int = 3):
    return simulate(preset("default", duration=duration, seed=seed))


def _records(flight) -> list:
    return [r for r in flight.records if not isinstance(r, Truth)]


@functools.cache
def _calibrated(misstate: tuple[tuple[str, float], ...]):
    flight = misstated(_flight(), dict(misstate))
    return calibrated_smooth(_records(flight), CALIBRATING)


def test_misstated_flight_states_other_sigmas_and_keeps_the_values():
    flight = _flight(20.0)
    bad = misstated(flight, {"tdoa/d0-d1": 0.25, "odometry_translation": 5.0})
    pairs = list(zip(flight.records, bad.records, strict=True))
    tdoa = [(a, b) for a, b in pairs if isinstance(a, Tdoa)]
    assert tdoa and all(a.tdoa_s == b.tdoa_s for a, b in tdoa)
    for a, b in tdoa:
        factor = 0.25 if {a.receiver_a, a.receiver_b} == {"d0", "d1"} else 1.0
        assert b.sigma_s == pytest.approx(a.sigma_s * factor)
    odo = [(a, b) for a, b in pairs if isinstance(a, Odometry) and a.sigma_position_m]
    assert odo and all(
        np.allclose(b.sigma_position_m, 5.0 * np.asarray(a.sigma_position_m))
        and b.sigma_rotation_rad == a.sigma_rotation_rad
        for a, b in odo
    )
    ranges = [(a, b) for a, b in pairs if isinstance(a, Range)]
    assert all(a is b for a, b in ranges)


def test_default_odometry_sigmas_are_scaled_too():
    msgs = [Odometry(t, "d0", (t, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) for t in (0.0, 0.25, 1.25)]
    out = scale_records(msgs, {"odometry_translation/d0": 2.0})
    assert out[0].sigma_position_m is None  # no increment ends at the first message
    density = SmootherParams().odometry.position_density_m_per_sqrt_s
    assert out[2].sigma_position_m == pytest.approx((2.0 * density * 1.0,) * 3)
    assert out[2].sigma_rotation_rad is None


def test_a_group_stated_four_times_too_small_is_recovered_within_15_percent():
    result, cal = _calibrated((("tdoa/d0-d1", 0.25),))
    assert cal["status"] == "applied", cal["reason"]
    g = cal["groups"]["tdoa/d0-d1"]
    assert g["scale"] == pytest.approx(4.0, rel=0.15)
    assert cal["scales"]["tdoa/d0-d1"] == pytest.approx(g["scale"])
    assert 0 < g["scale_sigma"] < 0.1 * g["scale"]
    assert g["stated_chi2_over_redundancy"] > 3.0  # what gave it away
    other = cal["groups"]["tdoa/d0-d2"]  # stated right: stays near 1
    assert other["scale"] == pytest.approx(1.0, abs=3 * other["scale_sigma"] + 0.05)
    assert cal["evidence_gain_nats"] > 10
    assert result.solver.status == "converged"


def test_right_sigmas_are_kept_and_the_result_is_the_stated_solve():
    from rfgraph.estimation.batch import smooth

    result, cal = _calibrated(())
    assert cal["status"] == "stated" and cal["reason"]
    assert cal["scales"] == {}
    stated = smooth(_records(_flight()))
    for name, est in stated.emitters.items():
        np.testing.assert_allclose(result.emitters[name].base_p_emitter_m, est.base_p_emitter_m)


def test_the_report_scales_round_trip_through_the_noise_toml(tmp_path):
    _, cal = _calibrated((("tdoa/d0-d1", 0.25),))
    path = tmp_path / "noise.toml"
    path.write_text(noise_toml(cal["scales"]))
    params = params_from_dict(SmootherParams, tomllib.loads(path.read_text()), str(path))
    assert params.calibrate.scales == cal["scales"]
    assert not params.calibrate.enabled  # reading scales does not calibrate again


def test_scales_from_the_toml_give_the_calibrated_sigmas():
    """A solve with the written scales states what the calibration used (batch and online
    read them the same way, through the pipeline)."""
    flight = misstated(_flight(20.0), {"tdoa/d0-d1": 0.25})
    back = scale_records(_records(flight), {"tdoa/d0-d1": 4.0})
    for a, b in zip(_records(_flight(20.0)), back, strict=True):
        if isinstance(a, Tdoa):
            assert b.sigma_s == pytest.approx(a.sigma_s)


def _rows(A: np.ndarray, b: np.ndarray, group: list[int], names: tuple[str, ...]) -> Rows:
    m = A.shape[0]
    return Rows(
        sparse.csr_matrix(A), b, np.asarray(group), names, np.zeros(m, bool), np.zeros(m, bool)
    )


def test_a_group_without_redundancy_stays_at_its_prior():
    """x0, x1 measured 200 times by group a (stated 3x too small); x2 only once, by group b,
    whose residual is then zero whatever its sigma: b has no redundancy, and a scale of 1."""
    rng = np.random.default_rng(0)
    A = np.zeros((201, 3))
    A[:200, :2] = rng.normal(size=(200, 2))
    A[200, 2] = 1.0
    b = A @ np.array([1.0, -2.0, 7.0]) + np.r_[rng.normal(size=200) * 3.0, 40.0]
    rows = _rows(A, b, [0] * 200 + [1], ("a", "b"))
    out = estimate(rows, VceSettings(gate_sigmas=math.inf))
    assert out.status == "converged"
    assert out.frozen.tolist() == [False, True]
    assert out.variance[1] == 1.0 and out.redundancy[1] == pytest.approx(0.0, abs=1e-9)
    assert math.sqrt(out.variance[0]) == pytest.approx(3.0, rel=0.15)
    assert out.redundancy.sum() == pytest.approx(201 - 3)  # m - n: the exact hat diagonal


def test_little_redundancy_stays_near_the_stated_sigma():
    rng = np.random.default_rng(1)
    A = np.vstack([rng.normal(size=(100, 1)), [[1.0], [1.0], [1.0]]])
    b = np.r_[A[:100, 0] + rng.normal(size=100), 5.0, -5.0, 5.0]
    rows = _rows(A, b, [0] * 100 + [1] * 3, ("many", "few"))
    out = estimate(rows, VceSettings(prior_dof=10.0, gate_sigmas=math.inf))
    chi2_ratio = out.chi2[1] / out.redundancy[1]  # ~ 37: the textbook update would take it
    assert chi2_ratio > 20
    assert 1.0 < out.variance[1] < chi2_ratio / 2  # the prior holds it back


@pytest.mark.parametrize("drones", [1])
def test_a_degenerate_log_never_raises(drones):
    """One drone, no ranges: only odometry and altitude groups (little redundancy)."""
    records = [
        r
        for r in _records(simulate(preset("default", drones=drones, duration=20.0, seed=5)))
        if not isinstance(r, Range)
    ]
    result, cal = calibrated_smooth(records, CALIBRATING)
    assert cal["status"] in ("stated", "applied", "skipped") and "reason" in cal
    assert result.drones["d0"].status == "ok"
    only_odometry = [r for r in records if isinstance(r, Odometry)]
    result, cal = calibrated_smooth(only_odometry, CALIBRATING)
    assert cal["status"] in ("stated", "skipped")


def test_calibrate_config_is_checked():
    for bad in ({"groups": ["tdoa", "nope"]}, {"prior_dof": -1.0}, {"rounds": 0},
                {"scales": {"tdoa/d0-d1": -2.0}}, {"scales": {"wheel/d0": 2.0}}):  # fmt: skip
        with pytest.raises(ConfigError):
            params_from_dict(SmootherParams, {"calibrate": bad})
    p = params_from_dict(SmootherParams, {"calibrate": {"groups": ["tdoa"]}})
    assert p.calibrate.groups == ("tdoa",)


def test_only_the_configured_families_get_scales():
    params = dataclasses.replace(
        SmootherParams(), calibrate=CalibrateParams(enabled=True, groups=("tdoa",))
    )
    flight = misstated(_flight(30.0), {"tdoa/d0-d1": 0.25})
    _, cal = calibrated_smooth(_records(flight), params)
    assert cal["groups"] and all(g.startswith("tdoa/") for g in cal["groups"])


def test_the_banded_hat_diagonal_equals_the_dense_one():
    """A chain of poses (shuffled columns: the band comes from the ordering) and two
    emitters that every pose sees: the banded path must give the dense path's numbers."""
    from rfgraph.estimation.calibration.normal import _dense, _padded, solve_normal

    rng = np.random.default_rng(2)
    poses, n_pose = 80, 80 * 6
    n = n_pose + 6
    rows = []
    for k in range(poses - 1):  # odometry-like: consecutive poses
        for _ in range(6):
            a = np.zeros(n)
            a[6 * k : 6 * k + 12] = rng.normal(size=12)
            rows.append(a)
    for k in range(poses):  # emitter-like: one pose and one emitter
        for e in range(2):
            a = np.zeros(n)
            a[6 * k : 6 * k + 6] = rng.normal(size=6)
            a[n_pose + 3 * e : n_pose + 3 * e + 3] = rng.normal(size=3)
            rows.append(a)
    rows.extend(np.eye(6, n))  # a prior on the first pose
    perm = np.r_[rng.permutation(n_pose), np.arange(n_pose, n)]
    A = sparse.csr_matrix(np.array(rows)[:, perm])
    dense_columns = (np.arange(n) >= n_pose)[perm]
    w = rng.uniform(0.5, 2.0, A.shape[0])
    b = rng.normal(size=A.shape[0])
    banded = solve_normal(A, w, b, dense_columns, with_hat=True)
    N = (A.T @ sparse.diags(w) @ A).tocsc()
    dense = _dense(A, w, N, A.T @ (w * b), True)
    assert banded is not None and dense is not None and banded.hat is not None
    np.testing.assert_allclose(banded.dx, dense.dx, atol=1e-9)
    np.testing.assert_allclose(banded.hat, dense.hat, atol=1e-9)
    assert banded.logdet == pytest.approx(dense.logdet)
    assert banded.hat.sum() == pytest.approx(n)  # the trace of the hat matrix
    assert _padded(A)[0].shape[1] == 12  # the widest row: two poses


def test_a_composed_row_credits_each_part_to_its_own_group():
    """Group a measured alone (stated right); rows of b stated 2x too small, each with half
    its stated variance a's: the textbook whole-row scale would be 0.5 + 0.5 * 4 = 2.5 for
    b, the parted one is 4 (its own part), and a stays 1."""
    rng = np.random.default_rng(3)
    n_a, n_b = 400, 400
    A = rng.normal(size=(n_a + n_b, 2))
    # stated variance 1 per row; b's rows: half own (true 4 x 0.5), half a's (true 0.5)
    noise = np.r_[rng.normal(size=n_a), rng.normal(size=n_b) * math.sqrt(4 * 0.5 + 0.5)]
    b = A @ np.array([0.5, -1.0]) + noise
    m = A.shape[0]
    parts_group = np.r_[
        np.c_[np.zeros(n_a, int), -np.ones(n_a, int)], np.c_[np.ones(n_b, int), np.zeros(n_b, int)]
    ]
    parts_fraction = np.r_[np.c_[np.ones(n_a), np.zeros(n_a)], np.full((n_b, 2), 0.5)]
    rows = Rows(
        sparse.csr_matrix(A), b, np.r_[np.zeros(n_a, int), np.ones(n_b, int)], ("a", "b"),
        np.zeros(m, bool), np.zeros(m, bool), None, parts_group, parts_fraction,
    )  # fmt: skip
    out = estimate(rows, VceSettings(gate_sigmas=math.inf))
    assert out.status == "converged"
    assert out.variance[0] == pytest.approx(1.0, abs=0.2)
    assert out.variance[1] == pytest.approx(4.0, rel=0.2)


@functools.cache
def _robot(misstate: tuple[tuple[str, float], ...]):
    """A 120 s ground robot ranging 4 beacons (sparse keyframes, the default): the stated
    solve and the calibrated one."""
    from rfgraph.estimation.batch import smooth

    flight = simulate(preset("range_only_planar", duration=120.0, seed=200))
    truths = [r for r in flight.records if isinstance(r, Truth)]
    records = _records(misstated(flight, dict(misstate)))
    return truths, smooth(records), calibrated_smooth(records, CALIBRATING)


def _emitter_rms(result, truths) -> float:
    from rfgraph.evaluation.metrics import evaluate

    errors = [e for e in evaluate(result, truths)["emitter_error_m"].values() if e is not None]
    return float(np.sqrt(np.mean(np.square(errors))))


def test_a_range_only_robot_stated_right_is_not_made_worse():
    """Regression: with the measurements between keyframes scaled as a whole by their own
    group (their odometry offset's variance included), this flight got odometry rotation
    2.84, translation 0.67, altitude 0.72 applied and its emitter error grew 18 %."""
    truths, stated, (calibrated, cal) = _robot(())
    for group, g in cal["groups"].items():
        if cal["status"] == "applied":
            assert g["scale"] == pytest.approx(1.0, abs=0.15), group
    assert _emitter_rms(calibrated, truths) <= 1.02 * _emitter_rms(stated, truths)


def test_a_range_only_robot_stated_too_loose_gets_its_scales_back():
    loose = (("odometry_translation", 3.0), ("odometry_rotation", 5.0), ("range", 3.0))
    truths, stated, (calibrated, cal) = _robot(loose)
    assert cal["status"] == "applied", cal["reason"]
    s = cal["scales"]
    # truth: translation 1/3, rotation 1/5, ranges 1/3, altitude 1 (stated right)
    assert 0.2 < s["odometry_translation/r0"] < 0.45
    assert s["odometry_rotation/r0"] < 0.45  # seen through lever arms only: paired
    for beacon in ("b0", "b1", "b2", "b3"):
        assert s[f"range/r0-{beacon}"] == pytest.approx(1 / 3, rel=0.2)
    assert 0.6 < s.get("altitude/r0", 1.0) < 1.8  # its rows are mostly odometry offset
    assert _emitter_rms(calibrated, truths) < _emitter_rms(stated, truths)


def test_a_warm_started_solve_ends_where_the_cold_one_does():
    from rfgraph.estimation.batch import WarmStart, smooth

    records = _records(simulate(preset("range_only_planar", duration=30.0, seed=201)))
    box: dict = {}
    cold = smooth(records, final_graph=lambda st: box.__setitem__("st", st))
    warm = smooth(records, warm=WarmStart(box["st"].values, box["st"].orderings))
    assert warm.solver.status == "converged"
    for name, est in cold.emitters.items():
        np.testing.assert_allclose(
            warm.emitters[name].base_p_emitter_m, est.base_p_emitter_m, atol=1e-3
        )
