"""The Doppler benchmark's summary (benchmarks/doppler.py) on hand-made runs."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import doppler  # noqa: E402

EMITTERS = ("e0", "e1", "e2", "e3")


def _mode(error: float, bound: float) -> dict:
    return {
        "error_m": dict.fromkeys(EMITTERS, error),
        "nees": dict.fromkeys(EMITTERS, 3.0),
        "crlb_m": dict.fromkeys(EMITTERS, bound),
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
    goals = s["goals"]
    assert goals["tdoa+fdoa efficiency vs its CRLB"]["met"]
    assert not goals["cw efficiency vs the FDOA-only CRLB"]["met"]
    assert goals["RMSE gain over TDOA-only vs the bound's gain"]["met"]


def test_an_emitter_not_reported_ok_is_counted():
    run = {"seed": 0, "tdoa+fdoa": _mode(1.0, 1.0), "tdoa": _mode(1.0, 1.0), "cw": _mode(1.0, 1.0)}
    run["cw"]["error_m"]["e3"] = math.nan
    assert doppler.summarise([run])["modes"]["cw"]["not_ok"] == 1
