"""Smoke tests of the speed benchmark's machinery on tiny problems (a few seconds in all)."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import gtsam
import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import handwritten_gtsam  # noqa: E402
import scipy_tdoa  # noqa: E402
import speed  # noqa: E402


@pytest.fixture(scope="module")
def window() -> scipy_tdoa.TdoaWindow:
    return scipy_tdoa.window_problem(drones=3, window_s=2.0, start_s=60.0, seed=3)


def test_fit_exponent_recovers_power_law() -> None:
    x = np.array([1.0, 2.0, 4.0, 8.0])
    assert speed.fit_exponent(x, 3.0 * x**1.5) == pytest.approx(1.5)
    assert speed.fit_exponent(x, np.full(4, 2.0)) == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(speed.fit_exponent([2.0], [1.0]))


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-3, 0.5, 2.5])
def test_log_se3_matches_gtsam(angle: float) -> None:
    rng = np.random.default_rng(int(angle * 1e3))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    pose = gtsam.Pose3(gtsam.Rot3.Rodrigues(angle * axis), rng.normal(size=3) * 5.0)
    ours = scipy_tdoa.log_se3(pose.rotation().matrix()[None], pose.translation()[None])[0]
    np.testing.assert_allclose(ours, gtsam.Pose3.Logmap(pose), atol=1e-9)


def test_window_cost_is_the_graph_error(window: scipy_tdoa.TdoaWindow) -> None:
    graph, values, _ = speed.rfgraph_window_graph(window)
    n = window.t0.shape[0]
    x0 = np.concatenate([np.zeros(6 * n), window.e0.ravel()])
    r0 = scipy_tdoa.residuals(window, x0)
    assert 0.5 * r0 @ r0 == pytest.approx(graph.error(values), rel=1e-9)
    # The same at a perturbed point, through the scipy parametrisation.
    x = x0 + np.random.default_rng(0).normal(0.0, 0.02, x0.size)
    moved = replace(window, e0=x[6 * n :].reshape(-1, 3))
    R, t, _ = scipy_tdoa._poses(window, x)
    moved = replace(moved, R0=R, t0=t)
    g2, v2, _ = speed.rfgraph_window_graph(moved)
    r = scipy_tdoa.residuals(window, x)
    assert 0.5 * r @ r == pytest.approx(g2.error(v2), rel=1e-7)


def test_sparsity_covers_every_nonzero_derivative(window: scipy_tdoa.TdoaWindow) -> None:
    n = window.t0.shape[0]
    x0 = np.concatenate([np.zeros(6 * n), window.e0.ravel()])
    pattern = scipy_tdoa.sparsity(window).toarray() > 0
    r0 = scipy_tdoa.residuals(window, x0)
    rng = np.random.default_rng(1)
    for col in rng.choice(x0.size, 25, replace=False):
        x = x0.copy()
        x[col] += 1e-4
        changed = np.abs(scipy_tdoa.residuals(window, x) - r0) > 1e-12
        assert not np.any(changed & ~pattern[:, col]), f"column {col}"


def test_rfgraph_and_scipy_reach_the_same_cost(window: scipy_tdoa.TdoaWindow) -> None:
    ours = speed.solve_rfgraph_window(window)
    theirs = scipy_tdoa.solve_scipy(window)
    assert ours["initial_cost"] == pytest.approx(theirs.initial_cost, rel=1e-9)
    assert ours["final_cost"] < 0.1 * ours["initial_cost"]
    assert ours["final_cost"] == pytest.approx(theirs.final_cost, rel=1e-3)


def test_trilaterate_in_3d_and_on_a_plane() -> None:
    rng = np.random.default_rng(2)
    e = np.array([3.0, -4.0, 2.0])
    anchors = rng.uniform(-20, 20, (12, 3))
    ranges = np.linalg.norm(anchors - e, axis=1)
    np.testing.assert_allclose(handwritten_gtsam.trilaterate(anchors, ranges, None), e, atol=1e-9)
    anchors[:, 2] = 0.0  # coplanar: only x, y from the ranges, z from the prior
    ranges = np.linalg.norm(anchors - e, axis=1)
    np.testing.assert_allclose(handwritten_gtsam.trilaterate(anchors, ranges, 2.0), e, atol=1e-9)


def test_handwritten_script_reaches_rfgraphs_optimum(tmp_path: Path) -> None:
    from rfgraph.config import AttachParams, SmootherParams
    from rfgraph.estimation.batch import smooth

    log, flight = speed.write_log("ro", tmp_path, "range_only_planar", seed=2, duration=60.0)
    out = handwritten_gtsam.solve(log)
    assert out["final_error"] < out["initial_error"]
    # The same model (a pose per Odometry message): the same optimum. rfgraph's default,
    # sparse keyframes, is a slightly different model: within a fraction of a sigma.
    full_rate = SmootherParams(attach=AttachParams(keyframe_s=0.0))
    same = smooth(list(flight.records), full_rate)
    ours = smooth(list(flight.records))
    for e, truth in flight.base_p_emitter_m.items():
        hand = np.asarray(out["emitters"][e])
        assert np.linalg.norm(hand - truth) < 2.0, e
        assert same.emitters[e].status == ours.emitters[e].status == "ok"
        np.testing.assert_allclose(hand, same.emitters[e].base_p_emitter_m, atol=0.01)
        sigma = np.sqrt(np.max(np.linalg.eigvalsh(ours.emitters[e].covariance_m2)))
        assert np.linalg.norm(hand - ours.emitters[e].base_p_emitter_m) < 0.5 * sigma, e
    handwritten_gtsam.write(out, tmp_path / "hw")
    assert (tmp_path / "hw" / "emitters.json").exists()


def test_child_process_reports_time_and_memory(tmp_path: Path) -> None:
    log, _ = speed.write_log("tiny", tmp_path, "default", seed=1, duration=15.0)
    out = speed.run_child("batch", log)
    assert out["records"] > 0 and out["timing_s"]["wall_s"] > 0
    assert out["maxrss_kib"] >= out["maxrss_before_solve_kib"] > 10_000
    assert out["process_wall_s"] > out["timing_s"]["wall_s"]


def test_run_process_raises_on_failure() -> None:
    run = speed.run_process([sys.executable, "-c", "import sys; sys.exit(3)"])
    assert run.returncode == 3
    with pytest.raises(RuntimeError, match="exit code 3"):
        speed._checked(run, "x")


def test_online_with_clocks_alternates_with_the_shared_clock_flight(tmp_path: Path) -> None:
    cfg = replace(speed.QUICK, online_minutes=0.5)
    res = speed.online_clock(cfg, tmp_path, "tcxo", pairs=1)
    shared = res["shared"]
    assert shared["runs_ok"] == 1 and shared["realtime_factor"] > 1.0
    assert res["runs"]["shared"][0]["clocks"] == {}  # one shared clock: no clocks
    clocked = res["clocks"]
    if clocked["runs_ok"]:  # the online estimator holds clock states
        assert set(res["runs"]["clocks"][0]["clocks"]) == {"d0", "d1", "d2"}
    else:  # before it does: a refusal that says why, not a crash
        assert "clock" in " ".join(clocked["errors"])
    text = speed.clock_lines(res)
    assert "one shared clock: real time" in text
