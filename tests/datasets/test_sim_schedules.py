"""The simulator's team schedules: TDMA ranging over neighbour pairs, TDOA pairs by geometry."""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import replace

import numpy as np
import pytest

from rfgraph.datasets import Scenario, TeamSchedule, loop_team, simulate
from rfgraph.datasets.config import scenario_from_dict, scenario_to_dict
from rfgraph.datasets.schedules import ranging_slots, ring_pairs, tdoa_pairs
from rfgraph.errors import ConfigError
from rfgraph.model import Range, Tdoa


def _team(n: int = 6, duration_s: float = 20.0, **schedule) -> Scenario:
    return Scenario(
        drones=loop_team(n), duration_s=duration_s, seed=4, schedule=TeamSchedule(**schedule)
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"ranges_per_drone_hz": -1.0},
        {"ranges_per_drone_hz": float("nan")},
        {"ranges_per_drone_hz": True},
        {"neighbours": 0},
        {"neighbours": 1.5},
        {"tdoa_pairing": "all"},
    ],
)
def test_bad_schedule_is_a_config_error(kwargs):
    with pytest.raises(ConfigError, match="TeamSchedule"):
        TeamSchedule(**kwargs)


def test_scenario_refuses_a_schedule_of_another_type():
    with pytest.raises(ConfigError, match="Scenario.schedule"):
        Scenario(schedule={"neighbours": 2})


def test_ring_pairs_are_each_neighbour_pair_once():
    pairs = ring_pairs(24, 2)
    assert len(pairs) == 48 == len(set(pairs))
    assert all(i < j for i, j in pairs)
    assert all((j - i) % 24 in (1, 2, 22, 23) for i, j in pairs)
    assert all((j - i) % 24 in (1, 23) for i, j in pairs[:24])  # first neighbours first
    assert set(ring_pairs(3, 2)) == {(0, 1), (1, 2), (0, 2)}
    assert ring_pairs(2, 3) == [(0, 1)]


def test_tdma_spends_the_team_budget_round_robin():
    schedule = TeamSchedule(ranges_per_drone_hz=2.0, neighbours=2)
    slots = ranging_slots(schedule, 8, 9.999, phase=0.5)
    stamps = np.sort(np.concatenate([t for _, _, t in slots]))
    assert stamps.size == 160  # 2 x 8 ranges a second for 10 s
    np.testing.assert_allclose(np.diff(stamps), 1.0 / 16.0)  # one slot after the other
    assert stamps[0] == pytest.approx(0.5 / 16.0)
    for _, _, t in slots:  # 16 pairs: each once a second
        np.testing.assert_allclose(np.diff(t), 1.0)
    assert ranging_slots(TeamSchedule(ranges_per_drone_hz=0.0), 8, 10.0, 0.0) == []


def test_simulated_peer_ranges_follow_the_schedule():
    flight = simulate(_team(6, 20.0))
    ranges = [r for r in flight.records if isinstance(r, Range) and r.peer is not None]
    assert abs(len(ranges) - 2 * 6 * 20) <= 1
    ids = flight.drone_ids
    allowed = {(ids[i], ids[j]) for i, j in ring_pairs(6, 2)}
    assert {(r.drone, r.peer) for r in ranges} == allowed
    for r in ranges[:20]:  # true distance + 0.5 m noise
        i = flight.position(r.drone, np.array([r.stamp]))[0]
        j = flight.position(r.peer, np.array([r.stamp]))[0]
        assert abs(r.range_m - np.linalg.norm(i - j)) < 5 * 0.5


def _by_emission(flight) -> dict[tuple[str, float], list[Tdoa]]:
    out: dict[tuple[str, float], list[Tdoa]] = defaultdict(list)
    for r in flight.records:
        if isinstance(r, Tdoa):
            out[(r.emitter, r.stamp)].append(r)
    return out


def test_chain_pairs_consecutive_drones():
    flight = simulate(_team(6, 10.0, tdoa_pairing="chain"))
    ids = flight.drone_ids
    chain = {(ids[k], ids[k + 1]) for k in range(5)}
    emissions = _by_emission(flight)
    assert emissions
    for tdoas in emissions.values():
        assert {(t.receiver_a, t.receiver_b) for t in tdoas} == chain


def test_nearest_pairs_each_drone_with_its_nearest():
    flight = simulate(_team(6, 10.0, tdoa_pairing="nearest"))
    ids = flight.drone_ids
    for (_, stamp), tdoas in _by_emission(flight).items():
        p = np.array([flight.position(d, np.array([stamp]))[0] for d in ids])
        gap = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.diag([np.inf] * len(ids))
        nearest = {ids[j]: ids[int(np.argmin(gap[j]))] for j in range(len(ids))}
        pairs = [frozenset((t.receiver_a, t.receiver_b)) for t in tdoas]
        assert len(pairs) == len(set(pairs))  # a mutual pair once
        assert set(pairs) == {frozenset((d, nearest[d])) for d in ids}


def test_tdoa_values_match_their_pairs():
    sc = _team(6, 10.0, tdoa_pairing="chain")
    sc = replace(sc, noise=replace(sc.noise, tdoa_sigma_s=1e-15))
    flight = simulate(sc)
    for t in [r for r in flight.records if isinstance(r, Tdoa)][:50]:
        e = flight.base_p_emitter_m[t.emitter]
        a = flight.position(t.receiver_a, np.array([t.stamp]))[0]
        b = flight.position(t.receiver_b, np.array([t.stamp]))[0]
        want = (np.linalg.norm(e - a) - np.linalg.norm(e - b)) / 299_792_458.0
        assert t.tdoa_s == pytest.approx(want, abs=1e-12)


def test_reference_pairing_is_the_simulators_own():
    plain = Scenario(drones=loop_team(5), duration_s=10.0, seed=2)
    scheduled = replace(plain, schedule=TeamSchedule(tdoa_pairing="reference"))
    want = [r for r in simulate(plain).records if isinstance(r, Tdoa)]
    got = [r for r in simulate(scheduled).records if isinstance(r, Tdoa)]
    assert got == want


def test_tdoa_pairs_leave_out_drones_that_do_not_hear():
    hear = np.array([[False, True, False, True, True], [True, False, False, False, False]])
    partner, valid = tdoa_pairs("chain", hear)
    assert valid.tolist() == [[False, False, False, True, True], [False] * 5]
    assert partner[0, 3] == 1 and partner[0, 4] == 3
    partner, valid = tdoa_pairs("reference", hear)
    assert valid.tolist() == [[False, False, False, True, True], [False] * 5]
    assert (partner[0, [3, 4]] == 1).all()


def test_schedules_are_deterministic_and_survive_a_dict_round_trip():
    sc = _team(4, 10.0, tdoa_pairing="nearest", neighbours=1, ranges_per_drone_hz=3.0)
    assert scenario_from_dict(scenario_to_dict(sc)) == sc
    assert scenario_from_dict(scenario_to_dict(Scenario())).schedule is None
    a, b = simulate(sc), simulate(sc)
    assert a.records == b.records
    counts = Counter(type(r).__name__ for r in a.records)
    assert counts["Tdoa"] > 0 and counts["Range"] > 0
