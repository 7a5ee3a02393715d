"""Clock-offset errors and NEES against Truth.clock_offset_s (rfgraph.evaluation.clock_metrics)."""

from __future__ import annotations

import numpy as np
import pytest

from rfgraph.evaluation.clock_metrics import evaluate_clocks
from rfgraph.evaluation.metrics import evaluate
from rfgraph.model import Truth
from rfgraph.results import ClockTrack, DroneTrajectory, Result, SolverReport


def _truth(drone: str, offset, stamps) -> list[Truth]:
    return [
        Truth(stamp=float(s), base_p_m=(0.0, 0.0, 10.0), drone=drone, clock_offset_s=offset(s))
        for s in stamps
    ]


def _track(drone, stamps, offset, sigma, *, rel=None, rel_sigma=None, absolute=True, ref=None):
    n = len(stamps)
    return ClockTrack(
        drone=drone,
        status="ok",
        stamps_s=np.asarray(stamps, dtype=float),
        offset_s=np.asarray(offset, dtype=float),
        drift=np.zeros(n),
        sigma_offset_s=None if sigma is None else np.full(n, sigma),
        sigma_drift=np.full(n, 1e-9),
        reference=ref,
        relative_offset_s=None if rel is None else np.asarray(rel, dtype=float),
        sigma_relative_offset_s=None if rel_sigma is None else np.full(n, rel_sigma),
        absolute=absolute,
    )


def _result(clocks: dict[str, ClockTrack]) -> Result:
    t = np.linspace(0.0, 10.0, 11)
    drones = {
        d: DroneTrajectory(d, "ok", t, np.zeros((11, 3)), np.tile([0, 0, 0, 1.0], (11, 1)))
        for d in ("d0", "d1", "d2")
    }
    return Result(drones, {}, SolverReport("converged", 1, 1.0, 1.0), clocks=clocks)


def quadratic(s: float) -> float:
    return 1e-7 + 3e-8 * s + 1e-10 * s * s


def test_truth_interpolated_to_keyframes_and_outside_span_left_out() -> None:
    truth = _truth("d1", quadratic, np.arange(0.0, 10.01, 0.1))
    stamps = np.array([0.55, 3.33, 7.77, 12.0])  # 12 s: after the truth ends
    est = np.array([quadratic(s) for s in stamps]) + 4e-9
    ev = evaluate_clocks(_result({"d1": _track("d1", stamps, est, 2e-9)}), truth)
    d1 = ev["drones"]["d1"]
    assert d1["keyframes"] == 3 and d1["judged"] == "absolute"
    # linear interpolation of a quadratic sampled at 0.1 s: off by < 1e-10 * 0.05**2 / 2... s
    assert d1["rms_error_s"] == pytest.approx(4e-9, rel=1e-4)
    assert d1["final_nees"] == pytest.approx(4.0, rel=1e-3)
    assert ev["mean_nees"] == pytest.approx(4.0, rel=1e-3)
    lo, hi = ev["nees_bounds_95"]
    assert lo < 1.0 < hi < 5.03  # one value, 1 dof: chi2(1) 97.5 % point 5.02


def test_relative_clocks_judged_against_the_reference_truth() -> None:
    stamps = np.arange(0.0, 10.0, 1.0)
    t1, t2 = (lambda s: 5e-8 + 1e-8 * s), (lambda s: -2e-8 + 4e-9 * s)
    truth = _truth("d1", t1, stamps) + _truth("d2", t2, stamps)
    true_rel = np.array([t1(s) - t2(s) for s in stamps])
    gauge = 1e-6  # the absolute offsets are a gauge's: far off, and not judged
    clocks = {
        "d1": _track(
            "d1",
            stamps,
            true_rel + gauge,
            1e-9,
            rel=true_rel + 1e-9,
            rel_sigma=1e-9,
            absolute=False,
            ref="d2",
        ),  # fmt: skip
        "d2": _track(
            "d2",
            stamps,
            np.full(10, gauge),
            0.0,
            rel=np.zeros(10),
            rel_sigma=0.0,
            absolute=False,
            ref="d2",
        ),  # fmt: skip
    }
    ev = evaluate_clocks(_result(clocks), truth)
    assert set(ev["drones"]) == {"d1"}  # the reference is 0 by definition
    d1 = ev["drones"]["d1"]
    assert d1["judged"] == "relative to d2"
    assert d1["rms_error_s"] == pytest.approx(1e-9) and d1["final_nees"] == pytest.approx(1.0)


def test_a_reference_on_the_base_clock_has_zero_offset() -> None:
    stamps = np.arange(0.0, 10.0, 1.0)
    t1 = lambda s: 3e-8 * s  # noqa: E731
    truth = _truth("d1", t1, stamps)  # d0 keeps the base clock: no ClockTrack, no offset truth
    rel = np.array([t1(s) for s in stamps]) - 2e-9
    clocks = {"d1": _track("d1", stamps, rel, None, rel=rel, rel_sigma=1e-9, absolute=False,
                           ref="d0")}  # fmt: skip
    d1 = evaluate_clocks(_result(clocks), truth)["drones"]["d1"]
    assert d1["final_error_s"] == pytest.approx(-2e-9) and d1["final_nees"] == pytest.approx(4.0)


@pytest.mark.parametrize("scale, inside", [(1.0, True), (0.2, False), (5.0, False)])
def test_the_nees_band_tells_honest_from_wrong_sigmas(scale: float, inside: bool) -> None:
    rng = np.random.default_rng(7)
    stamps = np.arange(0.0, 5.0, 1.0)
    clocks, truth = {}, []
    for i in range(200):
        d = f"c{i}"
        truth += _truth(d, lambda s: 1e-8 * s, stamps)
        est = 1e-8 * stamps + rng.normal(0.0, 3e-9, stamps.size)
        clocks[d] = _track(d, stamps, est, 3e-9 * scale)
    ev = evaluate_clocks(_result(clocks), truth)
    lo, hi = ev["nees_bounds_95"]
    assert (lo <= ev["mean_nees"] <= hi) is inside


def test_no_clock_evaluation_without_clocks_or_without_their_truth() -> None:
    stamps = np.arange(0.0, 5.0, 1.0)
    plain_truth = [Truth(stamp=float(s), base_p_m=(0.0, 0.0, 10.0), drone="d1") for s in stamps]
    with_clock = _result({"d1": _track("d1", stamps, np.zeros(5), 1e-9)})
    assert evaluate_clocks(with_clock, plain_truth) is None
    assert "clocks" not in evaluate(with_clock, plain_truth)
    assert "clocks" not in evaluate(_result({}), _truth("d1", lambda s: 0.0, stamps))
    assert "clocks" in evaluate(with_clock, _truth("d1", lambda s: 0.0, stamps))
