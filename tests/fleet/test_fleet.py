"""Fleets of logs on local worker processes: which logs, their rows, failures, the CLI."""

from __future__ import annotations

import csv
import io
import json
import os
import socket
import subprocess
import sys
from concurrent.futures import Executor, Future
from pathlib import Path

import pytest
from fleet_outputs import normalised, simulate

from rfgraph.cli import _fleet_progress, main
from rfgraph.config import SmootherParams
from rfgraph.errors import FleetError
from rfgraph.fleet.executor import THREAD_VARIABLES, open_executor
from rfgraph.fleet.logs import find_logs, is_fleet, output_names
from rfgraph.fleet.runner import plan_fleet, solve_tasks
from rfgraph.fleet.tasks import COLUMNS, FleetRow, FleetTask, run_task


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    """A good log, the same flight under the same stem in another directory, a file that is
    not MCAP, and the first 60 kB of the good log (no footer)."""
    root = tmp_path_factory.mktemp("fleet-logs")
    good = simulate(root / "a" / "flight.mcap", seed=3)
    twin = root / "b" / "flight.mcap"
    twin.parent.mkdir()
    twin.write_bytes(good.read_bytes())
    bad = root / "bad" / "notes.mcap"
    bad.parent.mkdir()
    bad.write_text("these are not the logs you are looking for\n")
    cut = root / "bad" / "cut.mcap"
    cut.write_bytes(good.read_bytes()[:60_000])
    return {"good": good, "twin": twin, "bad": bad, "cut": cut, "root": root}


# --------------------------------------------------------------------------- which logs


def test_find_logs_expands_directories_and_patterns_in_order(tmp_path):
    for name in ("b.mcap", "a.mcap", "c.txt"):
        (tmp_path / name).write_text("x")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "d.mcap").write_text("x")
    found = find_logs([tmp_path / "c.txt", tmp_path, str(tmp_path / "**" / "*.mcap")])
    names = [p.relative_to(tmp_path).as_posix() for p in found]
    assert names == ["c.txt", "a.mcap", "b.mcap", "sub/d.mcap"]  # a log named twice: once
    assert all(p.is_absolute() for p in found)


def test_find_logs_keeps_a_missing_file_for_its_row(tmp_path):
    assert find_logs([tmp_path / "gone.mcap"]) == [tmp_path / "gone.mcap"]


def test_find_logs_refuses_an_empty_directory_and_an_unmatched_pattern(tmp_path):
    with pytest.raises(FleetError, match="no .mcap log in directory"):
        find_logs([tmp_path])
    with pytest.raises(FleetError, match="no log file matches"):
        find_logs([str(tmp_path / "*.mcap")])
    with pytest.raises(FleetError, match="no log given"):
        find_logs([])


def test_output_names_are_unique_without_case_and_never_the_fleet_tables():
    logs = [
        Path(p) for p in ("/x/f.mcap", "/y/f.mcap", "/z/F.mcap", "/w/f-2.mcap", "/v/fleet.csv.mcap")
    ]
    assert output_names(logs) == ["f", "f-2", "F-3", "f-2-2", "fleet.csv-2"]


def test_is_fleet(tmp_path, logs):
    assert not is_fleet([logs["good"]])
    assert not is_fleet([tmp_path / "missing.mcap"])
    assert is_fleet([logs["good"], logs["twin"]])
    assert is_fleet([logs["good"].parent])
    assert is_fleet([str(logs["root"] / "*" / "*.mcap")])


def test_plan_fleet_gives_each_log_its_sub_directory(logs, tmp_path):
    tasks = plan_fleet([logs["good"], logs["twin"]], tmp_path / "out", online=True)
    assert [Path(t.outdir).name for t in tasks] == ["flight", "flight-2"]
    assert all(Path(t.outdir).parent == (tmp_path / "out").absolute() for t in tasks)
    assert all(t.online and t.params == SmootherParams() for t in tasks)


# --------------------------------------------------------------------------- executors


def _thread_settings() -> dict[str, str | None]:
    return {name: os.environ.get(name) for name in THREAD_VARIABLES}


def test_local_workers_pin_blas_threads_and_leave_this_environment_as_it_was():
    before = _thread_settings()
    with open_executor(workers=1) as executor:
        seen = executor.submit(_thread_settings).result()
    assert seen == {name: before[name] or "1" for name in THREAD_VARIABLES}
    assert _thread_settings() == before


