"""The known-poses bound with receiver clocks: GTSAM's marginals of the same model agree."""

from __future__ import annotations

import math
from dataclasses import replace

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, L, X

from rfgraph.datasets import preset, simulate
from rfgraph.datasets.clocks import clock_class
from rfgraph.evaluation.clock_crlb import emitter_crlb_known_poses
from rfgraph.factors import (
    clock_offset_factor,
    clock_prior_factor,
    clock_transition_factor,
    tdoa_clock_factor,
)
from rfgraph.factors.clock import clock_densities_m, clock_state_prior_m
from rfgraph.model import SPEED_OF_LIGHT_M_S, Clock, ClockOffset, Tdoa, Truth

KEYFRAME_S = 1.0


def flight(seconds: float = 20.0, emitters: int = 4, **clock):
    spec = clock_class("tcxo", **clock)
    return simulate(preset("default", seed=2, duration=seconds, emitters=emitters, clock=spec))


def gtsam_bound(fl) -> dict[str, np.ndarray]:
    """The same model built from rfgraph's factors, poses pinned at the truth."""
    records = fl.records
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    emitter_ids = sorted(fl.base_p_emitter_m)
    for i, e in enumerate(emitter_ids):
        values.insert(L(i), fl.base_p_emitter_m[e])
    clocks = {r.drone: r for r in records if isinstance(r, Clock)}
    drones = list(fl.drone_ids)
    end = max(r.stamp for r in records)
    n_knots = int(math.floor(end / KEYFRAME_S)) + 1

    def ckey(d: str, k: int) -> int:
        return C(1000 * drones.index(d) + k)

    for d, c in clocks.items():
        mean, sigma = clock_state_prior_m(c)
        for k in range(n_knots):
            values.insert(ckey(d, k), np.zeros(2))
            if k:
                f = clock_transition_factor(
                    ckey(d, k - 1), ckey(d, k), KEYFRAME_S, *clock_densities_m(c)
                )
                graph.add(f)
        graph.add(clock_prior_factor(ckey(d, 0), mean, sigma))

    def reads(d: str | None, t: float):
        if d not in clocks:
            return [], 0.0
        k = min(int(math.floor(t / KEYFRAME_S)), n_knots - 1)
        dt = t - k * KEYFRAME_S
        s1, s2 = clock_densities_m(clocks[d])
        return [(ckey(d, k), dt)], s1**2 * dt + s2**2 * dt**3 / 3

    truth = {}
    for r in records:
        if isinstance(r, Truth) and r.drone is not None:
            truth.setdefault(r.drone, []).append((r.stamp, r.base_p_m))

    def truth_position(d: str, t: float) -> np.ndarray:
        # Truth interpolated linearly, as the bound reads it (the exact path differs by mm)
        stamps = np.array([s for s, _ in truth[d]])
        p = np.array([q for _, q in truth[d]])
        return np.array([np.interp(t, stamps, p[:, i]) for i in range(3)])

    pose_keys: dict[tuple[str, float], int] = {}
    pinned = gtsam.noiseModel.Isotropic.Sigma(6, 1e-7)

    def pose(d: str, t: float) -> int:
        if (d, t) not in pose_keys:
            key = X(len(pose_keys))
            pose_keys[(d, t)] = key
            p = gtsam.Pose3(gtsam.Rot3(), truth_position(d, t))
            values.insert(key, p)
            graph.add(gtsam.PriorFactorPose3(key, p, pinned))
        return pose_keys[(d, t)]

    for r in records:
        if isinstance(r, Tdoa):
            (ra, va), (rb, vb) = reads(r.receiver_a, r.stamp), reads(r.receiver_b, r.stamp)
            sigma = math.sqrt(r.sigma_m**2 + va + vb)
            ka, kb = pose(r.receiver_a, r.stamp), pose(r.receiver_b, r.stamp)
            e = L(emitter_ids.index(r.emitter))
            graph.add(
                tdoa_clock_factor(ka, kb, e, r.range_difference_m, sigma, clock_a=ra, clock_b=rb)
            )
        elif isinstance(r, ClockOffset):
            (rd, vd), (rp, vp) = reads(r.drone, r.stamp), reads(r.peer, r.stamp)
            sigma = math.sqrt((SPEED_OF_LIGHT_M_S * r.sigma_s) ** 2 + vd + vp)
            graph.add(clock_offset_factor(rd, rp, SPEED_OF_LIGHT_M_S * r.offset_s, sigma))
    marg = gtsam.Marginals(graph, values)
    return {e: marg.marginalCovariance(L(i)) for i, e in enumerate(emitter_ids)}


