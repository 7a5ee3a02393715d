"""Smoke test of the accuracy benchmark's machinery (benchmarks/accuracy.py) on tiny runs."""

from __future__ import annotations

import io
import json
import math
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

from rfgraph.errors import ConfigError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import accuracy  # noqa: E402
import common  # noqa: E402


def _tiny(method: str, **changes):
    spec = accuracy._spec(3, 3.0, 0.0, 40.0, 0, method)
    spec.update(changes)
    return spec


@pytest.fixture(scope="module")
def tiny_outcomes():
    """A crlb, a batch and a two-step run of one 40 s flight, plus a 5%-outlier batch run."""
    specs = [
        _tiny("crlb"),
        _tiny("rfgraph-batch"),
        _tiny("seed-two-step", example=True),
        _tiny("rfgraph-batch", outlier_fraction=0.05),
    ]
    return [accuracy.run(s) for s in specs]


def test_plan_is_a_flat_picklable_list_covering_the_ranges() -> None:
    for quick in (True, False):
        specs = accuracy.plan(quick)
        assert specs == json.loads(json.dumps(specs))  # plain data, cluster-ready
        pickle.dumps(specs)
        methods = {s["method"] for s in specs}
        assert methods == {*accuracy.METHODS, "crlb"}
        sigmas = {s["tdoa_sigma_ns"] for s in specs}
        assert min(sigmas) == 1.0 and max(sigmas) == 30.0
        teams = {s["drones"] for s in specs}
        assert min(teams) == 3 and max(teams) == 6
        assert 0.05 in {s["outlier_fraction"] for s in specs}
        # one bound per (team, sigma, seed), always of the clean flight
        bounds = [s for s in specs if s["method"] == "crlb"]
        assert all(s["outlier_fraction"] == 0.0 for s in bounds)
        keys = [(s["drones"], s["tdoa_sigma_ns"], s["seed"]) for s in bounds]
        assert len(keys) == len(set(keys))
        runs = [s for s in specs if s["method"] in accuracy.METHODS]
        assert all((s["drones"], s["tdoa_sigma_ns"], s["seed"]) in set(keys) for s in runs)
    assert max(s["outlier_fraction"] for s in accuracy.plan(False)) == 0.10


def test_every_clean_flight_has_its_own_noise() -> None:
    # The pooled NEES band assumes independent emitters: no two clean scenarios (nor two
    # replicas of one) may share a simulator seed; a late-arrival scenario shares its clean
    # flight's (it is judged against that flight's CRLB).
    specs = [s for s in accuracy.plan(False) if s["method"] == "rfgraph-batch"]
    clean = [s for s in specs if s["outlier_fraction"] == 0.0]
    assert len({s["seed"] for s in clean}) == len(clean)
    by_flight = {(s["drones"], s["tdoa_sigma_ns"], s["replica"]): s["seed"] for s in clean}
    for s in specs:
        assert by_flight[(s["drones"], s["tdoa_sigma_ns"], s["replica"])] == s["seed"]
    assert accuracy.plan(False) == accuracy.plan(False)  # reproducible


def test_select_keeps_the_bounds_and_carries_the_config() -> None:
    specs = accuracy.plan(True)
    chosen = accuracy.select(specs, "rfgraph-online", {"online": {"settle_s": 30.0}})
    assert {s["method"] for s in chosen} == {"rfgraph-online", "crlb"}
    assert len(chosen) == sum(s["method"] in ("rfgraph-online", "crlb") for s in specs)
    assert all(s["config"] == {"online": {"settle_s": 30.0}} for s in chosen)
    with pytest.raises(ValueError, match="unknown method"):
        accuracy.select(specs, "rfgraph-batch,kalman", {})


def test_a_run_uses_its_config() -> None:
    plain = accuracy.run(_tiny("rfgraph-batch"))
    no_cov = accuracy.run(_tiny("rfgraph-batch", config={"covariances": False}))
    assert all(e["nees"] is not None for e in plain["emitters"].values() if e)
    assert all(e["nees"] is None for e in no_cov["emitters"].values() if e)
    with pytest.raises(ConfigError, match="lag_s"):
        accuracy.run(_tiny("rfgraph-online", config={"online": {"lag_s": -1.0}}))


