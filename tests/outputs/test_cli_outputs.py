"""The command line as a field team uses it: output paths, reruns, cut logs, what is printed."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rfgraph.cli import main


@pytest.fixture(scope="module")
def log20(tmp_path_factory) -> Path:
    """A 20 s default flight (3 drones, 4 emitters, Truth)."""
    path = tmp_path_factory.mktemp("outputs") / "flight.mcap"
    assert main(["simulate", "-o", str(path), "--duration", "20", "--seed", "5"]) == 0
    return path


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rfgraph: error: "), err
    return lines[0]


@pytest.mark.parametrize("command", ["solve", "demo"])
def test_output_path_that_is_a_file_is_one_line(log20, tmp_path, capsys, command) -> None:
    blocker = tmp_path / "taken"
    blocker.write_text("not a directory\n")
    cases = ((blocker, "is an existing file"), (blocker / "sub", "parent of it is a file"))
    for out, says in cases:
        args = [command, "-o", str(out)] + ([str(log20)] if command == "solve" else [])
        assert main(args) == 1
        assert says in _one_error_line(capsys)
    assert blocker.read_text() == "not a directory\n"


def test_output_dir_without_write_permission_is_one_line(log20, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ro"
    out.mkdir()
    real_access = os.access
    # root ignores permission bits: say "no" the way a read-only directory would
    monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == out else real_access(p, m))
    assert main(["solve", str(log20), "-o", str(out)]) == 1
    assert "permission denied" in _one_error_line(capsys)
    assert list(out.iterdir()) == []


def test_nested_output_path_is_created(log20, tmp_path, capsys) -> None:
    out = tmp_path / "a" / "b" / "c"
    assert main(["solve", str(log20), "-o", str(out)]) == 0
    assert (out / "report.json").is_file()


def test_config_that_is_a_directory_is_one_line(log20, tmp_path, capsys) -> None:
    args = ["solve", str(log20), "-o", str(tmp_path / "o"), "--config", str(tmp_path)]
    assert main(args) == 1
    assert "is a directory" in _one_error_line(capsys)


@pytest.mark.parametrize("online", [False, True])
def test_log_cut_inside_its_first_chunk_is_one_line_in_both_modes(log20, tmp_path, capsys, online):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log20.read_bytes()[:2000])  # inside the first chunk: nothing recoverable
    out = tmp_path / "o"
    assert main(["solve", str(cut), "-o", str(out)] + (["--online"] if online else [])) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (
        "rfgraph: error: the log has no rfgraph.Odometry messages: nothing to smooth"
    )
    assert not (out / "report.json").exists()  # no "converged" report of nothing


def _without_truth_and_d2(src: Path, dst: Path) -> Path:
    from rfgraph.io import open_log
    from rfgraph.io.writer import LogWriter
    from rfgraph.model import Truth, drones_of

    with LogWriter(dst) as w:
        for r in open_log(src).records():
            if not isinstance(r, Truth) and "d2" not in drones_of(r):
                w.write(r)
    return dst


def test_rerun_into_the_same_directory_leaves_no_stale_outputs(log20, tmp_path) -> None:
    out = tmp_path / "o"
    assert main(["solve", str(log20), "-o", str(out)]) == 0
    assert {"errors_over_time.png", "trajectory_d2.tum"} <= {p.name for p in out.iterdir()}
    (out / "notes.txt").write_text("mine\n")
    second = _without_truth_and_d2(log20, tmp_path / "two_drones.mcap")
    assert main(["solve", str(second), "-o", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert "errors_over_time.png" not in names  # no truth this time: no error plot
    assert "trajectory_d2.tum" not in names  # d2 is not in this log
    assert {"report.json", "trajectory_d1.tum", "top_view.png", "notes.txt"} <= names
    assert not any(n.startswith(".partial-") for n in names)


def test_an_output_is_whole_or_absent(tmp_path) -> None:
    from rfgraph.outputs.files import write_atomically

    def fails(path: Path) -> None:
        path.write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomically(tmp_path / "report.json", fails)
    assert list(tmp_path.iterdir()) == []


def test_solve_of_a_cut_log_says_so_on_stderr(log20, tmp_path, capsys) -> None:
    data = log20.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["solve", str(cut), "-o", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    warned = [line for line in err.splitlines() if line.startswith("rfgraph: warning: truncated")]
    assert len(warned) == 1 and "messages recovered" in warned[0]


def test_an_emitter_only_truth_names_is_reported_missing(log20, tmp_path) -> None:
    """An emitter nobody measured (here: its TDOA removed) is not in the estimate; the report
    says that Truth names it, so that an evaluation does not silently skip it."""
    import json

    from rfgraph.io import open_log, write_log
    from rfgraph.model import Tdoa

    records = [
        r for r in open_log(log20).records() if not (isinstance(r, Tdoa) and r.emitter == "e1")
    ]
    log = tmp_path / "no_e1.mcap"
    write_log(log, records)
    out = tmp_path / "o"
    assert main(["solve", str(log), "-o", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert "e1" not in report["emitters"]
    assert any("emitter e1 is in the log's Truth" in w for w in report["warnings"])


def test_the_pipeline_adds_its_warnings_to_the_report_not_to_the_result(log20, tmp_path) -> None:
    import json

    from rfgraph.io import open_log, write_log
    from rfgraph.model import Tdoa
    from rfgraph.pipeline import solve_log

    records = [
        r for r in open_log(log20).records() if not (isinstance(r, Tdoa) and r.emitter == "e1")
    ]
    write_log(tmp_path / "no_e1.mcap", records)
    out = solve_log(open_log(tmp_path / "no_e1.mcap"), tmp_path / "o")
    note = "emitter e1 is in the log's Truth but no measurement names it: not estimated"
    assert note not in out["result"].warnings  # the estimator's own warnings, as it made them
    assert note in json.loads((tmp_path / "o" / "report.json").read_text())["warnings"]
