"""The batch smoother with receivers on their own clocks (log format v1.1, issue 21)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from rfgraph.datasets import NoiseSpec, SensorSet, default_scenario, simulate
from rfgraph.datasets.clocks import clock_class
from rfgraph.estimation.batch import smooth
from rfgraph.model import Clock, ClockOffset, Fdoa, Tdoa, drones_of


def _noise_free(sc):
    sigmas = {f: 1e-9 for f in NoiseSpec.__dataclass_fields__ if f != "tdoa_noise_model"}
    sigmas["tdoa_sigma_s"] = 1e-18
    return dataclasses.replace(
        sc, noise=NoiseSpec(**sigmas), sensors=SensorSet(emitter_ranges=True)
    )


@functools.cache
def flight(noise_free: bool = True, duration_s: float = 40.0, priors: bool = False, **clock):
    """The default flight, shortened, on TCXO clocks (``clock``: ClockSpec changes); noisy
    flights with ``priors`` have emitter priors (placement is not what they test)."""
    sc = dataclasses.replace(default_scenario(), duration_s=duration_s)
    if priors:
        sc = dataclasses.replace(sc, sensors=SensorSet(emitter_priors="xyz"))
    if noise_free:  # and the oscillators too: their walk between keyframes is noise
        sc = _noise_free(sc)
        clock = {"offset_density_s_per_sqrt_s": 1e-14, "drift_density_per_sqrt_s": 1e-14} | clock
    return simulate(dataclasses.replace(sc, clock=clock_class("tcxo", **clock)))


def true_offsets(flight, drone: str, stamps: np.ndarray) -> np.ndarray:
    if drone not in flight.clocks:
        return np.zeros_like(stamps)
    return flight.clocks[drone].offset_at(stamps)


def emitter_errors(result, flight) -> dict[str, float]:
    return {
        e: float(np.linalg.norm(est.base_p_emitter_m - flight.base_p_emitter_m[e]))
        for e, est in result.emitters.items()
        if est.status == "ok"
    }


def test_a_noise_free_flight_with_clocks_recovers_offsets_and_emitters():
    # d0 keeps the base clock, so TDOA with it tie the others' absolute offsets
    f = flight(reference_drone="d0")
    result = smooth(f.records)
    errors = emitter_errors(result, f)
    assert len(errors) == len(f.base_p_emitter_m)
    assert max(errors.values()) < 0.05
    assert set(result.clocks) == {"d1", "d2"}
    for d, track in result.clocks.items():
        assert track.status == "ok", track.reason
        assert track.absolute
        truth = true_offsets(f, d, track.stamps_s)
        assert np.max(np.abs(track.offset_s - truth)) < 0.2e-9  # 6 cm of light travel


def test_a_noisy_flight_with_clocks_gives_offsets_within_their_sigmas():
    f = flight(noise_free=False, duration_s=60.0, priors=True, reference_drone="d0")
    result = smooth(f.records)
    assert not any("covariances unavailable" in w for w in result.warnings)
    for d, track in result.clocks.items():
        assert track.status == "ok", track.reason
        z = (track.offset_s - true_offsets(f, d, track.stamps_s)) / track.sigma_offset_s
        assert np.all(track.sigma_offset_s < 10e-9)
        assert np.sqrt(np.mean(z**2)) < 3.0  # honest sigmas: errors of their size


def test_free_clocks_are_not_singular_and_are_reported_relative_to_a_reference():
    # every receiver on its own clock, nothing known of the offsets or rates, no sync: only
    # their differences are observable
    f = flight()
    records = [
        dataclasses.replace(r, offset_sigma_s=None, drift_sigma=None) if isinstance(r, Clock) else r
        for r in f.records
    ]
    result = smooth(records)
    assert max(emitter_errors(result, f).values()) < 0.05
    assert any("offsets are reported relative to d0" in w for w in result.warnings)
    ref = true_offsets(f, "d0", result.clocks["d1"].stamps_s)
    for d in ("d1", "d2"):
        track = result.clocks[d]
        assert track.reference == "d0" and not track.absolute
        truth = true_offsets(f, d, track.stamps_s) - ref
        assert np.max(np.abs(track.relative_offset_s - truth)) < 0.2e-9
        assert np.all(np.isinf(track.sigma_offset_s))  # the absolute offset: unknown
        assert np.all(track.sigma_relative_offset_s < 2e-9)


def test_one_emitter_without_a_sync_is_reported_and_the_clocks_stay_honest():
    # one emitter barely separates the pairs' clock biases from its own position
    f = flight(noise_free=False, duration_s=60.0, reference_drone="d0")
    records = [r for r in f.records if getattr(r, "emitter", "e0") == "e0"]
    result = smooth(records)
    assert result.solver.status != "failed"
    assert result.emitters["e0"].status == "unobservable" and result.emitters["e0"].reason
    for d, track in result.clocks.items():
        err = track.offset_s[-1] - true_offsets(f, d, track.stamps_s[-1:])[0]
        assert abs(err) < 4 * track.sigma_offset_s[-1]


def test_a_clock_that_nothing_reads_is_unobservable_and_spoils_nothing():
    f = flight(noise_free=False, duration_s=60.0, priors=True, reference_drone="d0")
    records = [r for r in f.records if not (isinstance(r, Tdoa) and "d2" in drones_of(r))]
    result = smooth(records)
    assert result.clocks["d2"].status == "unobservable"
    assert "no TDOA or ClockOffset the solve kept reads it" in result.clocks["d2"].reason
    assert result.clocks["d1"].status == "ok"
    assert any("clock of drone d2 unobservable" in w for w in result.warnings)


def test_clock_records_that_name_no_flying_drone_are_one_warning_each():
    f = flight(reference_drone="d0")
    stray = Clock(0.0, "zz", 20e-9, 50e-9, 6e-10, 1.2e-9)
    unknown_peer = ClockOffset(10.0, "d1", 0.0, 1e-9, peer="nobody")
    result = smooth([*f.records, stray, unknown_peer])
    assert "zz" not in result.clocks
    text = "\n".join(result.warnings)
    assert "ignored rfgraph.Clock: drone zz has no Odometry" in text
    assert "dropped rfgraph.ClockOffset: drone nobody has no Odometry" in text


@pytest.mark.parametrize("sync", ["peers", "base"])
def test_syncs_tie_the_clocks(sync):
    f = flight(sync=sync, sync_sigma_s=1e-12)
    result = smooth(f.records)
    assert max(emitter_errors(result, f).values()) < 0.05
    for d, track in result.clocks.items():
        assert track.status == "ok"
        assert track.absolute is (sync == "base")
        truth = true_offsets(f, d, track.stamps_s)
        err = (
            track.offset_s - truth
            if track.absolute
            else track.relative_offset_s - (truth - true_offsets(f, "d0", track.stamps_s))
        )
        assert np.max(np.abs(err)) < 0.2e-9


def test_fdoa_reads_the_receivers_rate_states():
    # v1.2 Doppler beside v1.1 clocks: a receiver's rate error shifts every frequency it
    # measures, so an FDOA is biased by carrier·(β_a − β_b) (tens of Hz at 50 ppb) unless it
    # reads the rate states; near noise-free, d0 on the base clock
    sc = dataclasses.replace(_noise_free(default_scenario()), duration_s=60.0)
    sc = dataclasses.replace(
        sc,
        sensors=dataclasses.replace(sc.sensors, fdoa=True),
        noise=dataclasses.replace(sc.noise, fdoa_sigma_hz=1e-3, velocity_sigma_m_s=1e-4),
        clock=clock_class(
            "tcxo",
            reference_drone="d0",
            offset_density_s_per_sqrt_s=1e-14,
            drift_density_per_sqrt_s=1e-14,
        ),
    )
    f = simulate(sc)
    result = smooth(f.records)
    n_fdoa = sum(isinstance(r, Fdoa) for r in f.records)
    rejected = sum(r.kind == "fdoa" for r in result.rejected)
    assert rejected < 0.05 * n_fdoa  # (the simulator's velocity kinks at segment ends)
    assert max(emitter_errors(result, f).values()) < 0.05


def test_fdoa_with_clocks_leaves_a_wrong_joint_minimum_for_the_tdoa_only_one():
    # Seed 38 of benchmarks/doppler.py --clock tcxo: the joint TDOA+FDOA solve settled with
    # every emitter 18-67 m off (mostly high) and sigmas of a few metres (NEES up to 1870);
    # the TDOA alone place them within 3 m. The batch now also solves from the TDOA-only
    # solution and keeps what fits the whole log better.
    from rfgraph.datasets import preset

    f = simulate(
        preset("default", duration_s=120.0, seed=38, sensors__fdoa=True, clock=clock_class("tcxo"))
    )
    result = smooth(f.records)
    for e, est in result.emitters.items():
        assert est.status == "ok"
        err = est.base_p_emitter_m - f.base_p_emitter_m[e]
        nees = float(err @ np.linalg.solve(est.covariance_m2, err))
        assert nees < 16.3, (e, err, nees)  # chi-square(3) at 1e-3
    assert any("TDOA-only solution" in w for w in result.warnings)
