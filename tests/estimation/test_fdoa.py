"""FDOA (log format v1.2) through the estimators: synthetic flights with known truth."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scenes import flight, run

from rfgraph.config import SmootherParams
from rfgraph.estimation.fdoa_placement import FORMATION, STILL
from rfgraph.evaluation.crlb import crlb, crlb_sigma_m
from rfgraph.graph.assembler import GraphAssembler
from rfgraph.graph.builders.fdoa import NO_VELOCITY
from rfgraph.graph.keys import is_velocity_key
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.model import Fdoa, Odometry, Tdoa

NOISE_FREE = {
    "noise__tdoa_sigma_s": 1e-11,
    "noise__fdoa_sigma_hz": 1e-3,
    "noise__velocity_sigma_m_s": 1e-4,
    "noise__odometry_sigma_position_m": 1e-4,
    "noise__odometry_sigma_rotation_rad": 1e-5,
    "noise__altitude_sigma_m": 1e-3,
    "noise__peer_range_sigma_m": 1e-3,
    "noise__prior_sigma_position_m": 1e-3,
    "noise__prior_sigma_rotation_rad": 1e-4,
}
CW = {"sensors__fdoa": True, "emitters__continuous_wave": 4}  # every emitter FDOA only


@functools.cache
def _run(method, **changes):
    fl = flight("default", **changes)
    return fl, run(method, fl.records)


def _batch(**changes):
    return _run("batch", **changes)


def test_noise_free_fdoa_flight_recovers_the_emitters_exactly(method):
    """Heard only through FDOA (near noise-free): placed without truth, within centimetres."""
    fl, result = _run(method, duration=60.0, seed=3, **NOISE_FREE, **CW)
    for e, est in result.emitters.items():
        assert est.status == "ok", est.reason
        assert np.linalg.norm(est.base_p_emitter_m - fl.base_p_emitter_m[e]) < 0.2


def test_cw_emitters_are_placed_automatically_within_their_covariance():
    fl, result = _batch(duration=60.0, seed=5, **CW)
    for e, est in result.emitters.items():
        assert est.status == "ok", est.reason
        err = est.base_p_emitter_m - fl.base_p_emitter_m[e]
        assert err @ np.linalg.solve(est.covariance_m2, err) < 16.27  # chi2(3) 99.9 %


def test_fdoa_beside_tdoa_tightens_the_bound_and_the_estimate():
    fl = flight("default", duration=60.0, seed=7, sensors__fdoa=True)
    tdoa_only = [r for r in fl.records if not isinstance(r, Fdoa)]
    both, alone = crlb(list(fl.records)), crlb(tdoa_only)
    for e in both:
        assert crlb_sigma_m(both[e]) < 0.95 * crlb_sigma_m(alone[e])
    result = run("batch", fl.records)
    for e, est in result.emitters.items():
        assert est.status == "ok", est.reason
        sigma = np.sqrt(np.trace(est.covariance_m2))
        assert sigma < 1.3 * crlb_sigma_m(both[e])  # FDOA's information is in the answer


def test_batch_and_online_agree_on_a_short_fdoa_flight():
    """TDOA + FDOA emitters and two heard only through FDOA, 60 s: the two estimators differ
    by less than the batch's sigma3d (as tests/estimation/test_flights.py asks of TDOA), and
    report sigmas of the same size."""
    changes = {"duration": 60.0, "seed": 3, "sensors__fdoa": True, "emitters__continuous_wave": 2}
    fl, batch = _run("batch", **changes)
    _, online = _run("online", **changes)
    err_b, err_o = [], []
    for e, b in batch.emitters.items():
        o = online.emitters[e]
        assert b.status == o.status == "ok", (b.reason, o.reason)
        sigma = np.sqrt(np.trace(b.covariance_m2))
        assert np.linalg.norm(b.base_p_emitter_m - o.base_p_emitter_m) < sigma
        assert 0.5 < np.sqrt(np.trace(o.covariance_m2)) / sigma < 2.0
        err_b.append(np.linalg.norm(b.base_p_emitter_m - fl.base_p_emitter_m[e]))
        err_o.append(np.linalg.norm(o.base_p_emitter_m - fl.base_p_emitter_m[e]))
    assert np.sqrt(np.mean(np.square(err_o))) < 1.5 * np.sqrt(np.mean(np.square(err_b))) + 1.0


def test_fdoa_of_a_receiver_without_velocity_is_skipped_with_a_counted_warning():
    fl = flight("default", duration=30.0, seed=2, sensors__fdoa=True)
    records = [
        dataclasses.replace(r, body_v_m_s=None, sigma_velocity_m_s=None)
        if isinstance(r, Odometry) and r.drone == "d2"
        else r
        for r in fl.records
    ]
    n_d2 = sum(isinstance(r, Fdoa) and "d2" in (r.receiver_a, r.receiver_b) for r in records)
    asm = GraphAssembler.for_batch(SmootherParams())
    for r in records:
        asm.add(r)
    assert n_d2 > 0 and asm.warnings[NO_VELOCITY] == n_d2
    result = run("batch", records)
    assert any(
        w.startswith(f"{NO_VELOCITY} (x{n_d2})") or NO_VELOCITY in w for w in result.warnings
    )
    assert set(result.emitters) == set(fl.base_p_emitter_m)


def test_one_velocity_variable_per_odometry_message_is_shared_by_its_fdoa():
    fl = flight("default", duration=20.0, seed=2, sensors__fdoa=True)
    asm = GraphAssembler.for_batch(SmootherParams())
    rows = []
    for r in fl.records:
        out = asm.add(r)
        rows += out.factors
    priors = [m for _, m in rows if m.kind == MeasurementKind.VELOCITY]
    keys = [m.new_variable[0] for m in priors]
    assert len(keys) == len(set(keys)) and all(is_velocity_key(k) for k in keys)
    fdoa = [m for e in asm.emitter_index for m in asm.held_measurements(e) if m.kind == "fdoa"]
    read = [k for m in fdoa for side in m.doppler.velocity_reads for k, _ in side]
    assert set(read) == set(keys)  # every variable read has its prior, and nothing more
    assert len(read) > 2 * len(keys)  # shared: emitters and partners read the same ones


def test_an_fdoa_outlier_is_rejected_and_named_as_fdoa():
    fl = flight("default", duration=60.0, seed=4, sensors__fdoa=True)
    records = list(fl.records)
    bad = [i for i, r in enumerate(records) if isinstance(r, Fdoa)][100:103]
    for i in bad:
        records[i] = dataclasses.replace(records[i], fdoa_hz=records[i].fdoa_hz + 30.0)
    result = run("batch", records)
    fdoa_rejected = {(r.stamp, r.ids["receiver_b"]) for r in result.rejected if r.kind == "fdoa"}
    assert {(records[i].stamp, records[i].receiver_b) for i in bad} <= fdoa_rejected
    assert all(est.status == "ok" for est in result.emitters.values())


def test_a_formation_along_one_line_cannot_place_a_cw_emitter():
    fl = flight("line_formation", duration=60.0, seed=1, **CW)
    assert not any(isinstance(r, Tdoa) for r in fl.records)
    result = run("batch", fl.records)
    for est in result.emitters.values():
        assert est.status == "unobservable"
        assert est.reason == FORMATION


def test_receivers_that_do_not_move_hear_no_doppler():
    fl = flight("static", duration=30.0, seed=1, **CW)
    result = run("batch", fl.records)
    assert {est.reason for est in result.emitters.values()} == {STILL}
