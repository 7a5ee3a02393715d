"""The receiver-clock family of the accuracy benchmark (benchmarks/accuracy_clocks.py)."""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import accuracy_clocks as ac  # noqa: E402
import common  # noqa: E402


def _spec(method: str, **changes):
    spec = {
        "preset": "default", "drones": 3, "tdoa_sigma_ns": 3.0, "outlier_fraction": 0.0,
        "duration_s": 40.0, "seed": 1, "replica": 0, "method": method, "clock": "tcxo",
        "drift_sigma": None, "example": False,
    }  # fmt: skip
    spec.update(changes)
    return spec


def test_plan_covers_methods_cases_and_bounds() -> None:
    for quick in (True, False):
        specs = ac.clock_plan("tcxo", quick)
        assert specs == json.loads(json.dumps(specs))
        pickle.dumps(specs)
        assert {s["method"] for s in specs} == {*ac.CLOCK_METHODS, "crlb"}
        assert {ac.case_label(s) for s in specs} == {"tcxo", "tcxo-1ppm"}
        slow = [s for s in specs if s["drift_sigma"] is not None]
        assert {s["drift_sigma"] for s in slow} == {1e-6}
        # each (scenario, seed) has exactly one bound, and every method runs the same flights
        bounds = [ac._flight_key(s) for s in specs if s["method"] == "crlb"]
        assert len(bounds) == len(set(bounds))
        for m in ac.CLOCK_METHODS:
            assert sorted(ac._flight_key(s) for s in specs if s["method"] == m) == sorted(bounds)
    assert len({s["tdoa_sigma_ns"] for s in ac.clock_plan("ocxo", False)}) == 3


def test_strip_clocks_leaves_a_shared_clock_log() -> None:
    from rfgraph.model import Clock, ClockOffset

    flight = ac.clock_flight(_spec("crlb", duration_s=20.0))
    records = list(flight.records)
    assert any(isinstance(r, Clock) for r in records)
    stripped = ac.strip_clocks(records)
    assert not any(isinstance(r, Clock | ClockOffset) for r in stripped)
    assert len(stripped) == len(records) - sum(isinstance(r, Clock | ClockOffset) for r in records)


@pytest.fixture(scope="module")
def tiny_runs():
    specs = [_spec("crlb"), _spec("rfgraph-batch-shared"), _spec("rfgraph-batch")]
    return [common.guarded(ac.run_clock, s) for s in specs]


def test_tiny_runs_bound_baseline_and_clocked(tiny_runs) -> None:
    bound, shared, clocked = tiny_runs
    assert bound["status"] == "ok"
    kp_c, kp_s = bound["known_pose_clock_m"], bound["known_pose_shared_m"]
    assert set(kp_c) == set(kp_s) == set(bound["crlb_shared_m"])
    assert all(kp_c[e] >= kp_s[e] for e in kp_c)  # clocks never help the bound
    if bound["crlb_m"] is not None:  # crlb.py models the clocks
        assert all(bound["crlb_m"][e] >= bound["crlb_shared_m"][e] for e in bound["crlb_m"])
    else:
        assert bound["message"]  # and says why there is no clock-model bound
    # The shared-clock baseline solves (kilometres of clock error become range errors).
    assert shared["status"] in ("ok", "failed") and shared["clocks"] == {}
    errors = [f["error_m"] for f in shared["emitters"].values() if f is not None]
    assert not errors or max(errors) > 10.0
    # Clock-aware: a solve with a clock per free-running drone, or (before the estimators
    # hold clock states) a refusal that names the clocks.
    if clocked["status"] == "error":
        assert "clock" in clocked["message"]
    else:
        assert set(clocked["clocks"]) == {"d0", "d1", "d2"}


