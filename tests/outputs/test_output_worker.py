"""The output worker: the same files forked or inline; failures are warnings, never hangs."""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_report import make_scene

from rfgraph.cli import main
from rfgraph.outputs import worker as output_worker
from rfgraph.outputs.report import write_outputs
from rfgraph.outputs.worker import OutputWorker, render

SLOW = {"estimate.mcap", "top_view.png", "errors_over_time.png"}
FORK = "fork" in multiprocessing.get_all_start_methods()
needs_fork = pytest.mark.skipif(not FORK, reason="no fork start method on this platform")


@pytest.fixture(scope="module")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("worker") / "flight.mcap"
    assert main(["simulate", "-o", str(path), "--duration", "30", "--seed", "5"]) == 0
    return path


def _no_children_left() -> None:
    assert multiprocessing.active_children() == []


def test_render_writes_the_slow_outputs(tmp_path: Path) -> None:
    result, truths = make_scene()
    paths, warnings = render(result, tmp_path, truths)
    assert set(paths) == SLOW and warnings == []
    (tmp_path / "no_truth").mkdir()
    paths, warnings = render(result, tmp_path / "no_truth", None)
    assert set(paths) == {"estimate.mcap", "top_view.png"} and warnings == []


def test_a_failed_output_is_a_warning_and_the_others_are_written(tmp_path: Path, monkeypatch):
    import rfgraph.outputs.plots

    def fails(*args, **kwargs):
        raise ValueError("cannot draw this\nsecond line")

    monkeypatch.setattr(rfgraph.outputs.plots, "plot_top_view", fails)
    result, truths = make_scene()
    paths = write_outputs(result, tmp_path, truths=truths)
    assert "top_view.png" not in paths and not (tmp_path / "top_view.png").exists()
    assert {"estimate.mcap", "errors_over_time.png", "report.json"} <= set(paths)
    warnings = json.loads(paths["report.json"].read_text())["warnings"]
    lines = [w for w in warnings if w.startswith("could not write top_view.png (")]
    assert lines == ["could not write top_view.png (ValueError: cannot draw this)"]


@needs_fork
def test_forked_worker_writes_what_inline_writes(tmp_path: Path) -> None:
    result, truths = make_scene()
    with OutputWorker.start(fork=True) as worker:
        assert worker.forked
        worker.submit(result, tmp_path, truths)
        paths, warnings = worker.collect()
    assert set(paths) == SLOW and warnings == []
    assert all(p.is_file() and p.parent == tmp_path for p in paths.values())
    _no_children_left()


@needs_fork
def test_without_truth_the_parent_writes_the_mcap_while_the_worker_draws(
    tmp_path: Path, monkeypatch
) -> None:
    import os

    import rfgraph.outputs.worker as ow

    result, _ = make_scene()
    writers: dict[str, int] = {}
    real = ow.render

    def spy(*args, **kwargs):  # runs in the parent only (the worker was forked before)
        for name in kwargs.get("only") or ():
            writers[name] = os.getpid()
        return real(*args, **kwargs)

    with OutputWorker.start(fork=True) as worker:
        monkeypatch.setattr(ow, "render", spy)
        worker.submit(result, tmp_path, None)
        paths, warnings = worker.collect()
    assert set(paths) == {"estimate.mcap", "top_view.png"} and warnings == []
    assert writers == {"estimate.mcap": os.getpid()}  # the plot came from the worker
    assert all(p.is_file() for p in paths.values())
    _no_children_left()


def test_without_fork_the_outputs_are_written_inline(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["spawn"])
    result, truths = make_scene()
    with OutputWorker.start(fork=True) as worker:
        assert not worker.forked
        worker.submit(result, tmp_path, truths)
        paths, warnings = worker.collect()
    assert set(paths) == SLOW and warnings == []


def test_gtsam_imported_means_inline() -> None:
    import gtsam  # noqa: F401

    with OutputWorker.start() as worker:
        assert not worker.forked


