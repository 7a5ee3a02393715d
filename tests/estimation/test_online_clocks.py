"""The online estimator with receivers on their own clocks (log format v1.1, issue 21)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from clock_scenes import clocked_flight
from test_batch_clocks import emitter_errors, true_offsets
from test_batch_clocks import flight as batch_flight

from rfgraph.datasets import SensorSet, preset, simulate
from rfgraph.datasets.clocks import clock_class
from rfgraph.estimation.batch import smooth
from rfgraph.estimation.online import replay
from rfgraph.evaluation.crlb import crlb, crlb_sigma_m
from rfgraph.model import Clock, Tdoa, drones_of

NEAR_NOISE_FREE = {  # as tests/estimation/test_flights.py: 3 mm TDOA, 0.1 mm odometry
    "noise__tdoa_sigma_s": 1e-11,
    "noise__odometry_sigma_position_m": 1e-4,
    "noise__odometry_sigma_rotation_rad": 1e-5,
    "noise__altitude_sigma_m": 1e-3,
    "noise__peer_range_sigma_m": 1e-3,
    "noise__prior_sigma_position_m": 1e-3,
    "noise__prior_sigma_rotation_rad": 1e-4,
}


@functools.cache
def quiet_flight(**clock):
    """40 s of the default flight, near noise-free, with emitter ranges (placement is not
    what these test), on TCXO clocks with near-perfect oscillators (their walk between
    keyframes is noise too). The online gate is tight at 3 mm: the batch tests' 1e-18 s
    TDOA would leave it nothing to tell a clock error from an outlier by."""
    sc = preset("default", duration=40.0, seed=3, **NEAR_NOISE_FREE)
    sc = dataclasses.replace(sc, sensors=SensorSet(emitter_ranges=True))
    clock = {"offset_density_s_per_sqrt_s": 1e-14, "drift_density_per_sqrt_s": 1e-14} | clock
    return simulate(dataclasses.replace(sc, clock=clock_class("tcxo", **clock)))


@functools.cache
def online(records: tuple):
    result, _ = replay(list(records))
    return result


def test_a_near_noise_free_clocked_flight_recovers_offsets_and_emitters():
    # d0 keeps the base clock: its TDOA with the others tie their absolute offsets (the
    # gauge's hold, made before any TDOA, is taken off then)
    f = quiet_flight(reference_drone="d0")
    result = online(tuple(f.records))
    errors = emitter_errors(result, f)
    assert len(errors) == len(f.base_p_emitter_m)
    assert max(errors.values()) < 0.2
    assert set(result.clocks) == {"d1", "d2"}
    for d, track in result.clocks.items():
        assert track.status == "ok", track.reason
        assert track.absolute
        # one row per keyframe, those marginalised out of the window too
        stamps = track.stamps_s
        assert stamps[0] == 0.0 and stamps[-1] > 38.0 and len(stamps) >= 40
        assert np.all(np.diff(stamps) > 0)
        truth = true_offsets(f, d, stamps)
        assert np.max(np.abs(track.offset_s - truth)) < 0.3e-9  # 9 cm of light travel
        assert np.all(np.isfinite(track.sigma_offset_s))


def test_free_clocks_are_not_singular_and_are_reported_relative_to_a_reference():
    # every receiver on its own clock, nothing known of the offsets or rates, no sync
    f = quiet_flight()
    records = [
        dataclasses.replace(r, offset_sigma_s=None, drift_sigma=None) if isinstance(r, Clock) else r
        for r in f.records
    ]
    result = online(tuple(records))
    assert result.solver.status == "converged"
    assert any("offsets are reported relative to d0" in w for w in result.warnings)
    assert len(emitter_errors(result, f)) >= 3
    assert max(emitter_errors(result, f).values()) < 0.2
    ref = true_offsets(f, "d0", result.clocks["d1"].stamps_s)
    for d in ("d1", "d2"):
        track = result.clocks[d]
        assert track.status == "ok", track.reason
        assert track.reference == "d0" and not track.absolute
        truth = true_offsets(f, d, track.stamps_s) - ref
        assert np.max(np.abs(track.relative_offset_s - truth)) < 0.3e-9
        assert np.all(np.isinf(track.sigma_offset_s))  # the absolute offset: unknown
        assert np.all(track.sigma_relative_offset_s < 2e-9)


def test_batch_and_online_agree_on_a_short_clocked_flight():
    f = batch_flight(noise_free=False, duration_s=60.0, priors=True, reference_drone="d0")
    on, ba = online(tuple(f.records)), smooth(f.records)
    for e, b in ba.emitters.items():
        o = on.emitters[e]
        assert o.status == b.status == "ok"
        sigma = np.sqrt(np.trace(b.covariance_m2))
        assert np.linalg.norm(o.base_p_emitter_m - b.base_p_emitter_m) < 0.5 * sigma
        # the online covariance is the batch's, give or take (same graph, a lag)
        assert 0.7 < np.sqrt(np.trace(o.covariance_m2)) / sigma < 1.5
    for d, b in ba.clocks.items():
        o = on.clocks[d]
        assert o.status == b.status == "ok" and o.absolute
        np.testing.assert_allclose(o.stamps_s, b.stamps_s)
        assert np.max(np.abs(o.offset_s - b.offset_s) / b.sigma_offset_s) < 3.0
        assert 0.7 < o.sigma_offset_s[-1] / b.sigma_offset_s[-1] < 2.0
        z = (o.offset_s - true_offsets(f, d, o.stamps_s)) / o.sigma_offset_s
        assert np.sqrt(np.mean(z**2)) < 3.0  # honest sigmas


def test_a_clock_that_nothing_reads_is_unobservable_and_spoils_nothing():
    f = batch_flight(noise_free=False, duration_s=60.0, priors=True, reference_drone="d0")
    records = [r for r in f.records if not (isinstance(r, Tdoa) and "d2" in drones_of(r))]
    result = online(tuple(records))
    assert result.clocks["d2"].status == "unobservable"
    assert "no TDOA or ClockOffset ties it" in result.clocks["d2"].reason
    assert result.clocks["d1"].status == "ok"
    assert any("clock of drone d2 unobservable" in w for w in result.warnings)
    assert all(e.status == "ok" for e in result.emitters.values())
    truth = true_offsets(f, "d1", result.clocks["d1"].stamps_s)
    z = (result.clocks["d1"].offset_s - truth) / result.clocks["d1"].sigma_offset_s
    assert np.sqrt(np.mean(z**2)) < 3.0


def tcxo_flight(duration_s: float = 120.0):
    """The default flight (3 drones, 4 emitters, 3 ns TDOA) with every receiver on its own
    TCXO, no emitter prior and no sync: emitters and clocks from automatic initialisation.
    (At 80 s the online estimator confirms its placements late, from 55 s on, and two are
    taken only at the end of the log: 12-22 m off, 2-3 CRLB sigmas; the goal is about 120 s.)"""
    return clocked_flight(1, "tcxo", duration_s)


def test_a_tcxo_flight_places_its_emitters_online_within_a_few_crlb_sigmas():
    f = tcxo_flight()
    result = online(tuple(f.records))
    bound = crlb(f.records)
    for e, truth in f.base_p_emitter_m.items():
        est = result.emitters[e]
        assert est.status == "ok", est.reason
        error = np.linalg.norm(est.base_p_emitter_m - truth)
        assert error < 3.0 * crlb_sigma_m(bound[e]), (e, error, crlb_sigma_m(bound[e]))
    # no receiver on the base clock and no sync: offsets are observed relative to d0
    assert set(result.clocks) == {"d0", "d1", "d2"}
    for d in ("d1", "d2"):
        track = result.clocks[d]
        assert track.status == "ok", track.reason
        assert track.reference == "d0"
        stamps = track.stamps_s
        truth = true_offsets(f, d, stamps) - true_offsets(f, "d0", stamps)
        z = (track.relative_offset_s[-1] - truth[-1]) / track.sigma_relative_offset_s[-1]
        assert abs(z) < 4.0


def test_one_tcxo_emitter_without_a_sync_is_reported_unobservable_with_its_reason():
    # one emitter barely separates the pairs' clock biases from its own position
    f = tcxo_flight(80.0)
    records = [r for r in f.records if getattr(r, "emitter", "e0") == "e0"]
    result = online(tuple(records))
    assert result.solver.status == "converged"
    e0 = result.emitters["e0"]
    assert e0.status == "unobservable" and "clock" in e0.reason
    for d, track in result.clocks.items():
        assert track.status == "unobservable" and track.reason, d
    assert any("emitter e0 unobservable" in w for w in result.warnings)
