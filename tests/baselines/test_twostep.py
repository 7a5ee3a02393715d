"""The two-step baseline: dead reckoning, windowed/snapshot TDOA fixes, medians, trilateration."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rfgraph.baselines.twostep import (
    TwoStepParams,
    _trilaterated_offsets,
    dead_reckon,
    geometric_median,
    two_step,
)
from rfgraph.datasets import NoiseSpec, preset, simulate
from rfgraph.errors import ConfigError
from rfgraph.evaluation.metrics import evaluate
from rfgraph.model import Altitude, Odometry, PosePrior, Range, Tdoa, Truth

TINY = 1e-9


def _quiet(sc, **sensors):
    """The scenario with every sigma tiny (measurements ~ noise-free)."""
    sigmas = {f: TINY for f in NoiseSpec.__dataclass_fields__ if f != "tdoa_noise_model"}
    sigmas["tdoa_sigma_s"] = 1e-15
    return replace(sc, noise=NoiseSpec(**sigmas), sensors=replace(sc.sensors, **sensors))


@pytest.fixture(scope="module")
def quiet_flight():
    return simulate(_quiet(preset("default", duration=60.0, seed=3)))


@pytest.fixture(scope="module")
def noisy_flight():
    return simulate(preset("default", duration=60.0, seed=4))


def _truths(flight):
    return [r for r in flight.records if isinstance(r, Truth)]


def _yaw(angle: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def test_dead_reckon_maps_the_odometry_frame_onto_the_prior() -> None:
    # Odometry frame: the drone flies +x at 1 m/s, yawed 0; the prior says the body at t=0
    # is at (10, 20, 0) with yaw 90 degrees, so base motion is +y.
    odo = [Odometry(t, "d", (1.0 * t + 5.0, 0.0, 2.0), (0, 0, 0, 1)) for t in np.arange(0, 5, 0.5)]
    prior = PosePrior(0.0, "d", (10.0, 20.0, 0.0), _yaw(math.pi / 2), 0.1, 0.01)
    track = dead_reckon(odo, prior)
    expected = np.array([[10.0, 20.0 + t, 0.0] for t in np.arange(0, 5, 0.5)])
    np.testing.assert_allclose(track.base_p_body_m, expected, atol=1e-9)
    np.testing.assert_allclose(np.abs(track.base_q_body_xyzw @ np.array(_yaw(math.pi / 2))), 1.0)


def test_altitude_offset_removes_vertical_drift() -> None:
    t = np.arange(0.0, 60.0, 0.1)
    drift = 0.1 * t  # odometry z drifts 6 m over the flight; truth z = 30
    odo = [
        Odometry(s, "d", (s, 0.0, 30.0 + d), (0, 0, 0, 1)) for s, d in zip(t, drift, strict=True)
    ]
    odo[0] = Odometry(0.0, "d", (0.0, 0.0, 30.0), (0, 0, 0, 1))
    prior = PosePrior(0.0, "d", (0.0, 0.0, 30.0), (0, 0, 0, 1), 0.1, 0.01)
    rng = np.random.default_rng(0)
    alt = [Altitude(s, "d", 30.0 + rng.normal(0, 0.5), 0.5) for s in np.arange(0.1, 60.0, 0.2)]
    raw = dead_reckon(odo, prior)
    fixed = dead_reckon(odo, prior, alt, window_s=10.0)
    assert np.max(np.abs(raw.base_p_body_m[:, 2] - 30.0)) > 5.0
    assert np.sqrt(np.mean((fixed.base_p_body_m[:, 2] - 30.0) ** 2)) < 0.5


def test_geometric_median_ignores_a_minority_of_outliers() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal([100.0, -50.0, 3.0], 1.0, (30, 3))
    pts[:8] += rng.uniform(300, 900, (8, 3))
    assert np.linalg.norm(geometric_median(pts) - [100.0, -50.0, 3.0]) < 2.0
    assert np.linalg.norm(pts.mean(axis=0) - [100.0, -50.0, 3.0]) > 50.0


def test_noise_free_flight_is_recovered(quiet_flight) -> None:
    result = two_step(quiet_flight.records)
    ev = evaluate(result, _truths(quiet_flight))
    assert result.solver.status == "converged"
    assert set(ev["emitter_error_m"]) == set(quiet_flight.emitter_ids)
    assert max(ev["emitter_error_m"].values()) < 1.0
    assert max(ev["ate_m"].values()) < 0.05
    assert result.rejected == []


@pytest.mark.parametrize("snapshot_only", [False, True])
def test_six_drones_snapshot_and_windows(snapshot_only: bool) -> None:
    flight = simulate(_quiet(preset("default", drones=6, duration=30.0, seed=5)))
    result = two_step(flight.records, TwoStepParams(snapshot_only=snapshot_only))
    errors = evaluate(result, _truths(flight))["emitter_error_m"]
    assert len(errors) == 4 and max(errors.values()) < 1.0


def test_never_reads_truth(noisy_flight) -> None:
    recs = [r for r in noisy_flight.records if not isinstance(r, Truth)]
    fake = [Truth(0.0, (1e4, 1e4, 1e4), emitter=e) for e in noisy_flight.emitter_ids]
    a, b = two_step(recs), two_step(recs + fake)
    for e in a.emitters:
        np.testing.assert_array_equal(
            a.emitters[e].base_p_emitter_m, b.emitters[e].base_p_emitter_m
        )


def test_noisy_flight_gives_covariances_and_plausible_errors(noisy_flight) -> None:
    result = two_step(noisy_flight.records)
    ev = evaluate(result, _truths(noisy_flight))
    for est in result.emitters.values():
        assert est.status == "ok"
        assert np.all(np.linalg.eigvalsh(est.covariance_m2) > 0)
    # A baseline, not a good estimator: errors within the emitter field, not at infinity.
    assert max(ev["emitter_error_m"].values()) < 2000.0
    assert len(ev["emitter_nees"]) == 4


def test_drone_without_prior_is_unobservable(quiet_flight) -> None:
    recs = [r for r in quiet_flight.records if not (isinstance(r, PosePrior) and r.drone == "d2")]
    result = two_step(recs)
    assert result.drones["d2"].status == "unobservable"
    assert result.drones["d0"].status == "ok"
    assert any("d2" in w for w in result.warnings)


def test_no_tdoa_leaves_emitters_out_and_fails() -> None:
    flight = simulate(_quiet(preset("default", duration=20.0, seed=6), tdoa=False))
    result = two_step(flight.records)
    assert result.emitters == {}
    assert result.solver.status == "failed"
    assert all(t.status == "ok" for t in result.drones.values())


@pytest.mark.parametrize("shift, horizontal", [((7.0, -4.0, 2.0), False), ((7.0, -4.0, 0.0), True)])
def test_trilateration_recovers_a_dead_reckoning_offset(shift, horizontal: bool) -> None:
    # Shift the dead reckoning by a constant; ranges to the true emitters must give it back.
    flight = simulate(_quiet(preset("default", duration=20.0, seed=3), emitter_ranges=True))
    odo = [r for r in flight.records if isinstance(r, Odometry) and r.drone == "d1"]
    prior = next(r for r in flight.records if isinstance(r, PosePrior) and r.drone == "d1")
    shifted = replace(prior, base_p_body_m=tuple(np.asarray(prior.base_p_body_m) + shift))
    track = dead_reckon(odo, shifted)
    ranges = [r for r in flight.records if isinstance(r, Range) and r.drone == "d1" and r.emitter]
    emitters = dict(flight.base_p_emitter_m)
    stamps, offsets = _trilaterated_offsets(ranges, track, emitters, 1.0, horizontal)
    assert len(stamps) >= 10
    expected = np.tile(-np.asarray(shift), (len(stamps), 1))
    np.testing.assert_allclose(offsets, expected, atol=0.05)


def test_emitter_ranges_keep_a_noise_free_team_exact() -> None:
    flight = simulate(_quiet(preset("default", duration=30.0, seed=7), emitter_ranges=True))
    ev = evaluate(two_step(flight.records), _truths(flight))
    assert max(ev["ate_m"].values()) < 0.1  # emitters off by ~1 cm, horizontal DOP ~2


def test_late_arrivals_do_not_move_the_median_far() -> None:
    clean = simulate(preset("default", duration=60.0, seed=8))
    dirty = simulate(preset("default", duration=60.0, seed=8, outlier_fraction=0.05))
    assert dirty.late_arrivals
    e_clean = evaluate(two_step(clean.records), _truths(clean))["emitter_error_m"]
    e_dirty = evaluate(two_step(dirty.records), _truths(dirty))["emitter_error_m"]
    rms = lambda d: math.sqrt(np.mean(np.square(list(d.values()))))  # noqa: E731
    assert rms(e_dirty) < 3.0 * rms(e_clean) + 20.0


@pytest.mark.parametrize(
    "field, value",
    [("window_emissions", 1), ("epoch_s", 0.0), ("grid_points", 1), ("max_distance_m", math.inf)],
)
def test_bad_params_raise(field: str, value) -> None:
    with pytest.raises(ConfigError, match=field):
        TwoStepParams(**{field: value})


def test_pair_orientation_does_not_matter(quiet_flight) -> None:
    # Give half the pairs as (b, a) with the sign flipped: the same emissions, same answer.
    recs = []
    for i, r in enumerate(quiet_flight.records):
        if isinstance(r, Tdoa) and i % 2:
            r = Tdoa(r.stamp, r.emitter, r.receiver_b, r.receiver_a, -r.tdoa_s, r.sigma_s)
        recs.append(r)
    a = two_step(quiet_flight.records)
    b = two_step(recs)
    for e in a.emitters:
        np.testing.assert_allclose(
            a.emitters[e].base_p_emitter_m, b.emitters[e].base_p_emitter_m, atol=1e-6
        )
