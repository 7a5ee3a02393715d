"""Smoke tests of benchmarks/factors.py on tiny sizes (a couple of seconds)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import gtsam
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import factors as bench  # noqa: E402


def test_linearisation_table_has_the_baseline_first_and_every_tdoa_form() -> None:
    rows = bench.linearisation_table(n_steps=40, reps=1)
    assert rows[0]["x_cpp_range"] == pytest.approx(1.0)
    names = [r["factor"] for r in rows]
    assert any(n.startswith("tdoa_pseudorange_factors") for n in names)
    assert any(n.startswith("tdoa_factor") for n in names)
    assert all(r["us_per_measurement"] > 0 for r in rows)


def test_both_tdoa_forms_reach_the_same_optimum() -> None:
    a = bench.scaling_series([60, 120], "pseudorange")
    b = bench.scaling_series([60, 120], "python")
    for ra, rb in zip(a["rows"], b["rows"], strict=True):
        assert ra["tdoa_measurements"] == rb["tdoa_measurements"]
        assert ra["final_error"] == pytest.approx(rb["final_error"], rel=1e-3)  # stopping rules
        assert ra["final_error"] < ra["initial_error"]
        assert 0 < ra["seconds_per_linear_solve"] < ra["seconds"]


def test_elimination_baseline_reports_both_graphs() -> None:
    out = bench.elimination_baseline([100, 200], reps=1)
    assert [r["poses"] for r in out["rows"]] == [100, 200]
    for r in out["rows"]:
        for name in (
            "chain_s",
            "chain_with_4_landmarks_s",
            "colamd_ordering_s",
            "landmarks_colamd_given_s",
            "landmarks_nested_dissection_given_s",
        ):
            assert r[name] > 0, name
    assert math.isfinite(out["exponent_landmarks_nested_dissection_given"])


def test_nested_dissection_orders_every_variable_with_the_landmarks_last() -> None:
    gfg = bench._chain(300, 4)
    ordering = bench._nested_dissection(gfg)
    keys = [ordering.at(i) for i in range(ordering.size())]
    assert sorted(keys) == sorted(int(k) for k in gfg.keyVector())
    assert {gtsam.Symbol(k).chr() for k in keys[-4:]} == {ord("l")}
    assert gfg.optimize(ordering).equals(gfg.optimize(), 1e-6)


def test_smoother_series_counts_the_tdoa_it_was_asked_for() -> None:
    out = bench.pipeline_series([320, 480])
    assert [r["tdoa_measurements"] for r in out["rows"]] == [320, 480]
    for r in out["rows"]:
        assert r["status"] == "converged" and r["emitters_ok"] >= 1
        assert 0 < r["final_solve_s"] < r["seconds"]
    assert math.isfinite(out["exponent"]) and math.isfinite(out["exponent_final_solve"])
