"""The progress bar (only on a terminal) and the grouped solve warnings."""

from __future__ import annotations

import io
import time

from rfgraph.progress import Progress, group_warnings, nees_warning


def test_off_when_the_stream_is_not_a_terminal() -> None:
    out = io.StringIO()
    progress = Progress("batch", stream=out)
    assert not progress.enabled
    progress("solving", 0.5)
    progress("done", 1.0)
    assert out.getvalue() == ""


def test_draws_stages_and_the_online_realtime_factor() -> None:
    out = io.StringIO()
    with Progress("online", span_s=600.0, stream=out, enabled=True) as progress:
        progress("online", 0.0)
        time.sleep(0.05)
        progress("online", 0.5)
    text = out.getvalue()
    assert "online" in text and "x real time" in text and "50%" in text


def test_same_warning_about_several_subjects_is_one_line() -> None:
    lines = [
        "drone d1 has no PosePrior: its start is assumed at the base",
        "3 Tdoa outside odometry span dropped (x2)",
        "drone d2 has no PosePrior: its start is assumed at the base",
        "emitter e4 is in the log's Truth but no measurement names it: not estimated",
        "drone d3 unobservable: nothing ties its trajectory to the base",
    ]
    assert group_warnings(lines) == [
        "drones d1, d2 have no PosePrior: its start is assumed at the base",
        "3 Tdoa outside odometry span dropped (x2)",
        "emitter e4 is in the log's Truth but no measurement names it: not estimated",
        "drone d3 unobservable: nothing ties its trajectory to the base",
    ]
    short = group_warnings(lines, limit=2)
    assert len(short) == 3 and short[-1] == "2 more warnings (all in report.json)"


def test_nees_outside_its_band_is_a_warning() -> None:
    assert nees_warning(None) is None
    assert nees_warning({"mean_nees": 3.0, "nees_bounds_95": (1.1, 5.8)}) is None
    line = nees_warning({"mean_nees": 8.5, "nees_bounds_95": (1.1, 5.8)})
    assert line is not None and "8.50" in line and "overconfident" in line
    assert "conservative" in (nees_warning({"mean_nees": 0.2, "nees_bounds_95": (1.1, 5.8)}) or "")
