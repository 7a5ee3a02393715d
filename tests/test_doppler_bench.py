"""The Doppler benchmark's summary (benchmarks/doppler.py) on hand-made runs, its paired
bootstrap of the gain, and its --modes/--clock wiring on a short flight."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import doppler  # noqa: E402

EMITTERS = ("e0", "e1", "e2", "e3")
CLOSE = "the bound's gain within the RMSE gain's 95 % interval"
HELPS = "FDOA helps: the RMSE gain's 95 % interval above 0"


def _mode(error: float | list[float], bound: float | list[float]) -> dict:
    err = error if isinstance(error, list) else [error] * len(EMITTERS)
    names = EMITTERS[: len(err)]
    bnd = bound if isinstance(bound, list) else [bound] * len(names)
    return {
        "error_m": dict(zip(names, map(float, err), strict=True)),
        "nees": dict.fromkeys(names, 3.0),
        "crlb_m": dict(zip(names, map(float, bnd), strict=True)),
        "solve_s": 1.0,
    }


def test_efficiency_and_gains_are_ratios_of_rms_figures():
    runs = [
        {"seed": 0, "tdoa+fdoa": _mode(9.0, 9.0), "tdoa": _mode(10.0, 10.0), "cw": _mode(6.0, 3.0)},
        {"seed": 1, "tdoa+fdoa": _mode(9.0, 9.0), "tdoa": _mode(10.0, 10.0), "cw": _mode(6.0, 3.0)},
    ]
    s = doppler.summarise(runs)
    assert s["modes"]["tdoa+fdoa"]["efficiency"] == pytest.approx(1.0)
    assert s["modes"]["cw"]["efficiency"] == pytest.approx(2.0)  # e2, e3 only, 6 / 3
    assert s["per_emitter"]["e0"]["bound_gain"] == pytest.approx(0.1)
    assert s["per_emitter"]["e0"]["rmse_gain"] == pytest.approx(0.1)
    assert s["gain"]["rmse_gain"] == pytest.approx(0.1)
    assert s["gain"]["predicted_rmse_gain"] == pytest.approx(0.1)
    goals = s["goals"]
    assert goals["tdoa+fdoa efficiency vs its CRLB"]["met"]
    assert not goals["cw efficiency vs the FDOA-only CRLB"]["met"]
    assert goals[CLOSE]["met"]
    assert goals[HELPS]["met"]
    assert "| 2 | 8 | 10.0 % [10.0 %, 10.0 %] | 10.0 % [10.0 %, 10.0 %]" in doppler.table(s)


def test_an_emitter_not_reported_ok_is_counted():
    run = {"seed": 0, "tdoa+fdoa": _mode(1.0, 1.0), "tdoa": _mode(1.0, 1.0), "cw": _mode(1.0, 1.0)}
    run["cw"]["error_m"]["e3"] = math.nan
    assert doppler.summarise([run])["modes"]["cw"]["not_ok"] == 1


def _noisy_runs(seeds: int, scale_both: float, rng_seed: int = 1, emitters: int = 4) -> list:
    """Seeds whose emitters share a common-mode error (as the drones' position error makes
    them): TDOA errors of RMS 1 m, TDOA+FDOA errors independent of them at ``scale_both``."""
    rng = np.random.default_rng(rng_seed)
    runs = []
    for seed in range(seeds):
        common_t, common_b = rng.normal(size=2)
        et = np.abs(common_t + 0.3 * rng.normal(size=emitters)).tolist()
        eb = (scale_both * np.abs(common_b + 0.3 * rng.normal(size=emitters))).tolist()
        runs.append({"seed": seed, "tdoa": _mode(et, 1.0), "tdoa+fdoa": _mode(eb, 0.9)})
    return runs


def test_identical_modes_give_a_gain_of_0_inside_its_interval():
    runs = _noisy_runs(30, 1.0)
    for run in runs:
        run["tdoa+fdoa"] = run["tdoa"]
    g = doppler.paired_gain(runs)
    assert g["rmse_gain"] == pytest.approx(0.0, abs=1e-12)
    lo, hi = g["rmse_gain_ci95"]
    assert lo <= 0.0 <= hi
    assert hi - lo < 1e-9  # paired: the same seeds drawn in both modes, every resample 0


def test_a_known_gain_is_recovered_within_its_interval():
    runs = _noisy_runs(400, 0.9)  # the true RMSE gain 10 %, the bounds' 10 %
    g = doppler.paired_gain(runs)
    lo, hi = g["rmse_gain_ci95"]
    assert lo < 0.1 < hi
    assert lo > 0.0  # and 400 seeds tell it from no gain
    assert g["rmse_gain"] == pytest.approx(0.1, abs=0.05)
    assert g["bound_gain"] == pytest.approx(0.1)
    assert g["bound_in_interval"]
    s = doppler.summarise(runs)
    assert s["goals"][CLOSE]["met"] and s["goals"][HELPS]["met"]


def test_the_bound_outside_the_interval_is_not_close():
    runs = _noisy_runs(100, 1.0)
    for run in runs:  # the same errors, the bound 10 % lower: RMSE gain 0 in every resample
        run["tdoa+fdoa"]["error_m"] = dict(run["tdoa"]["error_m"])
    s = doppler.summarise(runs)
    assert not s["gain"]["bound_in_interval"]
    assert not s["goals"][CLOSE]["met"]
    assert not s["goals"][HELPS]["met"]


def test_no_emitter_located_in_both_modes_gives_no_gain():
    run = {"seed": 0, "tdoa+fdoa": _mode(math.nan, 1.0), "tdoa": _mode(1.0, 1.0)}
    s = doppler.summarise([run])
    assert s["gain"] == {"seeds": 0, "emitter_runs": 0}
    assert CLOSE not in s["goals"]
    assert "tdoa+fdoa" in doppler.table(s)


def test_the_bootstrap_resamples_whole_seeds():
    # Four copies of one error per seed carry no more information than one: resampling
    # seeds gives the same interval; resampling emitter-runs would halve its width.
    one = _noisy_runs(50, 0.9, emitters=1)
    four = []
    for run in one:
        copy = {"seed": run["seed"]}
        for m in ("tdoa", "tdoa+fdoa"):
            copy[m] = _mode(run[m]["error_m"]["e0"], run[m]["crlb_m"]["e0"])
        four.append(copy)
    g1, g4 = doppler.paired_gain(one), doppler.paired_gain(four)
    assert g4["emitter_runs"] == 4 * g1["emitter_runs"]
    assert g4["rmse_gain_ci95"] == pytest.approx(g1["rmse_gain_ci95"], rel=1e-9)


def test_merge_joins_a_seeds_modes_and_refuses_other_clocks():
    a = {"seed": 3, "tdoa": _mode(1.0, 1.0)}
    b = {"seed": 3, "cw": _mode(2.0, 1.0)}
    (run,) = doppler.merge_runs([a, b])
    assert set(run) == {"seed", "clock", "tdoa", "cw"} and run["clock"] == "none"
    with pytest.raises(SystemExit):
        doppler.merge_runs([a, {**b, "clock": "tcxo"}])
    with pytest.raises(SystemExit):
        doppler.merge_runs([a, {**b, "keyframe_s": 0.25}])


def test_clock_and_modes_options_reach_the_flight(tmp_path):
    # A 15 s flight: too short to place the emitters, long enough to see the clocks wired.
    argv = ["--seeds", "1", "--first-seed", "3", "--duration", "15", "--clock", "tcxo",
            "--modes", "tdoa,tdoa+fdoa", "--no-plot", "--bootstrap", "10",
            "--out", str(tmp_path)]  # fmt: skip
    assert doppler.main(argv) == 0
    data = json.loads((tmp_path / "doppler_tcxo.json").read_text())
    (run,) = data["runs"]
    assert run["clock"] == "tcxo" and data["summary"]["clock"] == "tcxo"
    assert "tcxo: tdoa+fdoa efficiency vs its CRLB" in data["summary"]["goals"]
    assert set(run) == {"seed", "clock", "tdoa", "tdoa+fdoa"}  # no cw
    for mode in ("tdoa", "tdoa+fdoa"):  # the batch estimated the clocks
        assert set(run[mode]["clocks"]) == {"d0", "d1", "d2"}
    assert (tmp_path / "doppler_tcxo.md").exists()
    assert not (tmp_path / "doppler.json").exists()
    shared = doppler.run_seed(3, 15.0, ("tdoa",), "none")
    assert "clocks" not in shared["tdoa"]