def test_a_bad_config_stops_the_benchmark_in_one_line(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[online]\nlag_s = -1.0\n")
    with pytest.raises(SystemExit) as stop:
        accuracy.main(["--quick", "-o", str(tmp_path), "--config", str(bad)])
    assert stop.value.code == 2
    assert "lag_s must be positive" in capsys.readouterr().err


def test_runs_report_figures(tiny_outcomes) -> None:
    bound, batch, twostep, dirty = tiny_outcomes
    assert all(o["status"] == "ok" for o in tiny_outcomes), [
        o.get("message") for o in tiny_outcomes
    ]
    assert set(bound["crlb_m"]) == {"e0", "e1", "e2", "e3"}
    assert all(v > 0 for v in bound["crlb_m"].values())
    for o in (batch, twostep):
        assert set(o["emitters"]) == set(bound["crlb_m"])
        assert o["time_s"] > 0
        assert set(o["ate_m"]) == {"d0", "d1", "d2"}
    assert "tracks" in twostep and "tracks" not in batch
    assert dirty["rejection"]["corrupted"] > 0
    assert batch["rejection"]["corrupted"] == 0
    assert twostep["rejection"]["corrupted_rejected"] == 0  # the baseline rejects nothing


def test_a_bad_run_is_a_status_not_a_crash() -> None:
    out = list(common.run_all(accuracy.run, [_tiny("no-such-method"), _tiny("crlb")], workers=1))
    assert [o["status"] for o in out] == ["error", "ok"]
    assert "no-such-method" in out[0]["message"]


def test_process_pool_keeps_going_after_errors() -> None:
    specs = [_tiny("bogus-a"), _tiny("bogus-b")]
    stream = io.StringIO()
    progress = common.Progress(len(specs), stream=stream)
    out = list(common.run_all(accuracy.run, specs, workers=2, progress=progress))
    assert sorted(o["spec"]["method"] for o in out) == ["bogus-a", "bogus-b"]
    assert all(o["status"] == "error" for o in out)
    lines = stream.getvalue().splitlines()
    assert lines[-1].startswith("[2/2 runs] 0 left, 2 failed")


def test_rejection_counts_match_on_ids() -> None:
    from rfgraph.datasets import preset, simulate
    from rfgraph.model import Tdoa
    from rfgraph.results import RejectedMeasurement, Result, SolverReport

    flight = simulate(preset("default", duration=20.0, seed=1, outlier_fraction=0.1))
    late = {a.index for a in flight.late_arrivals}
    bad = flight.records[min(late)]
    good = next(r for i, r in enumerate(flight.records) if isinstance(r, Tdoa) and i not in late)
    rejected = [RejectedMeasurement("tdoa", r.stamp, accuracy.vars_of(r), 9.0) for r in (bad, good)]
    result = Result({}, {}, SolverReport("converged", 1, 1.0, 1.0), rejected=rejected)
    counts = accuracy.rejection_counts(flight, result)
    n_tdoa = sum(isinstance(r, Tdoa) for r in flight.records)
    assert counts == {
        "corrupted": len(late),
        "clean": n_tdoa - len(late),
        "corrupted_rejected": 1,
        "clean_rejected": 1,
    }


def _fake(method, seed, errors, outliers=0.0, sigma=3.0):
    spec = accuracy._spec(3, sigma, outliers, 60.0, seed, method)
    if method == "crlb":
        return {"spec": spec, "status": "ok", "time_s": 1.0, "crlb_m": errors}
    return {
        "spec": spec,
        "status": "ok",
        "time_s": 2.0,
        "emitters": {
            e: None if v is None else {"error_m": v, "nees": 3.0} for e, v in errors.items()
        },
        "ate_m": {"d0": 1.0, "d1": 3.0},
        "rejection": {"corrupted": 10, "clean": 90, "corrupted_rejected": 9, "clean_rejected": 1},
    }


def test_aggregate_computes_efficiency_against_the_bound() -> None:
    outcomes = [
        _fake("crlb", 0, {"e0": 2.0, "e1": 4.0}),
        _fake("crlb", 1, {"e0": 1.0, "e1": 1.0}),
        _fake("rfgraph-batch", 0, {"e0": 2.0, "e1": 8.0}),
        _fake("rfgraph-batch", 1, {"e0": 1.0, "e1": None}),
        _fake("rfgraph-batch", 0, {"e0": 100.0, "e1": 100.0}, outliers=0.05),
        {
            "spec": accuracy._spec(3, 3.0, 0.0, 60.0, 2, "rfgraph-online"),
            "status": "error",
            "message": "boom",
            "time_s": 0.1,
        },  # fmt: skip
    ]
    summary = accuracy.aggregate(outcomes)
    batch = summary["methods"]["rfgraph-batch"]
    ratios = np.array([1.0, 2.0, 1.0])
    assert batch["efficiency"] == pytest.approx(math.sqrt(np.mean(ratios**2)))
    assert batch["emitter_rmse_m"] == pytest.approx(math.sqrt(np.mean(np.square([2.0, 8.0, 1.0]))))
    assert batch["crlb_m"] == pytest.approx(math.sqrt(np.mean(np.square([2.0, 4.0, 1.0]))))
    assert batch["located_fraction"] == pytest.approx(3 / 4)
    assert batch["ate_m"] == pytest.approx(math.sqrt(5.0))
    assert batch["runs"] == 2  # the outlier run is not in "methods"
    assert summary["methods"]["rfgraph-online"]["failed_runs"] == 1
    dirty = next(s for s in summary["scenarios"] if s["outlier_fraction"] == 0.05)
    fig = dirty["methods"]["rfgraph-batch"]
    assert fig["efficiency"] == pytest.approx(math.sqrt((50.0**2 + 25.0**2) / 2))
    assert fig["corrupted_rejected"] == pytest.approx(0.9)
    assert fig["clean_rejected"] == pytest.approx(1 / 90)
    goals = summary["goals"]
    assert goals["rfgraph-batch, 5% late arrivals: corrupted TDOA rejected"]["met"] is True
    assert goals["rfgraph-batch, 5% late arrivals: efficiency vs clean CRLB"]["met"] is False
    assert [f["status"] for f in summary["failures"]] == ["error"]
    assert "rfgraph-batch" in accuracy.table(summary)


def test_nees_goal_is_the_chi_square_band_of_the_mean() -> None:
    from rfgraph.evaluation.metrics import nees_bounds

    def runs(nees: float) -> list[dict]:
        out = [_fake("rfgraph-batch", s, {"e0": 1.0, "e1": 2.0, "e2": None}) for s in range(4)]
        for o in out:
            for fig in o["emitters"].values():
                if fig:
                    fig["nees"] = nees
        return out

    name = "rfgraph-batch mean emitter NEES, sigma <= 10 ns, no outliers"
    honest = accuracy.goals(runs(3.0), {})[name]
    assert honest["value"] == pytest.approx(3.0) and honest["met"] is True
    assert honest["target"] == pytest.approx(list(nees_bounds(8)))  # 8 located emitters
    overconfident = accuracy.goals(runs(9.0), {})[name]
    assert overconfident["met"] is False
    assert "in [" in accuracy.table(accuracy.aggregate(runs(9.0)))


def test_outputs_from_real_runs(tiny_outcomes, tmp_path: Path) -> None:
    summary = accuracy.aggregate(tiny_outcomes)
    batch = summary["methods"]["rfgraph-batch"]
    assert batch["efficiency"] is not None and batch["efficiency"] > 0
    assert summary["runs"] == len(tiny_outcomes)
    path = common.write_json(tmp_path / "accuracy.json", summary)
    data = json.loads(path.read_text())
    assert set(data) >= {"runs", "methods", "scenarios"}
    assert set(data["methods"]["seed-two-step"]) >= {
        "emitter_rmse_m", "crlb_m", "efficiency", "ate_m", "nees", "time_s"
    }  # fmt: skip
    written = accuracy.plot_all(summary, tiny_outcomes, tmp_path)
    names = {p.name for p in written}
    assert {"error_cdf.png", "example_flight.png"} <= names  # one sigma: no sigma plot
    assert all(p.stat().st_size > 1000 for p in written)


def test_git_state_names_the_commit() -> None:
    state = accuracy.git_state()
    assert set(state) == {"commit", "modified"}
    assert all(not m.startswith(" ") and Path(m).name for m in state["modified"])


def test_degenerate_plan_covers_every_family_batch_and_online() -> None:
    specs = accuracy.degenerate_plan(quick=True)
    assert specs == json.loads(json.dumps(specs))
    assert {s["preset"] for s in specs} == set(accuracy.DEGENERATE)
    assert {s["method"] for s in specs} == set(accuracy.DEGENERATE_METHODS)
    assert {s["drones"] for s in specs if s["preset"] == "one_pair"} == {2}
    assert len(accuracy.degenerate_plan(seeds=3)) == 3 * len(specs) // 2


def test_degenerate_summary_counts_confident_wrong_emitters() -> None:
    def outcome(preset: str, figs: dict) -> dict:
        spec = {**accuracy._spec(3, 3.0, 0.0, 60.0, 0, "rfgraph-batch"), "preset": preset}
        return {"spec": spec, "status": "ok", "emitters": figs}

    honest = {"e0": {"error_m": 2.0, "nees": 1.5}, "e1": None}
    wrong = {"e0": {"error_m": 446.0, "nees": 22510.0}}
    summary = accuracy.summarise_degenerate([outcome("static", honest)])
    (row,) = summary["rows"]
    assert (row["ok"], row["unobservable"], row["confident_wrong"]) == (1, 1, 0)
    assert summary["goal"]["met"] is True
    summary = accuracy.summarise_degenerate([outcome("static", honest), outcome("coplanar", wrong)])
    assert summary["goal"]["met"] is False
    assert "NO" in accuracy.degenerate_table(summary)


def test_a_tiny_degenerate_run(tmp_path: Path) -> None:
    """One short static flight, batch: the issue's confident e3 is unobservable now."""
    spec = {**accuracy._spec(3, 3.0, 0.0, 60.0, 0, "rfgraph-batch"), "preset": "static"}
    outcome = accuracy.run(spec)
    assert outcome["status"] == "ok"
    summary = accuracy.summarise_degenerate([outcome])
    assert summary["goal"]["met"] is True
    assert summary["rows"][0]["emitters"] == 4
    path = accuracy.plot_degenerate(summary, [outcome], tmp_path / "degenerate_nees.png")
    assert path.stat().st_size > 1000
