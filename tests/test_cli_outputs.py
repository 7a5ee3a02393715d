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
