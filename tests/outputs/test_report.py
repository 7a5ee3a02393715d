"""Output files of a solve: CSV/TUM, report.json and the summary table (the Foxglove MCAP:
test_foxglove.py)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from rfgraph.evaluation.metrics import evaluate
from rfgraph.model import Truth
from rfgraph.outputs.report import (
    EMITTER_HEADER,
    TRAJECTORY_HEADER,
    link_key,
    summary_table,
    write_outputs,
)
from rfgraph.results import (
    DroneTrajectory,
    EmitterEstimate,
    RejectedMeasurement,
    Result,
    SolverReport,
)

N_POSES = {"d1": 40, "d2": 25, "d3": 10}
COV_E1 = np.array([[4.0, 1.5, 0.2], [1.5, 1.0, 0.1], [0.2, 0.1, 2.0]])


def make_scene(seed: int = 0) -> tuple[Result, list[Truth]]:
    """Three drones (d3 unobservable), emitters e1, e2 ok and e3 unobservable, with truth."""
    rng = np.random.default_rng(seed)
    drones: dict[str, DroneTrajectory] = {}
    truths: list[Truth] = []
    for k, (drone, n) in enumerate(N_POSES.items()):
        t = np.linspace(1.0, 21.0, n)
        ang = 0.3 * t + k
        p = np.stack([20 * np.cos(ang) + 30 * k, 20 * np.sin(ang), 10.0 + k + 0 * t], axis=1)
        q = np.stack([0 * t, 0 * t, np.sin(ang / 2), np.cos(ang / 2)], axis=1)
        truths += [
            Truth(stamp=float(s), base_p_m=tuple(x), drone=drone, base_q_xyzw=tuple(qq))
            for s, x, qq in zip(t, p, q, strict=True)
        ]
        status = "unobservable" if drone == "d3" else "ok"
        est = p + rng.normal(0.0, 0.2, p.shape) + [1.0, 0.0, 0.0]
        drones[drone] = DroneTrajectory(drone, status, t, est, q, np.full((n, 3), 0.2))
    truth_e = {"e1": (10.0, 50.0, 2.0), "e2": (60.0, -20.0, 5.0), "e3": (-40.0, -10.0, 0.0)}
    truths += [Truth(stamp=0.0, base_p_m=p, emitter=e) for e, p in truth_e.items()]
    emitters = {
        "e1": EmitterEstimate("e1", "ok", np.array([11.0, 50.5, 1.7]), COV_E1),
        "e2": EmitterEstimate("e2", "ok", np.array([59.6, -18.8, 5.1]), np.diag([0.5, 2.0, 1.0])),
        "e3": EmitterEstimate("e3", "unobservable", reason="heard by one drone only"),
    }
    tdoa_21 = {"emitter": "e1", "receiver_a": "d2", "receiver_b": "d1"}
    tdoa_12 = {"emitter": "e1", "receiver_a": "d1", "receiver_b": "d2"}
    rejected = [
        RejectedMeasurement("tdoa", 3.0, tdoa_21, 7.5),
        RejectedMeasurement("tdoa", 4.0, tdoa_12, 6.1),
        RejectedMeasurement("range", 5.0, {"drone": "d1", "emitter": "e3"}, 9.0),
        RejectedMeasurement("peer_range", 6.0, {"drone": "d2", "peer": "d1"}, 5.5),
    ]
    result = Result(
        drones,
        emitters,
        SolverReport("converged", 12, 1e4, 3.2, "relative decrease below tolerance"),
        warnings=["3 Tdoa outside odometry span dropped"],
        rejected=rejected,
        timing_s={"build_s": 0.25, "solve_s": 0.5},
    )
    return result, truths


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Result, dict[str, Path]]:
    result, truths = make_scene()
    paths = write_outputs(
        result,
        tmp_path_factory.mktemp("out") / "nested" / "dir",
        truths=truths,
        log_summary={"messages": 1234, "skipped": {"foo.Bar": 2}},
        crlb_m={"e1": 0.8},
        extra={"online": {"updates": 7}, "timing": {"online_s": 1.0}},
        log_warnings=["2 messages with unknown schema skipped"],
    )
    return result, paths


def _strict_json(path: Path) -> dict:
    def refuse(name: str) -> None:
        raise AssertionError(f"non-strict JSON constant {name} in {path}")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_write_outputs_returns_every_file(outputs: tuple[Result, dict[str, Path]]) -> None:
    _, paths = outputs
    assert set(paths) == {
        "trajectories.csv",
        "trajectory_d1.tum",
        "trajectory_d2.tum",
        "emitters.csv",
        "report.json",
        "estimate.mcap",
        "top_view.png",
        "errors_over_time.png",
    }
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths.values())
    assert len({p.parent for p in paths.values()}) == 1


def test_trajectories_csv_header_and_rows(outputs: tuple[Result, dict[str, Path]]) -> None:
    result, paths = outputs
    with paths["trajectories.csv"].open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == list(TRAJECTORY_HEADER)
    assert tuple(rows[0]) == ("drone", "stamp", "x", "y", "z", "qx", "qy", "qz", "qw")
    body = rows[1:]
    assert len(body) == N_POSES["d1"] + N_POSES["d2"]  # d3 unobservable: omitted
    assert {r[0] for r in body} == {"d1", "d2"}
    d2 = np.array([[float(v) for v in r[1:]] for r in body if r[0] == "d2"])
    traj = result.drones["d2"]
    np.testing.assert_array_equal(d2[:, 0], traj.stamps_s)
    np.testing.assert_array_equal(d2[:, 1:4], traj.base_p_body_m)
    np.testing.assert_array_equal(d2[:, 4:], traj.base_q_body_xyzw)


def test_tum_files_have_eight_columns_per_pose(outputs: tuple[Result, dict[str, Path]]) -> None:
    result, paths = outputs
    data = np.loadtxt(paths["trajectory_d1.tum"])
    assert data.shape == (N_POSES["d1"], 8)
    np.testing.assert_array_equal(data[:, 0], result.drones["d1"].stamps_s)
    np.testing.assert_array_equal(data[:, 1:4], result.drones["d1"].base_p_body_m)
    assert "trajectory_d3.tum" not in paths


def test_emitters_csv_has_empty_fields_when_unobservable(
    outputs: tuple[Result, dict[str, Path]],
) -> None:
    _, paths = outputs
    with paths["emitters.csv"].open() as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == EMITTER_HEADER
    assert rows[0] == ["emitter", "x", "y", "z", "sigma_x", "sigma_y", "sigma_z", "status"]
    by_id = {r[0]: r for r in rows[1:]}
    assert len(rows) == 4 and set(by_id) == {"e1", "e2", "e3"}
    assert by_id["e3"] == ["e3", "", "", "", "", "", "", "unobservable"]
    e1 = [float(v) for v in by_id["e1"][1:7]]
    np.testing.assert_allclose(e1[:3], [11.0, 50.5, 1.7])
    np.testing.assert_allclose(e1[3:], np.sqrt(np.diag(COV_E1)))
    assert by_id["e1"][7] == "ok"


def test_report_json_keys_and_content(outputs: tuple[Result, dict[str, Path]]) -> None:
    result, paths = outputs
    report = _strict_json(paths["report.json"])
    assert set(report) >= {
        "drones",
        "emitters",
        "timing",
        "solver",
        "warnings",
        "rejected",
        "rejected_by_link",
        "log",
        "evaluation",
        "online",
    }
    assert report["drones"]["d3"] == {"status": "unobservable", "poses": N_POSES["d3"]}
    d1 = report["drones"]["d1"]
    assert d1["status"] == "ok" and d1["poses"] == N_POSES["d1"]
    assert d1["ate_m"] > d1["ate_aligned_m"] > 0.0  # a 1 m offset that alignment removes
    e1, e3 = report["emitters"]["e1"], report["emitters"]["e3"]
    assert e1["status"] == "ok" and e1["crlb_m"] == 0.8
    np.testing.assert_allclose(e1["covariance"], COV_E1)
    np.testing.assert_allclose(e1["sigma"], np.sqrt(np.diag(COV_E1)))
    assert e1["error_m"] == pytest.approx(np.linalg.norm([1.0, 0.5, -0.3]))
    assert e3["position"] is None and e3["covariance"] is None and e3["sigma"] is None
    assert e3["reason"] == "heard by one drone only" and e3["error_m"] is None
    assert report["emitters"]["e2"]["crlb_m"] is None
    assert report["timing"]["wall_s"] == pytest.approx(0.75)
    assert report["timing"]["online_s"] == 1.0 and report["timing"]["solve_s"] == 0.5
    assert report["solver"] == {
        "status": "converged",
        "iterations": 12,
        "initial_error": 1e4,
        "final_error": 3.2,
        "message": "relative decrease below tolerance",
    }
    warnings = report["warnings"]
    assert warnings[:2] == [
        "3 Tdoa outside odometry span dropped",
        "2 messages with unknown schema skipped",
    ]
    assert any("d3" in w and "unobservable" in w for w in warnings)
    assert report["log"] == {"messages": 1234, "skipped": {"foo.Bar": 2}}
    assert report["online"] == {"updates": 7}
    assert report["evaluation"]["emitter_error_m"]["e1"] == pytest.approx(e1["error_m"])
    assert len(report["rejected"]) == len(result.rejected)


def test_rejected_keep_message_ids_and_are_counted_per_link(
    outputs: tuple[Result, dict[str, Path]],
) -> None:
    _, paths = outputs
    report = _strict_json(paths["report.json"])
    assert report["rejected"][0] == {
        "kind": "tdoa",
        "stamp": 3.0,
        "emitter": "e1",
        "receiver_a": "d2",
        "receiver_b": "d1",
        "residual_sigmas": 7.5,
    }
    assert report["rejected"][3]["peer"] == "d1"
    assert report["rejected_by_link"] == {
        "tdoa:e1:d1-d2": 2,
        "range:d1-e3": 1,
        "peer_range:d1-d2": 1,
    }


def test_link_key_is_undirected() -> None:
    a = RejectedMeasurement("tdoa", 0.0, {"emitter": "x", "receiver_a": "b", "receiver_b": "a"}, 1)
    b = RejectedMeasurement("tdoa", 0.0, {"emitter": "x", "receiver_a": "a", "receiver_b": "b"}, 1)
    assert link_key(a) == link_key(b) == "tdoa:x:a-b"
    f = RejectedMeasurement("fdoa", 0.0, {"emitter": "x", "receiver_a": "b", "receiver_b": "a"}, 9)
    assert link_key(f) == "fdoa:x:a-b"  # an FDOA rejection is named as one


def test_report_without_truth_and_with_nan_is_strict(tmp_path: Path) -> None:
    result, _ = make_scene()
    result = Result(
        result.drones,
        result.emitters,
        SolverReport("failed", 0, float("nan"), float("inf"), "diverged"),
        timing_s={"solve_s": float("nan")},
    )
    paths = write_outputs(result, tmp_path)
    assert "errors_over_time.png" not in paths and "top_view.png" in paths
    report = _strict_json(paths["report.json"])
    assert "evaluation" not in report
    assert report["solver"]["initial_error"] is None and report["solver"]["final_error"] is None
    assert report["log"] is None and report["rejected"] == [] and report["rejected_by_link"] == {}
    assert "ate_m" not in report["drones"]["d1"] and "error_m" not in report["emitters"]["e1"]
    assert "crlb_m" not in report["emitters"]["e1"]


def test_rendered_outputs_are_waited_for_after_the_csv_files(tmp_path: Path) -> None:
    """A callable ``rendered`` (an output worker's collect) is called once the CSV files are
    on disk and before report.json, and what it returns is in the paths and warnings."""
    result, _ = make_scene()
    seen: list[set[str]] = []

    def collect():
        seen.append({p.name for p in tmp_path.iterdir()})
        return {"top_view.png": tmp_path / "top_view.png"}, ["could not write x.png (E: y)"]

    paths = write_outputs(result, tmp_path, rendered=collect)
    assert len(seen) == 1
    assert {"trajectories.csv", "emitters.csv"} <= seen[0] and "report.json" not in seen[0]
    assert "top_view.png" in paths
    assert "could not write x.png (E: y)" in _strict_json(paths["report.json"])["warnings"]


def test_summary_table_lists_emitters_drones_and_time() -> None:
    result, truths = make_scene()
    ev = evaluate(result, truths)
    table = summary_table(result, ev, crlb_m={"e1": 0.8})
    lines = table.splitlines()
    e1 = next(line for line in lines if line.startswith("e1 "))
    sigma3d = float(np.sqrt(np.sum(np.diag(COV_E1))))
    assert "ok" in e1 and f"{ev['emitter_error_m']['e1']:.3f}" in e1
    assert f"{sigma3d:.3f}" in e1 and "0.800" in e1
    e3 = next(line for line in lines if line.startswith("e3 "))
    assert "unobservable" in e3
    d1 = next(line for line in lines if line.startswith("d1 "))
    assert f"{ev['ate_m']['d1']:.3f}" in d1
    assert "converged" in table and "0.75 s" in table
    bare = summary_table(result)
    assert "e1 " in bare and "converged" in bare