@pytest.mark.parametrize("sync", ["none", "peers"])
def test_the_bound_is_gtsams_marginal_of_the_clock_factors(sync):
    fl = flight(seconds=40.0, sync=sync, reference_drone="d0")
    mine = emitter_crlb_known_poses(fl.records, keyframe_s=KEYFRAME_S)
    theirs = gtsam_bound(fl)
    for e in mine:
        np.testing.assert_allclose(mine[e], theirs[e], rtol=1e-4, atol=1e-9)


def test_clocks_cost_the_emitters_information_and_one_emitter_most():
    fl = flight(seconds=60.0)
    with_clocks = emitter_crlb_known_poses(fl.records)
    shared = emitter_crlb_known_poses(fl.records, clocks=False)
    ratios = [math.sqrt(np.trace(with_clocks[e]) / np.trace(shared[e])) for e in shared]
    assert all(r > 1.0 for r in ratios)
    lone = flight(seconds=60.0, emitters=1)
    (r_one,) = (
        math.sqrt(np.trace(a) / np.trace(b))
        for a, b in zip(
            emitter_crlb_known_poses(lone.records).values(),
            emitter_crlb_known_poses(lone.records, clocks=False).values(),
            strict=True,
        )
    )
    assert r_one > 2 * max(ratios)


def test_without_clock_records_the_bound_is_the_shared_clock_one():
    fl = flight()
    plain = [r for r in fl.records if not isinstance(r, Clock | ClockOffset)]
    a = emitter_crlb_known_poses(plain)
    b = emitter_crlb_known_poses(fl.records, clocks=False)
    for e in a:
        np.testing.assert_array_equal(a[e], b[e])


def test_free_clocks_without_priors_leave_a_gauge_that_spares_the_emitters():
    fl = flight()
    free = [
        replace(r, offset_sigma_s=None, drift_sigma=None) if isinstance(r, Clock) else r
        for r in fl.records
    ]
    bound = emitter_crlb_known_poses(free)
    assert all(np.all(np.isfinite(c)) for c in bound.values())
    prior = emitter_crlb_known_poses(fl.records)
    for e in bound:  # nothing known of the clocks can only loosen the bound
        assert np.trace(bound[e]) >= np.trace(prior[e]) * (1 - 1e-9)


def test_an_emitter_without_tdoa_is_unbounded():
    fl = flight()
    records = [*fl.records, Truth(0.0, (5e3, 0.0, 0.0), emitter="ghost")]
    assert np.all(np.isinf(emitter_crlb_known_poses(records)["ghost"]))


def _sigma(bound: dict[str, np.ndarray]) -> dict[str, float]:
    return {e: math.sqrt(np.trace(c)) for e, c in bound.items()}


def test_exact_states_bound_tighter_than_keyframes_and_looser_than_shared():
    fl = flight(seconds=30.0)
    exact = _sigma(emitter_crlb_known_poses(fl.records))
    keyframes = _sigma(emitter_crlb_known_poses(fl.records, keyframe_s=KEYFRAME_S))
    shared = _sigma(emitter_crlb_known_poses(fl.records, clocks=False))
    for e in shared:  # the keyframe reads' variance, taken as independent, loosens it
        assert shared[e] < exact[e] <= keyframes[e] * (1 + 1e-9)


@pytest.mark.parametrize("known", [False, True])
def test_stiff_clocks_keep_a_finite_bound(known: bool):
    """Zero densities make the transitions 1e13 times the measurements' information: the
    bound must stay finite (an eigenvalue threshold called it a null direction), and with
    the clocks known exactly it is the shared-clock bound."""
    changes = {"offset_density_s_per_sqrt_s": 0.0, "drift_density_per_sqrt_s": 0.0}
    if known:
        changes.update(offset_sigma_s=0.0, drift_sigma=0.0)
    fl = flight(seconds=30.0, **changes)
    stiff = _sigma(emitter_crlb_known_poses(fl.records))
    shared = _sigma(emitter_crlb_known_poses(fl.records, clocks=False))
    for e in shared:
        assert math.isfinite(stiff[e]) and stiff[e] >= shared[e] * (1 - 1e-6)
        if known:
            assert stiff[e] == pytest.approx(shared[e], rel=5e-3)  # "known": 1 mm, 1 mm/s
