"""The team-scale benchmark's code path, on a flight small enough for the suite."""

from __future__ import annotations

import cProfile
import os
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import team_scale  # noqa: E402

from rfgraph.io import open_log  # noqa: E402
from rfgraph.model import Range, Tdoa, Truth  # noqa: E402


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("team_scale")


def test_the_log_is_the_issues_flight(work):
    log, counts = team_scale.team_log(work, 5, 0.5)
    records = list(open_log(log).records())
    assert sum(counts.values()) == len(records)
    ranges = [r for r in records if isinstance(r, Range)]
    assert abs(len(ranges) - 2 * 5 * 30) <= 1  # 2N ranges a second
    assert all(r.peer is not None for r in ranges)
    tdoas = [r for r in records if isinstance(r, Tdoa)]
    emissions = {(t.emitter, t.stamp) for t in tdoas}
    assert len(tdoas) == 4 * len(emissions)  # consecutive drones: N - 1 pairs
    assert {(t.receiver_a, t.receiver_b) for t in tdoas} == {
        (f"d{i}", f"d{i + 1}") for i in range(4)
    }
    assert all(t.drone is None for t in records if isinstance(t, Truth))  # emitters only
    again, _ = team_scale.team_log(work, 5, 0.5)  # written once
    assert again == log


def test_one_path_gives_time_memory_and_stages(work):
    results = team_scale.benchmark([3], 0.25, ["online"], profile=True, work=work)
    (entry,) = results
    run = entry["paths"]["online"]
    assert run["wall_s"] > 0 and run["maxrss_mib"] > 10
    assert run["tree_peak_rss_mib"] >= 0
    stages = [s["stage"] for s in run["stages"]]
    assert stages[0] == "read" and "outputs" in stages
    assert {"p50", "p99", "max"} <= set(run["online"]["update_latency_ms"])
    profile = run["profile"]
    assert profile["by_cumulative"] and profile["by_self"]
    assert profile["memory"]["python_peak_mib"] > 0 and profile["memory"]["top_lines"]
    assert Path(profile["dump"]).is_file()
    text = team_scale.profile_text("online", profile)
    assert "by self time" in text and "Python allocations" in text
    table = team_scale._table(results)
    assert "online" in table.splitlines()[2]


def test_top_functions_rank_by_cumulative_and_self_time(tmp_path):
    prof = cProfile.Profile()
    prof.runcall(sorted, list(range(10000, 0, -1)))
    path = tmp_path / "p.prof"
    prof.dump_stats(str(path))
    top = team_scale.top_functions(path, n=3)
    assert len(top["by_self"]) <= 3
    cumulative = [r["cumulative_s"] for r in top["by_cumulative"]]
    assert cumulative == sorted(cumulative, reverse=True)


def test_tree_memory_counts_this_process():
    assert team_scale._tree_rss_kib(os.getpid()) > 1000