def test_local_executor_does_not_need_dask():
    code = (
        "import sys, os\n"
        "from rfgraph.fleet.executor import open_executor\n"
        "with open_executor(workers=1) as ex:\n"
        "    assert ex.submit(os.getpid).result() != os.getpid()\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_zero_workers_is_a_fleet_error():
    with pytest.raises(FleetError, match="at least 1"):
        with open_executor(workers=0):
            pass


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_scheduler_that_is_not_there_is_one_line_and_exit_1(logs, tmp_path):
    address = f"tcp://127.0.0.1:{_free_port()}"
    cmd = [sys.executable, "-m", "rfgraph.cli", "solve", str(logs["good"]), str(logs["twin"])]
    cmd += ["-o", str(tmp_path / "out"), "--scheduler", address]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rfgraph: error: cannot reach the Dask sched")
    assert address in lines[0]


def test_dask_scheduler_address_is_the_default_scheduler(logs, tmp_path, monkeypatch, capsys):
    address = f"tcp://127.0.0.1:{_free_port()}"
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", address)
    args = ["solve", str(logs["good"]), str(logs["twin"]), "-o", str(tmp_path / "out")]
    assert main(args) == 1
    assert f"cannot reach the Dask scheduler at {address}" in capsys.readouterr().err


def test_a_malformed_scheduler_address_is_a_fleet_error(tmp_path, logs):
    with pytest.raises(FleetError, match="bad Dask scheduler address"):
        with open_executor(scheduler="no-port-here"):
            pass


# --------------------------------------------------------------------------- rows


def test_a_task_never_raises_an_internal_error_is_its_row(logs, tmp_path, monkeypatch):
    import rfgraph.pipeline

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug\nwith a second line")

    monkeypatch.setattr(rfgraph.pipeline, "solve_log", broken)
    row = run_task(FleetTask(str(logs["good"]), str(tmp_path / "x"), SmootherParams()))
    assert row.status == "error"
    assert row.error == "internal error: ZeroDivisionError: a bug"


class _CrashingExecutor(Executor):
    """Every future fails as one whose worker process died."""

    def submit(self, fn, /, *args, **kwargs):
        future: Future = Future()
        future.set_exception(RuntimeError("worker process died"))
        return future


def test_a_worker_that_dies_is_an_error_row_not_the_end_of_the_run(tmp_path):
    tasks = [FleetTask(f"/logs/{i}.mcap", str(tmp_path / str(i)), SmootherParams()) for i in "ab"]
    seen = []
    rows = solve_tasks(tasks, _CrashingExecutor(), on_row=lambda r, d, n: seen.append((d, n)))
    assert [r.outdir for r in rows] == ["a", "b"]
    assert all(r.status == "error" and "worker process died" in r.error for r in rows)
    assert seen == [(1, 2), (2, 2)]


def test_progress_across_logs_on_a_terminal_and_failures_always(monkeypatch):
    class Stream(io.StringIO):
        def __init__(self, tty: bool) -> None:
            super().__init__()
            self.tty = tty

        def isatty(self) -> bool:
            return self.tty

    bad = FleetRow(log="/l/b.mcap", outdir="b", status="error", error="internal error: x")
    good = FleetRow(log="/l/a.mcap", outdir="a", status="ok")
    for tty in (True, False):
        stream = Stream(tty)
        monkeypatch.setattr(sys, "stderr", stream)
        _fleet_progress(good, 1, 2, 0.0)
        _fleet_progress(bad, 2, 2, 0.0)
        text = stream.getvalue()
        assert "rfgraph: warning: /l/b.mcap: internal error: x" in text
        assert ("[1/2 logs]" in text and "[2/2 logs]" in text) == tty


# --------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def bad_fleet(logs, tmp_path_factory):
    """``rfgraph solve`` over a bad file, a cut file and a good file on two local workers."""
    out = tmp_path_factory.mktemp("bad-fleet") / "out"
    args = ["solve", str(logs["bad"]), str(logs["cut"]), str(logs["good"]), "-o", str(out)]
    code = main(args + ["--workers", "2"])
    with open(out / "fleet.csv", newline="") as f:
        rows = {r["outdir"]: r for r in csv.DictReader(f)}
    return code, out, rows


def test_one_bad_log_is_a_row_and_the_others_are_solved(bad_fleet, logs):
    code, out, rows = bad_fleet
    assert code == 1  # some log failed: the run says so, after writing everything
    assert list(rows) == ["notes", "cut", "flight"]
    assert rows["notes"]["status"] == "error"
    assert rows["notes"]["error"] == f"not an MCAP file: {logs['bad']} (bad magic)"
    assert rows["notes"]["drones"] == ""
    assert not (out / "notes" / "report.json").exists()
    good = rows["flight"]
    assert good["status"] == "ok" and good["error"] == ""
    assert (good["drones"], good["emitters"], good["warnings"]) == ("3", "4", "0")
    assert float(good["ate_m"]) > 0 and float(good["mean_nees"]) > 0
    assert {"report.json", "emitters.csv", "estimate.mcap"} <= {
        p.name for p in (out / "flight").iterdir()
    }


def test_a_cut_log_is_solved_from_what_is_left_and_counts_its_warnings(bad_fleet):
    code, out, rows = bad_fleet
    cut = rows["cut"]
    assert cut["status"] == "ok"
    assert int(cut["warnings"]) >= 1
    report = json.loads((out / "cut" / "report.json").read_text())
    assert "truncated" in report["log"]["warnings"]


def test_fleet_json_has_the_rows_and_where_they_ran(bad_fleet):
    code, out, rows = bad_fleet
    doc = json.loads((out / "fleet.json").read_text())
    assert (doc["logs"], doc["ok"], doc["errors"]) == (3, 2, 1)
    assert doc["executor"] == "local, 2 worker processes"
    assert [r["outdir"] for r in doc["rows"]] == list(rows)
    assert list(doc["rows"][0]) == list(COLUMNS)


def test_a_fleet_log_has_the_outputs_of_rfgraph_solve_on_it_alone(logs, tmp_path):
    """Same stem twice (two sub-directories); each the same as the log solved on its own."""
    assert main(["solve", str(logs["good"]), "-o", str(tmp_path / "alone")]) == 0
    fleet = tmp_path / "fleet"
    assert main(["solve", str(logs["good"]), str(logs["twin"]), "-o", str(fleet)]) == 0
    alone = normalised(tmp_path / "alone")
    assert normalised(fleet / "flight") == alone
    assert normalised(fleet / "flight-2") == alone
