"""A team: twelve drones on the simulator's team schedule (neighbour ranging within a budget,
TDOA between consecutive drones), batch and online, for 30 s."""

from __future__ import annotations

import functools

import numpy as np
from scenes import run

from rfgraph.datasets import Scenario, SensorRates, SensorSet, TeamSchedule, loop_team, simulate
from rfgraph.datasets.scenario import EmitterField
from rfgraph.estimation.online import estimator as online_estimator
from rfgraph.estimation.online.window import Window
from rfgraph.graph.keys import is_pose_key
from rfgraph.model import Truth

DRONES = 12


@functools.cache
def team_flight():
    """Emitters within 250 m: in 30 s a loop team is still close to its base, and farther
    emitters are honestly unobservable (their range is not resolved)."""
    scenario = Scenario(
        drones=loop_team(DRONES),
        emitters=EmitterField(count=4, area_radius_m=250.0),
        rates=SensorRates(odometry_hz=10.0, emission_hz=1.0, altitude_hz=1.0),
        sensors=SensorSet(tdoa=True, peer_ranges=True, altitude=True, truth=True),
        schedule=TeamSchedule(ranges_per_drone_hz=2.0, neighbours=2, tdoa_pairing="chain"),
        duration_s=30.0,
        seed=1,
    )
    return simulate(scenario)


def test_a_team_is_solved_with_its_emitters_near_the_truth(method: str) -> None:
    flight = team_flight()
    truth = {r.emitter: np.asarray(r.base_p_m) for r in flight.records if isinstance(r, Truth)}
    result = run(method, flight.records)
    assert set(result.drones) == {f"d{i}" for i in range(DRONES)}
    assert all(t.status == "ok" for t in result.drones.values())
    for name, est in result.emitters.items():
        assert est.status == "ok", (name, est.reason)
        error_m = float(np.linalg.norm(est.base_p_emitter_m - truth[name]))
        sigma_m = float(np.sqrt(np.trace(est.covariance_m2)))
        assert error_m < 3.0 * sigma_m and error_m < 20.0, (name, error_m, sigma_m)


def test_an_online_update_refreshes_a_bounded_number_of_home_covariances(monkeypatch) -> None:
    """Each update's pose marginals stay at HOME_COVARIANCES_PER_UPDATE however large the
    team, apart from a drone's first one."""
    calls: list[int] = []
    steps: list[int] = []
    marginal = Window.marginal_covariance

    def counted(self, key: int) -> np.ndarray:
        if is_pose_key(key):
            calls.append(key)
        return marginal(self, key)

    step = online_estimator.OnlineEstimator._step

    def counted_step(self, *, final: bool):
        before = len(calls)
        out = step(self, final=final)
        steps.append(len(calls) - before)
        return out

    monkeypatch.setattr(Window, "marginal_covariance", counted)
    monkeypatch.setattr(online_estimator.OnlineEstimator, "_step", counted_step)
    records = [r for r in team_flight().records if r.stamp <= 12.0]
    run("online", records)
    bound = online_estimator.HOME_COVARIANCES_PER_UPDATE
    assert len(steps) > 5 and bound < DRONES
    assert sum(steps) <= bound * len(steps) + DRONES  # each drone's first comes on top
    assert sorted(steps)[len(steps) // 2] <= bound
