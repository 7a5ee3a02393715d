"""Finite but absurd input never gives a traceback from the estimators: a clear result or
the project's own EstimationError (one line from the CLI)."""

from __future__ import annotations

import dataclasses

import pytest
from scenes import flight, run

from rfgraph.errors import EstimationError
from rfgraph.estimation.online import stamp_scale_warning
from rfgraph.model import MAX_ABS_ALTITUDE_M, MAX_RANGE_M, Altitude, Odometry, Range


def _one_replaced(kind, change, name="default", **sc):
    out, done = [], False
    for r in flight(name, **sc).records:
        if not done and isinstance(r, kind) and r.stamp > 5.0:
            r, done = change(r), True
        out.append(r)
    return out


@pytest.mark.parametrize(
    "kind, change",
    [
        # the largest values a record admits (the reader skips anything beyond): still absurd
        (Range, lambda r: dataclasses.replace(r, range_m=MAX_RANGE_M)),
        (Altitude, lambda r: dataclasses.replace(r, altitude_m=MAX_ABS_ALTITUDE_M)),
    ],
    ids=["range", "altitude"],
)
def test_one_absurd_value_is_a_result_or_an_estimation_error(method, kind, change):
    records = _one_replaced(kind, change, duration=20.0, seed=1)
    try:
        result = run(method, records)
    except EstimationError as exc:
        assert "\n" not in str(exc)
        return
    assert set(result.emitters) == {"e0", "e1", "e2", "e3"}


def test_stamps_in_nanoseconds_are_warned_of_and_do_not_traceback(method):
    records = [
        dataclasses.replace(r, stamp=r.stamp * 1e9)
        for r in flight("default", duration=40.0, seed=1).records
    ]
    hint = stamp_scale_warning(records)
    assert "nanoseconds" in hint
    try:
        result = run(method, records)
    except EstimationError as exc:
        assert "nanoseconds" in str(exc) and "\n" not in str(exc)
        return
    if method == "online":
        assert hint in result.warnings


def test_stamps_in_seconds_are_not_warned_of():
    assert (
        stamp_scale_warning(
            [r for r in flight("default", duration=20.0, seed=1).records if isinstance(r, Odometry)]
        )
        == ""
    )
