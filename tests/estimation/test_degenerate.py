"""Degenerate flights give clear answers (statuses and counted warnings), never exceptions."""

from __future__ import annotations

import dataclasses

import numpy as np
from scenes import cached_run, flight, run

from rfgraph.datasets import loop_team, preset, simulate
from rfgraph.model import Odometry, Range, Tdoa

SHORT = {"duration": 60.0, "seed": 11}


def test_drones_that_never_move_leave_emitters_unobservable(method):
    result = run(method, flight("static", seed=2, duration=40.0).records)
    assert {e.status for e in result.emitters.values()} == {"unobservable"}
    assert all(e.base_p_emitter_m is None and e.reason for e in result.emitters.values())
    assert all(d.status == "ok" for d in result.drones.values())


def test_emitter_heard_by_one_pair_only_gets_a_clear_status(method):
    records = [
        r
        for r in flight("default", **SHORT).records
        if not (isinstance(r, Tdoa) and r.emitter == "e0" and r.receiver_b == "d2")
    ]
    result = run(method, records)
    e0 = result.emitters["e0"]
    assert e0.status in ("ok", "unobservable")
    if e0.status == "ok":
        assert np.all(np.isfinite(e0.base_p_emitter_m))
    assert all(result.emitters[e].status == "ok" for e in ("e1", "e2", "e3"))


def test_coplanar_drones_and_emitters_give_a_clear_answer(method):
    team = loop_team(3, altitudes_m=(30.0, 30.0))
    sc = dataclasses.replace(
        preset("default", duration=60.0, seed=4),
        drones=team,
        emitters=dataclasses.replace(preset("default").emitters, height_m=(30.0, 30.0)),
    )
    result = run(method, simulate(sc).records)
    for est in result.emitters.values():
        assert est.status in ("ok", "unobservable")
        if est.status == "ok":
            assert np.all(np.isfinite(est.covariance_m2))


def test_drone_whose_odometry_stops_mid_flight(method):
    records = [
        r
        for r in flight("default", **SHORT).records
        if not (isinstance(r, Odometry) and r.drone == "d2" and r.stamp > 30.0)
    ]
    result = run(method, records)
    assert result.drones["d2"].stamps_s.max() <= 30.0
    assert any("after the last Odometry" in w for w in result.warnings)
    assert all(e.status == "ok" for e in result.emitters.values())


def test_duplicate_stamps_are_zero_length_increments(method):
    base = flight("default", **SHORT).records
    doubled = []
    for r in base:
        doubled.append(r)
        if isinstance(r, Odometry) and r.drone == "d0":
            doubled.append(r)  # the same stamp again
    result = run(method, doubled)
    reference = cached_run(method, "default", **SHORT)
    assert len(result.drones["d0"].stamps_s) == 2 * len(reference.drones["d0"].stamps_s)
    for e, est in reference.emitters.items():
        tol = 0.5 if method == "batch" else 0.5 * float(np.sqrt(np.trace(est.covariance_m2)))
        assert np.linalg.norm(result.emitters[e].base_p_emitter_m - est.base_p_emitter_m) < tol


def test_peer_range_to_a_drone_without_odometry_is_dropped():
    records = list(flight("default", **SHORT).records)
    records.append(Range(10.0, "d0", 25.0, 0.5, peer="ghost"))
    result = run("batch", sorted(records, key=lambda r: r.stamp))
    assert any("drone ghost has no Odometry" in w for w in result.warnings)
    assert "ghost" not in result.drones
