"""The online estimator's parts on their own: reorder buffer, emitter tracks, the
deprecated flush and finish()."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from scenes import flight

from rfgraph.estimation.online import (
    EmitterStatus,
    EmitterTracks,
    OnlineEstimator,
    ReorderBuffer,
)
from rfgraph.estimation.placement import Placement
from rfgraph.model import Odometry, PosePrior, Tdoa, Truth


def _odometry(stamp: float) -> Odometry:
    """The first Odometry of a flight, moved to ``stamp``."""
    first = next(
        r for r in flight("default", duration=5.0, seed=3).records if isinstance(r, Odometry)
    )
    return dataclasses.replace(first, stamp=stamp)


def _rank(r) -> int:
    return 0 if isinstance(r, PosePrior) else 1 if isinstance(r, Odometry) else 2


def test_the_reorder_buffer_releases_in_stamp_order_odometry_first() -> None:
    records = [r for r in flight("default", duration=5.0, seed=3).records[:400]]
    records = [r for r in records if not isinstance(r, Truth)]
    arrival = list(reversed(records))  # worst order: every record late against the newest
    buf = ReorderBuffer(0.5)
    for r in arrival:
        assert buf.push(r)
    due = [r for r in arrival if r.stamp <= records[-1].stamp - 0.5]
    # ties (same stamp, same rank) leave in the order they came
    assert list(buf.due()) == sorted(due, key=lambda r: (r.stamp, _rank(r)))
    assert buf.processed <= records[-1].stamp - 0.5
    rest = list(buf.due(everything=True))
    assert rest and buf.processed == max(r.stamp for r in records)


def test_the_reorder_buffer_refuses_what_comes_after_its_stamp_was_released() -> None:
    buf = ReorderBuffer(0.5)
    tdoa = next(r for r in flight("default", duration=5.0, seed=3).records if isinstance(r, Tdoa))
    assert buf.push(_odometry(10.0))
    list(buf.due(everything=True))
    assert not buf.push(tdoa)  # stamp < 10 s, already processed
    assert buf.push(_odometry(10.0))  # the same stamp is still in time


def _placement(x: float) -> Placement:
    return Placement(np.array([x, 0.0, 0.0]), 2.0, "")


def test_emitter_tracks_keep_the_order_of_confirmation_and_of_placement() -> None:
    tracks = EmitterTracks()
    for e in ("a", "b", "c"):
        tracks[e].measurements.append(e)  # type: ignore[arg-type]
    tracks.confirm("c", _placement(1.0), 5.0, "placed")
    tracks.confirm("a", _placement(2.0), 6.0, "placed")
    assert [t.emitter for t in tracks.confirmed()] == ["c", "a"]
    pl, at = tracks.take_confirmed("a")
    assert at == 6.0 and pl.position_m[0] == 2.0
    tracks.place("a", 7.0, np.eye(3))
    tracks.place("c", 7.0, np.eye(3))
    assert [t.emitter for t in tracks.placed()] == ["a", "c"]
    assert (
        tracks["a"].status is EmitterStatus.PLACED and tracks["b"].status is EmitterStatus.WAITING
    )


def test_retiring_an_emitter_leaves_a_fresh_track() -> None:
    tracks = EmitterTracks()
    tracks["a"].reason = "placed once, waiting for a second attempt to agree"
    t = tracks.place("a", 3.0, np.eye(3))
    t.decisions.append(True)
    t.factor_indices.append((4, (1, 2)))
    t.rechecked_at = 4.0
    old = tracks.retire("a")
    assert old is t
    fresh = tracks["a"]
    assert fresh is not t and fresh.status is EmitterStatus.WAITING
    assert not fresh.decisions and not fresh.factor_indices and not fresh.measurements
    assert fresh.rechecked_at is None and math.isnan(fresh.placed_at)
    assert fresh.covariance_m2 is None and fresh.tried_at == -math.inf
    assert fresh.reason == old.reason  # what the estimates say until it is placed again


def test_update_flush_is_finish_with_a_deprecation_warning() -> None:
    records = sorted(
        (r for r in flight("default", duration=20.0, seed=3).records if not isinstance(r, Truth)),
        key=lambda r: r.stamp,
    )
    a, b = OnlineEstimator(), OnlineEstimator()
    for r in records:
        a.add(r)
        b.add(r)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        final = a.finish()
    with pytest.warns(DeprecationWarning, match="finish"):
        flushed = b.update(flush=True)
    assert final.stamp == flushed.stamp == records[-1].stamp
    for e, s in final.emitters.items():
        assert s.status == flushed.emitters[e].status
        if s.position is not None:
            np.testing.assert_array_equal(s.position, flushed.emitters[e].position)


def test_the_gate_widens_with_the_emitter_covariance_and_forgets_a_retired_emitter() -> None:
    from rfgraph.estimation.online import InnovationGate
    from rfgraph.graph.assembler import Measurement

    receivers = {0: np.zeros(3), 1: np.array([100.0, 0.0, 0.0])}

    def position_of(key: int, lever=None) -> np.ndarray:
        return receivers[key]

    e = np.array([30.0, 40.0, 0.0])
    true_tdoa = np.linalg.norm(e - receivers[0]) - np.linalg.norm(e - receivers[1])
    off = Measurement("tdoa", 1.0, {"emitter": "e"}, (0, 1), "e", true_tdoa + 5.0, 1.0)
    gate = InnovationGate(3.0)
    assert gate.rejects(off, e, np.zeros((3, 3)), position_of)  # 5 sigma off
    assert not gate.rejects(off, e, 100.0 * np.eye(3), position_of)  # a vague emitter
    good = Measurement("tdoa", 2.0, {"emitter": "e"}, (0, 1), "e", true_tdoa, 1.0)
    assert not gate.rejects(good, e, np.zeros((3, 3)), position_of)
    assert [r.stamp for r in gate.rejected] == [1.0]
    assert gate.rejected[0].residual_sigmas == pytest.approx(5.0)
    assert gate.kept([off, good]) == [good]
    gate.forget("e")
    assert not gate.rejected and gate.kept([off, good]) == [off, good]
