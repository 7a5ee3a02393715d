"""rfgraph.estimation.placement_clocks: emitters placed jointly with the receivers' clocks,
on simulated flights whose receivers run on their own clocks (TCXO class).

Receivers are at their TRUE positions (tests only, :mod:`clock_scenes`): what is tested is
that unknown, drifting clock offsets do not fool the placement.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from clock_scenes import clock_records, clocked_flight, held_tdoa

from rfgraph.estimation.clock_design import clock_design
from rfgraph.estimation.clock_prior import clock_states_from_records
from rfgraph.estimation.placement import place_emitter
from rfgraph.estimation.placement_clocks import (
    PlacedEmitter,
    place_emitters_with_clocks,
)
from rfgraph.model import SPEED_OF_LIGHT_M_S

BASIN_M = 30.0
"""Close enough for the joint solve to converge from (its basin)."""

SPAN_S = 90.0
"""Flight length of these tests (the benchmark has 60 and 120 s)."""


def _flight(seed: int):
    return clocked_flight(seed, duration_s=SPAN_S)


@functools.cache
def _placed_all(seed: int):
    return _place(_flight(seed))


def _place(flight, t_end_s=None, emitters=None, **kw):
    held, pose_of = held_tdoa(flight, t_end_s, emitters)
    clocks, syncs = clock_records(flight, t_end_s)
    clocked, clock_of = clock_states_from_records(clocks)
    res = place_emitters_with_clocks(held, pose_of, clocked, clock_of, syncs=syncs, **kw)
    return res, held, pose_of


@pytest.mark.parametrize("seed", [0, 3])
def test_four_emitters_land_in_the_basin_where_a_shared_clock_placement_does_not(seed) -> None:
    flight = _flight(seed)
    res, held, pose_of = _placed_all(seed)
    shared_ok = 0
    for e, pl in res.placements.items():
        truth = flight.base_p_emitter_m[e]
        assert pl.reason == "" and pl.position_m is not None, (e, pl.reason)
        err = float(np.linalg.norm(pl.position_m - truth))
        assert err < BASIN_M, (e, err)
        assert err < 5.0 * pl.sigma_m + 1.0  # the sigma is the clocks-marginalised one
        base = place_emitter(held[e], pose_of, force=True)
        shared_ok += base.position_m is not None and np.linalg.norm(base.position_m - truth) < 30
    assert shared_ok <= 1  # the same data placed as if the clock were shared: off or refused


def test_the_clocks_come_back_relative_to_the_reference() -> None:
    flight = _flight(0)
    res, _, _ = _placed_all(0)
    ref = res.reference
    assert ref in res.clocks and set(res.clocks) == set(flight.clocks)
    c = SPEED_OF_LIGHT_M_S
    for d, fit in res.clocks.items():
        t = fit.knots_s[5:-5:7]
        est = np.array([fit.offset_at(s) - res.clocks[ref].offset_at(s) for s in t])
        true = c * (flight.clocks[d].offset_at(t) - flight.clocks[ref].offset_at(t))
        # kilometres of relative offset, recovered to metres (the common mode is not observed)
        assert np.max(np.abs(est - true)) < 10.0, d


def test_one_emitter_without_syncs_is_unplaced_with_the_reason() -> None:
    flight = _flight(0)
    res, _, _ = _place(flight, emitters=("e0",))
    pl = res.placements["e0"]
    assert pl.position_m is None
    assert "receiver clock" in pl.reason
    assert res.clocks == {}


def test_an_unresolvable_emitter_does_not_spoil_the_others() -> None:
    """e0 with 13 measurements of its first seconds beside three emitters heard for 90 s:
    it cannot be placed, the three are placed as well as without it."""
    flight = _flight(3)
    held, pose_of = held_tdoa(flight)
    held["e0"] = held["e0"][:13]
    clocks, _ = clock_records(flight)
    clocked, clock_of = clock_states_from_records(clocks)
    res = place_emitters_with_clocks(held, pose_of, clocked, clock_of)
    assert res.placements["e0"].position_m is None and res.placements["e0"].reason
    for e in ("e1", "e2", "e3"):
        pl = res.placements[e]
        assert pl.position_m is not None, pl.reason
        assert np.linalg.norm(pl.position_m - flight.base_p_emitter_m[e]) < BASIN_M


def test_placed_emitters_inform_the_clocks() -> None:
    """One new emitter beside three placed ones (their measurements pin the clocks): placed,
    where alone it is not."""
    flight = _flight(3)
    held, pose_of = held_tdoa(flight)
    clocks, _ = clock_records(flight)
    clocked, clock_of = clock_states_from_records(clocks)
    placed = {e: PlacedEmitter(flight.base_p_emitter_m[e], held[e]) for e in ("e1", "e2", "e3")}
    res = place_emitters_with_clocks({"e0": held["e0"]}, pose_of, clocked, clock_of, placed=placed)
    pl = res.placements["e0"]
    assert pl.position_m is not None, pl.reason
    assert np.linalg.norm(pl.position_m - flight.base_p_emitter_m["e0"]) < BASIN_M


def test_without_clocks_every_emitter_is_placed_as_by_place_emitter() -> None:
    flight = clocked_flight(1, clock="none", duration_s=60.0)
    held, pose_of = held_tdoa(flight)
    res = place_emitters_with_clocks(held, pose_of, frozenset(), lambda d, t: None)  # type: ignore[arg-type,return-value]
    for e, ms in held.items():
        ref = place_emitter(ms, pose_of)
        pl = res.placements[e]
        assert pl.reason == ref.reason and pl.hypotheses == ref.hypotheses
        assert pl.sigma_m == ref.sigma_m
        assert (pl.position_m is None) == (ref.position_m is None)
        if ref.position_m is not None:
            assert np.array_equal(pl.position_m, ref.position_m)
    assert res.clocks == {}


def test_the_clock_design_interpolates_through_the_rate() -> None:
    """A TDOA row sees +δ_a − δ_b at its stamp: offset plus rate times the time since the
    knot before it; a drone on the base clock has no column."""
    flight = _flight(0)
    clocks, _ = clock_records(flight)
    clocked, clock_of = clock_states_from_records(clocks)
    stamps = np.array([0.0, 3.0, 10.0])
    d = clock_design(stamps, [("d0", "d1"), ("d1", "d0"), ("d0", None)], {"d0", "d1"}, clock_of)
    assert d is not None and d.drones == ("d0", "d1")
    k = int((3.0 - d.knots_s[0]) // (d.knots_s[1] - d.knots_s[0]))
    tau = 3.0 - d.knots_s[k]
    row = d.design[1]
    assert row[d.column("d1", k)] == 1.0 and row[d.column("d1", k) + 1] == pytest.approx(tau)
    assert row[d.column("d0", k)] == -1.0
    assert not d.design[2].any()  # a range carries no clock
    assert clock_design(stamps, [("d2", "d3")] * 3, {"d0"}, clock_of) is None


def test_too_short_a_window_leaves_every_emitter_unplaced_with_a_reason() -> None:
    """30 s after take-off the clocks can still hide every emitter: none is placed (and so
    none is placed wrong), each says why."""
    flight = _flight(0)
    res, _, _ = _place(flight, t_end_s=30.0)
    assert len(res.placements) == 4
    for pl in res.placements.values():
        assert pl.position_m is None and pl.reason
