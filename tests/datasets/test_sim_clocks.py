"""Receiver clocks in the simulator: the exact oscillator, its classes, and the v1.1 records."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rfgraph.datasets import Scenario, scenario_from_dict, scenario_to_dict, simulate
from rfgraph.datasets.clocks import (
    CLOCK_CLASSES,
    ClockSpec,
    ClockTrack,
    clock_class,
    simulate_clock,
)
from rfgraph.errors import ConfigError
from rfgraph.io import open_log, write_log
from rfgraph.model import (
    SPEED_OF_LIGHT_M_S,
    Altitude,
    Clock,
    ClockOffset,
    Odometry,
    Range,
    Tdoa,
    Truth,
)

C = SPEED_OF_LIGHT_M_S


def propagated_covariance(spec: ClockSpec, t_s: float) -> np.ndarray:
    """Φ P0 Φᵀ + Q(t): the covariance of (δ, β) at t from the prior at 0, seconds units."""
    phi = np.array([[1.0, t_s], [0.0, 1.0]])
    p0 = np.diag([spec.offset_sigma_s**2, spec.drift_sigma**2])
    q1, q2 = spec.offset_density_s_per_sqrt_s**2, spec.drift_density_per_sqrt_s**2
    q = np.array([[q1 * t_s + q2 * t_s**3 / 3, q2 * t_s**2 / 2], [q2 * t_s**2 / 2, q2 * t_s]])
    return phi @ p0 @ phi.T + q


# a spec whose random walks matter against its prior over 20 s, so both parts are tested
LOUD = ClockSpec(
    offset_sigma_s=1e-8,
    drift_sigma=1e-9,
    offset_density_s_per_sqrt_s=3e-9,
    drift_density_per_sqrt_s=1e-9,
)


@pytest.mark.parametrize("grid", [np.array([0.0, 20.0]), np.linspace(0.0, 20.0, 41)])
def test_the_oscillator_has_the_exact_covariance_on_any_grid(grid):
    ends = np.array(
        [
            (track.offset_s[-1], track.drift[-1])
            for track in (
                simulate_clock(LOUD, np.random.default_rng([11, k]), grid) for k in range(4000)
            )
        ]
    )
    expected = propagated_covariance(LOUD, 20.0)
    np.testing.assert_allclose(np.cov(ends.T), expected, rtol=0.1)
    assert np.all(np.abs(ends.mean(axis=0)) < 4 * np.sqrt(np.diag(expected) / 4000))


def test_the_path_depends_on_the_seed_and_the_times_only():
    times = np.array([0.0, 0.5, 1.0, 7.25])
    a = simulate_clock(LOUD, np.random.default_rng(3), times)
    b = simulate_clock(LOUD, np.random.default_rng(3), times[::-1].copy())
    c = simulate_clock(LOUD, np.random.default_rng(3), np.concatenate([times, times[:2]]))
    for other in (b, c):
        np.testing.assert_array_equal(a.offset_s, other.offset_s)
        np.testing.assert_array_equal(a.drift, other.drift)
    d = simulate_clock(LOUD, np.random.default_rng(4), times)
    assert not np.array_equal(a.offset_s, d.offset_s)


def test_a_perfect_oscillator_runs_at_its_initial_rate():
    spec = replace(LOUD, offset_density_s_per_sqrt_s=0.0, drift_density_per_sqrt_s=0.0)
    track = simulate_clock(spec, np.random.default_rng(5), np.linspace(0, 100, 11))
    np.testing.assert_allclose(track.drift, track.drift[0])
    np.testing.assert_allclose(
        track.offset_s, track.offset_s[0] + track.drift[0] * track.times_s, rtol=1e-12
    )


def test_a_track_is_exact_at_its_times_and_refuses_earlier_ones():
    track = ClockTrack(np.array([0.0, 1.0]), np.array([1e-8, 3e-8]), np.array([2e-8, 1e-8]))
    np.testing.assert_array_equal(track.offset_at(np.array([0.0, 1.0])), [1e-8, 3e-8])
    assert track.offset_at(1.5)[0] == pytest.approx(3e-8 + 0.5e-8)
    with pytest.raises(ConfigError, match="before its start"):
        track.offset_at(-0.1)


def test_the_classes():
    tcxo = clock_class("tcxo")
    assert (tcxo.offset_sigma_s, tcxo.drift_sigma) == (20e-9, 50e-9)
    assert (tcxo.offset_density_s_per_sqrt_s, tcxo.drift_density_per_sqrt_s) == (6e-10, 1.2e-9)
    ocxo = clock_class("ocxo")
    for name in ("drift_sigma", "offset_density_s_per_sqrt_s", "drift_density_per_sqrt_s"):
        assert getattr(ocxo, name) < getattr(tcxo, name) / 10
    assert clock_class("none") is None
    assert clock_class("tcxo", reference_drone="d0").reference_drone == "d0"
    assert set(CLOCK_CLASSES) == {"none", "tcxo", "ocxo"}


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: clock_class("rubidium"), "unknown clock class"),
        (lambda: clock_class("none", sync="peers"), "takes no options"),
        (lambda: ClockSpec(drift_density_per_sqrt_s=-1e-9), "must be >= 0"),
        (lambda: ClockSpec(sync="sometimes"), "sync must be one of"),
        (lambda: ClockSpec(sync_period_s=0.0), "sync_period_s must be > 0"),
        (lambda: Scenario(clock=ClockSpec(reference_drone="d7")), "is not a drone"),
        (lambda: Scenario(clock="tcxo"), "must be a ClockSpec or None"),
    ],
)
def test_bad_clock_specs_are_refused(make, match):
    with pytest.raises(ConfigError, match=match):
        make()


def test_a_scenario_with_clocks_round_trips_through_its_dict():
    sc = Scenario(clock=clock_class("ocxo", reference_drone="d1", sync="base"))
    assert scenario_from_dict(scenario_to_dict(sc)) == sc
    assert scenario_from_dict(scenario_to_dict(Scenario())).clock is None


# -- flights ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clocked(noise_free, short_default):
    """A noise-free 40 s flight, d0 on the base clock, d1 and d2 on TCXOs synced as peers."""
    spec = clock_class("tcxo", reference_drone="d0", sync="peers", sync_sigma_s=1e-18)
    sc = replace(noise_free(short_default), clock=spec)
    return simulate(sc), simulate(replace(sc, clock=None))


def of(flight, kind):
    return [r for r in flight.records if isinstance(r, kind)]


def test_tdoa_carry_the_receivers_clock_difference(clocked):
    flight, _ = clocked
    worst = 0.0
    for r in of(flight, Tdoa):
        e = flight.base_p_emitter_m[r.emitter]
        pa, pb = (flight.position(d, np.array([r.stamp]))[0] for d in (r.receiver_a, r.receiver_b))
        geometric = np.linalg.norm(e - pa) - np.linalg.norm(e - pb)
        bias = sum(
            sign * flight.clocks[d].offset_at(r.stamp)[0]
            for sign, d in ((1, r.receiver_a), (-1, r.receiver_b))
            if d in flight.clocks
        )
        assert geometric + C * bias - r.range_difference_m == pytest.approx(0.0, abs=1e-6)
        worst = max(worst, abs(C * bias))
    assert worst > 50.0  # a shared-clock model would be off by far more than the noise


def test_only_the_tdoa_change_and_by_exactly_the_clocks(clocked):
    flight, shared = clocked
    for kind in (Odometry, Altitude, Range):
        assert of(flight, kind) == of(shared, kind)
    for r, s in zip(of(flight, Tdoa), of(shared, Tdoa), strict=True):
        assert (r.stamp, r.emitter, r.receiver_a, r.receiver_b) == (
            s.stamp,
            s.emitter,
            s.receiver_a,
            s.receiver_b,
        )
    assert not of(shared, Clock) and not of(shared, ClockOffset)
    assert all(t.clock_offset_s is None for t in of(shared, Truth))


def test_clock_messages_state_the_prior_of_every_free_running_drone(clocked):
    flight, _ = clocked
    clocks = of(flight, Clock)
    assert [c.drone for c in clocks] == ["d1", "d2"]  # d0 keeps the base clock
    spec = flight.scenario.clock
    for c in clocks:
        assert c.stamp == 0.0 and (c.offset_s, c.drift) == (0.0, 0.0)
        assert (c.offset_sigma_s, c.drift_sigma) == (spec.offset_sigma_s, spec.drift_sigma)
        assert c.offset_density_s_per_sqrt_s == spec.offset_density_s_per_sqrt_s
        assert c.drift_density_per_sqrt_s == spec.drift_density_per_sqrt_s
    assert set(flight.clocks) == {"d1", "d2"}


def test_truth_carries_the_true_offset_of_clocked_drones(clocked):
    flight, _ = clocked
    truths = [t for t in of(flight, Truth) if t.drone is not None]
    for t in truths:
        if t.drone == "d0":
            assert t.clock_offset_s is None
        else:
            assert t.clock_offset_s == flight.clocks[t.drone].offset_at(t.stamp)[0]


def test_peer_syncs_measure_the_offset_differences(clocked):
    flight, _ = clocked
    syncs = of(flight, ClockOffset)
    assert sorted({(s.drone, s.peer) for s in syncs}) == [("d0", "d1"), ("d1", "d2")]
    assert sorted({s.stamp for s in syncs}) == [10.0, 20.0, 30.0, 40.0]
    for s in syncs:
        mine = flight.clocks[s.drone].offset_at(s.stamp)[0] if s.drone in flight.clocks else 0.0
        peer = flight.clocks[s.peer].offset_at(s.stamp)[0]
        assert s.offset_s == pytest.approx(mine - peer, abs=1e-15)


def test_base_syncs_name_no_peer(noise_free, short_default):
    sc = replace(noise_free(short_default), clock=clock_class("tcxo", sync="base"))
    syncs = of(simulate(sc), ClockOffset)
    assert {s.drone for s in syncs} == {"d0", "d1", "d2"} and {s.peer for s in syncs} == {None}


def test_a_flight_with_clocks_is_a_v11_log(clocked, tmp_path):
    flight, _ = clocked
    write_log(tmp_path / "f.mcap", flight.records)
    log = open_log(tmp_path / "f.mcap")
    counts = log.summary().counts
    assert counts["rfgraph.Clock"] == 2 and counts["rfgraph.ClockOffset"] == 8
    assert log.summary().warnings == {}
    assert list(log.records(Clock)) == of(flight, Clock)
