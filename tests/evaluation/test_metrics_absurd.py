"""Absurd ground truth (a corrupted log) is left out of the metrics with a warning, never a
LinAlgError or an overflow."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from rfgraph.errors import RecordError
from rfgraph.evaluation.metrics import align_rigid, ate_m, evaluate, truth_tracks, usable_truth
from rfgraph.model import Truth
from rfgraph.results import DroneTrajectory, EmitterEstimate, Result, SolverReport


def _unchecked(stamp: float, base_p_m: tuple, **ids: str) -> Truth:
    """A Truth at any position, past the record's own bounds (which refuse 1e308): what
    metrics must survive when records are built by other code than rfgraph's reader."""
    t = Truth(stamp, (0.0, 0.0, 0.0), **ids)
    object.__setattr__(t, "base_p_m", base_p_m)
    return t


def _truths(bad_x: float) -> list[Truth]:
    rows = [Truth(float(t), (float(t), 2.0 * t, 10.0), drone="d0") for t in range(10)]
    rows[4] = _unchecked(4.0, (bad_x, 8.0, 10.0), drone="d0")
    rows.append(Truth(0.0, (100.0, 50.0, 0.0), emitter="e0"))
    rows.append(_unchecked(0.0, (bad_x, 50.0, 0.0), emitter="e1"))
    return rows


def _result() -> Result:
    t = np.arange(10.0)
    p = np.stack([t, 2.0 * t, np.full(10, 10.0)], axis=1) + 0.1
    drone = DroneTrajectory("d0", "ok", t, p, np.tile([0.0, 0.0, 0.0, 1.0], (10, 1)))
    emitters = {
        e: EmitterEstimate(e, "ok", np.array([101.0, 50.0, 0.0]), np.eye(3)) for e in ("e0", "e1")
    }
    return Result({"d0": drone}, emitters, SolverReport("converged", 1, 1.0, 1.0))


def test_truth_beyond_any_flight_is_not_usable():
    assert usable_truth(Truth(0.0, (1e6, 0.0, 0.0), drone="d0"))
    assert not usable_truth(_unchecked(0.0, (1e308, 0.0, 0.0), drone="d0"))
    assert not usable_truth(_unchecked(0.0, (0.0, -1e8, 0.0), emitter="e0"))


def test_evaluate_leaves_absurd_truth_out_with_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy RuntimeWarning either
        ev = evaluate(_result(), _truths(1e308))
    assert ev["warnings"] == [
        "2 Truth record(s) not finite or beyond 1e+07 m of the base left out of the evaluation"
    ]
    assert set(ev["emitter_error_m"]) == {"e0"}
    assert ev["ate_m"]["d0"] == pytest.approx(0.1 * np.sqrt(3.0))
    assert ev["ate_aligned_m"]["d0"] == pytest.approx(0.0, abs=1e-9)
    drones, emitters = truth_tracks(_truths(1e308))
    assert len(drones["d0"][0]) == 9 and set(emitters) == {"e0"}


def test_evaluate_without_absurd_truth_has_no_warnings_key():
    assert "warnings" not in evaluate(_result(), _truths(4.0))


def test_align_rigid_refuses_points_it_cannot_align():
    good = np.random.default_rng(0).normal(size=(5, 3))
    huge = good.copy()
    huge[2, 0] = 1e308
    with pytest.raises(RecordError, match="spread"):
        align_rigid(huge, good)
    with pytest.raises(RecordError, match="finite"):
        align_rigid(np.full((5, 3), np.nan), good)


def test_ate_ignores_estimate_rows_that_are_not_finite():
    t = np.arange(5.0)
    p = np.stack([t, t, t], axis=1)
    est = p.copy()
    est[1] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert ate_m(t, est, t, p, align=True) == pytest.approx(0.0, abs=1e-9)
