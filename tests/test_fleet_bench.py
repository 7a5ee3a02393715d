"""Smoke test of the fleet benchmark's pieces (benchmarks/fleet.py) without solving flights."""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import fleet  # noqa: E402


def test_study_estimate_shares_the_flights_and_adds_the_serial_overhead():
    hours = fleet.study_estimate(3.6, 0.0036, (1, 10))
    assert hours["1"] == pytest.approx(10_000 * (3.6 + 0.0036) / 3600)
    assert hours["10"] == pytest.approx(10_000 * (0.36 + 0.0036) / 3600)


def test_task_overhead_counts_every_task():
    with ThreadPoolExecutor(2) as executor:
        figures = fleet.task_overhead(executor, 20)
    assert figures["tasks"] == 20
    assert 0 < figures["amortised_s"] and 0 < figures["latency_s"]


def test_plot_draws_the_walls_and_the_task_times(tmp_path):
    run = {"wall_s": 10.0, "task_s": [2.0, 3.0], "cpu_s": [1.9, 2.8], "solve_s": [1.0, 1.5]}
    summary = {
        "flights": 2,
        "load_before": [0.1, 0.2, 0.3],
        "runs": {"local-1": run, "local-2": {**run, "wall_s": 5.5}},
    }
    path = fleet.plot(summary, tmp_path / "fleet.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
