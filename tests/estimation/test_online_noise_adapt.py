"""Online noise adaptation (rfgraph.estimation.online.noise_adapt): opt-in, from the
estimator's own innovations."""

from __future__ import annotations

import dataclasses

import pytest

from rfgraph.config import OnlineParams, SmootherParams
from rfgraph.datasets import misstated, preset, simulate
from rfgraph.estimation.online.estimator import OnlineEstimator
from rfgraph.model import Tdoa, Truth


def _run(records, online: OnlineParams) -> OnlineEstimator:
    est = OnlineEstimator(SmootherParams(), online)
    due = records[0].stamp + 1.0
    for r in records:
        if r.stamp > due:
            est.update()
            due += 1.0
        est.add(r)
    est.finish()
    return est


def test_a_pair_stated_three_times_too_small_is_adapted_and_the_other_kept():
    flight = misstated(simulate(preset("default", duration=120.0, seed=3)), {"tdoa/d0-d1": 1 / 3})
    records = sorted((r for r in flight.records if not isinstance(r, Truth)), key=lambda r: r.stamp)
    est = _run(records, dataclasses.replace(OnlineParams(), adapt_noise=True))
    assert est.noise is not None
    report = est.noise.report()
    assert report["tdoa/d0-d1"]["scale"] == pytest.approx(3.0, rel=0.2)
    assert report["tdoa/d0-d2"]["scale"] == pytest.approx(1.0, abs=0.2)
    late = next(
        r
        for r in records
        if isinstance(r, Tdoa) and r.stamp > 110.0 and {r.receiver_a, r.receiver_b} == {"d0", "d1"}
    )
    assert est.noise.scaled(late).sigma_s == pytest.approx(
        late.sigma_s * report["tdoa/d0-d1"]["scale"]
    )


def test_the_adaptation_is_off_by_default():
    assert OnlineEstimator().noise is None