@needs_fork
def test_a_dying_worker_is_a_warning_and_is_reaped(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(output_worker, "render", lambda *job: os._exit(3))
    with OutputWorker.start(fork=True) as worker:
        result, truths = make_scene()
        worker.submit(result, tmp_path, truths)
        paths, warnings = worker.collect()
    assert paths == {}
    assert warnings == ["output worker died (exit code 3): estimate.mcap and plots not written"]
    _no_children_left()


@needs_fork
def test_a_hanging_worker_is_killed_after_the_timeout(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(output_worker, "render", lambda *job: time.sleep(60))
    result, truths = make_scene()
    start = time.perf_counter()
    with OutputWorker.start(fork=True) as worker:
        worker.submit(result, tmp_path, truths)
        paths, warnings = worker.collect(timeout_s=0.5)
    assert time.perf_counter() - start < 10.0
    assert paths == {} and len(warnings) == 1 and "did not finish within 0.5 s" in warnings[0]
    _no_children_left()


@needs_fork
def test_a_worker_without_a_job_is_stopped_on_exit() -> None:
    with OutputWorker.start(fork=True) as worker:
        assert worker.forked
    _no_children_left()


def _run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rfgraph.cli", *args], capture_output=True, text=True, timeout=300
    )


FAILING_PLOT = """
import sys
import rfgraph.outputs.plots as plots

def fails(*args, **kwargs):
    raise ValueError("no figure today")

plots.plot_errors_over_time = fails  # before the fork: the worker inherits it
from rfgraph.cli import main
sys.exit(main(sys.argv[1:]))
"""


@needs_fork
def test_solve_forks_and_a_failed_plot_is_one_warning_line(short_log: Path, tmp_path: Path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-c", FAILING_PLOT, "solve", str(short_log), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0 and "Traceback" not in proc.stderr
    warning = [line for line in proc.stderr.splitlines() if "could not write" in line]
    assert warning == [
        "rfgraph: warning: could not write errors_over_time.png (ValueError: no figure today)"
    ]
    names = {p.name for p in out.iterdir() if p.is_file()}
    assert {"estimate.mcap", "top_view.png", "report.json", "trajectories.csv"} <= names
    assert "errors_over_time.png" not in names
    report = json.loads((out / "report.json").read_text())
    assert any(w.startswith("could not write errors_over_time.png") for w in report["warnings"])


def test_an_output_name_taken_by_a_directory_is_one_line_before_solving(short_log, tmp_path):
    out = tmp_path / "out"
    (out / "errors_over_time.png").mkdir(parents=True)
    proc = _run_cli("solve", str(short_log), "-o", str(out))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"rfgraph: error: {out / 'errors_over_time.png'} is a directory: it is in the way of "
        "an output"
    ]


def test_solve_with_a_bad_log_leaves_no_worker_behind(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    start = time.perf_counter()
    proc = _run_cli("solve", str(bad), "-o", str(tmp_path / "out"))
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1
    assert time.perf_counter() - start < 30.0  # the worker did not keep the process alive


def _renamed(result, names: dict[str, str]):
    import dataclasses

    drones = {
        names.get(d, d): dataclasses.replace(t, drone=names.get(d, d))
        for d, t in result.drones.items()
    }
    return dataclasses.replace(result, drones=drones)


def test_missing_glyphs_are_one_warning_line_per_plot_not_python_warnings(tmp_path: Path):
    import warnings

    result, _ = make_scene()
    odd = _renamed(result, {"d1": "无人机", "d2": "d\x7f"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning that escapes fails the test
        paths, lines = render(odd, tmp_path, None)
    assert set(paths) == {"estimate.mcap", "top_view.png"}
    assert lines == [
        "top_view.png: the plot font has no glyph for U+007F, 人 (U+4EBA), 无 (U+65E0), "
        "机 (U+673A) (drawn as boxes)"
    ]


def test_another_warning_while_drawing_is_one_line(tmp_path: Path, monkeypatch) -> None:
    import warnings

    import rfgraph.outputs.plots

    real = rfgraph.outputs.plots.plot_top_view

    def noisy(*args, **kwargs):
        for _ in range(3):
            warnings.warn("invalid value encountered in divide", RuntimeWarning, stacklevel=1)
        return real(*args, **kwargs)

    monkeypatch.setattr(rfgraph.outputs.plots, "plot_top_view", noisy)
    result, _ = make_scene()
    paths, lines = render(result, tmp_path, None)
    assert "top_view.png" in paths
    assert lines == ["top_view.png: RuntimeWarning: invalid value encountered in divide"]


@pytest.mark.parametrize("online", [False, True])
def test_a_solve_of_a_clean_log_prints_nothing_on_stderr(short_log, tmp_path, online) -> None:
    """Nothing but the solve's own grouped warnings (here: emitters a 30 s flight cannot
    fix yet): no Python or NumPy warning, no traceback, no stray output."""
    args = ["solve", str(short_log), "-o", str(tmp_path / "o")] + (["--online"] if online else [])
    proc = _run_cli(*args)
    assert proc.returncode == 0
    stray = [line for line in proc.stderr.splitlines() if not line.startswith("rfgraph: warning: ")]
    assert stray == []
    assert "Warning:" not in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "args, says",
    [
        (("not a result", ".", None), "needs a Result, got str"),
        (("RESULT", None, None), "outdir must be a path"),
        (("RESULT", ".", "truth"), "truths must be a list of Truth"),
        (("RESULT", ".", [1, 2]), "truths must be a list of Truth"),
    ],
)
def test_a_job_that_is_not_a_job_is_a_type_error_at_the_boundary(args, says) -> None:
    result, _ = make_scene()
    args = tuple(result if a == "RESULT" else a for a in args)
    with pytest.raises(TypeError, match=says):
        render(*args)
    with OutputWorker.start(fork=False) as worker, pytest.raises(TypeError, match=says):
        worker.submit(*args)


def test_a_second_submit_is_refused(tmp_path: Path) -> None:
    result, truths = make_scene()
    with OutputWorker.start(fork=False) as worker:
        worker.submit(result, tmp_path, truths)
        with pytest.raises(RuntimeError, match="submit\\(\\) twice"):
            worker.submit(result, tmp_path, truths)


def test_report_functions_refuse_what_is_not_a_result() -> None:
    from rfgraph.outputs.report import build_report, summary_table

    for function in (build_report, summary_table):
        with pytest.raises(TypeError, match="needs a Result, got NoneType"):
            function(None)  # type: ignore[arg-type]


def test_solve_log_refuses_what_is_not_a_flight_log(tmp_path: Path, short_log: Path) -> None:
    from rfgraph.io import open_log
    from rfgraph.pipeline import solve_log

    with pytest.raises(TypeError, match="needs a FlightLog"):
        solve_log(str(short_log), tmp_path / "o")
    with pytest.raises(TypeError, match="params must be SmootherParams"):
        solve_log(open_log(short_log), tmp_path / "o", {"robust": {}})  # type: ignore[arg-type]
    assert not (tmp_path / "o").exists()
