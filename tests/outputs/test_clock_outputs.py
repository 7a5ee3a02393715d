"""Receiver clocks in the outputs (log format v1.1): clocks.csv, report.json, the terminal
table, the errors plot's clock panel and the Foxglove clock channels; and a result without
clocks gets none of them."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from mcap.reader import make_reader
from test_report import make_scene

from rfgraph.model import Truth
from rfgraph.outputs.clocks import CLOCK_HEADER
from rfgraph.outputs.plots import plot_errors_over_time
from rfgraph.outputs.report import summary_table, write_outputs
from rfgraph.results import ClockTrack, Result

SIGMA_S = 2e-9


def true_offset_s(drone: str, t: np.ndarray) -> np.ndarray:
    """The scene's true clocks: d1 +50 ns at 20 ppb, d2 -30 ns at 5 ppb."""
    a, b = {"d1": (50e-9, 20e-9), "d2": (-30e-9, 5e-9)}[drone]
    return a + b * np.asarray(t, dtype=float)


def clock_scene(*, absolute: bool = True, unobservable: str | None = None):
    """make_scene with clocks on d1 and d2 (d2 the reference), estimated at truth + 1 sigma
    at every keyframe (every 2 s), and truth carrying the clock offsets."""
    result, truths = make_scene()
    truths = [
        dataclasses.replace(t, clock_offset_s=float(true_offset_s(t.drone, [t.stamp])[0]))
        if t.drone in ("d1", "d2")
        else t
        for t in truths
    ]
    stamps = np.arange(1.0, 21.5, 2.0)
    offsets = {d: true_offset_s(d, stamps) + SIGMA_S for d in ("d1", "d2")}
    clocks = {}
    for d in ("d1", "d2"):
        rel = offsets[d] - offsets["d2"]
        clocks[d] = ClockTrack(
            drone=d,
            status="unobservable" if d == unobservable else "ok",
            stamps_s=stamps,
            offset_s=offsets[d],
            drift=np.full(stamps.shape, 20e-9 if d == "d1" else 5e-9),
            sigma_offset_s=np.full(stamps.shape, SIGMA_S),
            sigma_drift=np.full(stamps.shape, 1e-9),
            reference="d2",
            relative_offset_s=rel,
            sigma_relative_offset_s=np.full(stamps.shape, SIGMA_S if d == "d1" else 0.0),
            absolute=absolute,
            reason="no emitter heard with another clock" if d == unobservable else "",
        )
    return dataclasses.replace(result, clocks=clocks), truths


def _rows(path: Path) -> list[list[str]]:
    with path.open() as f:
        return list(csv.reader(f))


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[Result, dict[str, Path]]:
    result, truths = clock_scene()
    return result, write_outputs(result, tmp_path_factory.mktemp("clk"), truths=truths)


def test_clocks_csv_one_row_per_keyframe(written) -> None:
    result, paths = written
    rows = _rows(paths["clocks.csv"])
    assert tuple(rows[0]) == CLOCK_HEADER
    assert rows[0][:6] == ["drone", "stamp", "offset_s", "drift", "sigma_offset_s", "sigma_drift"]
    d1 = np.array([[float(v) for v in r[1:]] for r in rows[1:] if r[0] == "d1"])
    track = result.clocks["d1"]
    assert len(rows) == 1 + 2 * len(track.stamps_s)
    np.testing.assert_array_equal(d1[:, 0], track.stamps_s)
    np.testing.assert_array_equal(d1[:, 1], track.offset_s)
    np.testing.assert_array_equal(d1[:, 2], track.drift)
    np.testing.assert_array_equal(d1[:, 3], track.sigma_offset_s)
    np.testing.assert_array_equal(d1[:, 5], track.relative_offset_s)
    t = d1[:, 0]
    np.testing.assert_allclose(d1[:, 5], true_offset_s("d1", t) - true_offset_s("d2", t))


def test_clocks_csv_leaves_what_is_not_observed_empty(tmp_path: Path) -> None:
    result, _ = clock_scene(absolute=False, unobservable="d1")
    paths = write_outputs(result, tmp_path)
    rows = [r for r in _rows(paths["clocks.csv"])[1:]]
    d1 = [r for r in rows if r[0] == "d1"]
    d2 = [r for r in rows if r[0] == "d2"]
    assert all(r[2:] == [""] * 6 for r in d1)  # unobservable: nothing but the stamp
    # Not absolute: the offsets and rates from the base are a gauge's, only relative kept.
    assert all(r[2:6] == [""] * 4 and float(r[6]) == 0.0 for r in d2)


def test_report_clock_entries_with_evaluation(written) -> None:
    result, paths = written
    report = json.loads(paths["report.json"].read_text())
    c1 = report["drones"]["d1"]["clock"]
    track = result.clocks["d1"]
    assert c1["status"] == "ok" and c1["reference"] == "d2" and c1["absolute"] is True
    assert c1["offset_s"] == track.offset_s[-1] and c1["sigma_offset_s"] == SIGMA_S
    assert c1["drift"] == 20e-9 and c1["keyframes"] == len(track.stamps_s)
    assert c1["stamp"] == track.stamps_s[-1]
    assert "base clock" in c1["meaning"]
    ev = c1["evaluation"]  # truth + 1 sigma everywhere: error 1 sigma, NEES 1
    assert ev["judged"] == "absolute"
    assert ev["rms_error_s"] == pytest.approx(SIGMA_S)
    assert ev["final_nees"] == pytest.approx(1.0)
    assert report["evaluation"]["clocks"]["mean_nees"] == pytest.approx(1.0)
    assert "d3" not in report["drones"] or "clock" not in report["drones"]["d3"]