def _fake(method, errors, clock_nees=(), seed=1, status="ok", **changes):
    spec = _spec(method, seed=seed, **changes)
    return {
        "spec": spec,
        "status": status,
        "message": "refused: own clocks" if status == "error" else "",
        "time_s": 1.0,
        "emitters": {f"e{i}": {"error_m": v, "nees": 3.0} for i, v in enumerate(errors)},
        "ate_m": {},
        "clocks": {
            f"d{i}": {"status": "ok", "reason": "", "final_nees": v, "rms_error_s": 1e-9}
            for i, v in enumerate(clock_nees)
        },  # fmt: skip
    }


def test_aggregate_efficiency_bounds_nees_and_goals() -> None:
    bound = {"spec": _spec("crlb"), "status": "ok", "message": "",
             "crlb_m": {"e0": 2.0, "e1": 4.0}, "crlb_shared_m": {"e0": 1.0, "e1": 2.0},
             "known_pose_clock_m": {"e0": 1.5}, "known_pose_shared_m": {"e0": 1.0}}  # fmt: skip
    outcomes = [
        bound,
        _fake("rfgraph-batch", [2.0, 4.0], clock_nees=[1.0, 1.2, 0.8]),
        _fake("rfgraph-online", [4.0, 8.0], clock_nees=[30.0, 40.0, 20.0]),
        _fake("rfgraph-batch-shared", [900.0, 2000.0]),
        _fake("rfgraph-online-shared", [], status="error"),
        _fake("rfgraph-batch", [2.0], drift_sigma=1e-6),
        _fake("rfgraph-online", [], status="error", drift_sigma=1e-6),
    ]
    summary = ac.aggregate_clocks(outcomes, "tcxo")
    default = next(s for s in summary["scenarios"] if s["case"] == "tcxo")
    b = default["methods"]["rfgraph-batch"]
    assert b["efficiency"] == pytest.approx(1.0)  # error = clock bound
    assert b["efficiency_vs_shared_crlb"] == pytest.approx(2.0)
    assert b["clock_nees"] == pytest.approx(1.0) and b["clock_nees_values"] == 3
    o = default["methods"]["rfgraph-online"]
    assert o["efficiency"] == pytest.approx(2.0)
    assert default["methods"]["rfgraph-online-shared"]["errors"] == 1
    g = summary["goals"]
    assert g["tcxo, rfgraph-batch: efficiency vs the clock model's CRLB"]["met"] is True
    assert g["tcxo, rfgraph-online: efficiency vs the clock model's CRLB"]["met"] is False
    assert g["tcxo, rfgraph-batch: mean clock-offset NEES (final keyframes)"]["met"] is True
    assert g["tcxo, rfgraph-online: mean clock-offset NEES (final keyframes)"]["met"] is False
    slow = "tcxo 1 ppm rate prior, {}: runs solved (clocks ok or unobservable)"
    assert g[slow.format("rfgraph-batch")]["value"] == 1.0
    assert g[slow.format("rfgraph-online")]["met"] is False
    ratios = summary["bounds"]["tcxo n3-s3ns-40s"]
    assert ratios["full_ratio"] == pytest.approx(2.0) and ratios["known_pose_ratio"] == 1.5
    text = ac.clock_table(summary)
    assert "rfgraph-batch-shared" in text and "refused: own clocks" in text


def test_without_a_clock_model_bound_the_goal_is_open_not_met() -> None:
    bound = {"spec": _spec("crlb"), "status": "ok", "message": "crlb.py does not model clocks",
             "crlb_m": None, "crlb_shared_m": {"e0": 1.0}, "known_pose_clock_m": {},
             "known_pose_shared_m": {}}  # fmt: skip
    summary = ac.aggregate_clocks([bound, _fake("rfgraph-batch", [1.1])], "tcxo")
    g = summary["goals"]
    assert g["tcxo, rfgraph-batch: efficiency vs the clock model's CRLB"]["met"] is None
    assert g["tcxo, rfgraph-batch: efficiency vs the shared-clock CRLB (>= the above)"]["met"]
    assert "crlb.py does not model clocks" in ac.clock_table(summary)