def test_report_says_when_only_relative_offsets_are_observed(tmp_path: Path) -> None:
    result, truths = clock_scene(absolute=False)
    report = json.loads(write_outputs(result, tmp_path, truths=truths)["report.json"].read_text())
    c1 = report["drones"]["d1"]["clock"]
    assert c1["absolute"] is False and c1["offset_s"] is None and c1["drift"] is None
    assert c1["relative_offset_s"] == pytest.approx(result.clocks["d1"].relative_offset_s[-1])
    assert "relative to the reference" in c1["meaning"]
    assert c1["evaluation"]["judged"] == "relative to d2"
    # truth + 1 sigma on both clocks: the relative offsets are exact
    assert c1["evaluation"]["rms_error_s"] == pytest.approx(0.0, abs=1e-18)
    assert "evaluation" not in report["drones"]["d2"]["clock"]  # the reference: 0 by definition


def test_summary_table_lists_the_clocks(written) -> None:
    result, paths = written
    report = json.loads(paths["report.json"].read_text())
    text = summary_table(result, report["evaluation"])
    lines = text.splitlines()
    header = next(line for line in lines if line.startswith("clock "))
    assert "rel_d2_ns" in header
    d1 = next(line for line in lines if line.startswith("d1 ") and "±" in line)
    last = result.clocks["d1"]
    assert "ok" in d1 and f"{1e9 * last.offset_s[-1]:.2f}±2" in d1  # ns ± sigma (2 ns)
    assert f"{1e9 * last.relative_offset_s[-1]:.2f}±2" in d1
    assert "mean clock-offset NEES 1.00" in text
    unobs, _ = clock_scene(unobservable="d1")
    assert "clock of d1 unobservable: no emitter heard" in summary_table(unobs)


def test_errors_plot_gains_a_clock_panel(tmp_path: Path) -> None:
    with_clocks, truths = clock_scene()
    plain = dataclasses.replace(with_clocks, clocks={})
    tall = matplotlib.image.imread(plot_errors_over_time(with_clocks, truths, tmp_path / "a.png"))
    short = matplotlib.image.imread(plot_errors_over_time(plain, truths, tmp_path / "b.png"))
    assert tall.shape[0] > 1.3 * short.shape[0] and tall.shape[1] == short.shape[1]
    drawn = np.mean(np.any(tall[-tall.shape[0] // 3 :, :, :3] < 0.9, axis=-1))
    assert drawn > 0.02  # the clock panel has curves, not only a message


def _json_messages(path: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def test_foxglove_carries_plottable_clock_channels(written) -> None:
    result, paths = written
    msgs = _json_messages(paths["estimate.mcap"])
    assert set(msgs) == {"/estimate/d1/clock", "/estimate/d2/clock", "/truth/d1/clock",
                         "/truth/d2/clock"}  # fmt: skip
    est = msgs["/estimate/d1/clock"]
    track = result.clocks["d1"]
    assert [m["stamp_s"] for m in est] == list(track.stamps_s)
    np.testing.assert_allclose([m["offset_ns"] for m in est], 1e9 * track.offset_s)
    np.testing.assert_allclose([m["relative_offset_ns"] for m in est],
                               1e9 * track.relative_offset_s)  # fmt: skip
    truth = msgs["/truth/d1/clock"]
    np.testing.assert_allclose([m["offset_ns"] for m in truth],
                               1e9 * true_offset_s("d1", track.stamps_s))  # fmt: skip


def test_a_result_without_clocks_gets_no_clock_output(tmp_path: Path) -> None:
    result, truths = make_scene()
    truths = [t for t in truths if isinstance(t, Truth)]
    paths = write_outputs(result, tmp_path, truths=truths)
    assert "clocks.csv" not in paths and not (tmp_path / "clocks.csv").exists()
    report = json.loads(paths["report.json"].read_text())
    assert all("clock" not in d for d in report["drones"].values())
    assert "clocks" not in report["evaluation"]
    assert "clock" not in summary_table(result, report["evaluation"])
    assert not _json_messages(paths["estimate.mcap"])


def test_a_rerun_without_clocks_removes_the_old_clocks_csv(tmp_path: Path) -> None:
    result, truths = clock_scene()
    write_outputs(result, tmp_path, truths=truths)
    assert (tmp_path / "clocks.csv").exists()
    write_outputs(dataclasses.replace(result, clocks={}), tmp_path, truths=truths)
    assert not (tmp_path / "clocks.csv").exists()


def test_a_solve_with_clocks_writes_them_everywhere(tmp_path: Path, capsys) -> None:
    """rfgraph solve of a clocked flight (batch): clocks.csv has a row per keyframe of every
    clock, report.json and the terminal name the reference, the evaluation judges them."""
    from rfgraph.cli import main

    log = tmp_path / "clocked.mcap"
    args = ["simulate", "-o", str(log), "--duration", "40", "--seed", "5", "--clock", "tcxo"]
    assert main(args) == 0
    assert main(["solve", str(log), "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "clock " in out and "rel_" in out and "Traceback" not in out
    rows = _rows(tmp_path / "out" / "clocks.csv")
    assert tuple(rows[0]) == CLOCK_HEADER
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    clocks = {d: e["clock"] for d, e in report["drones"].items() if "clock" in e}
    assert set(clocks) == {"d0", "d1", "d2"}
    assert sum(c["keyframes"] for c in clocks.values()) == len(rows) - 1
    assert len({c["reference"] for c in clocks.values()}) == 1
    judged = report["evaluation"].get("clocks", {}).get("drones", {})
    for drone, figures in judged.items():  # relative offsets within tens of ns of truth
        assert clocks[drone]["status"] == "ok" and figures["rms_error_s"] < 1e-6
    assert _json_messages(tmp_path / "out" / "estimate.mcap").keys() >= {
        f"/estimate/{d}/clock" for d in clocks
    }
