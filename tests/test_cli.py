"""The command line: every subcommand end to end, and one-line errors for bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from rfgraph.cli import main


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "flight.mcap"
    assert main(["simulate", "-o", str(path), "--duration", "40", "--seed", "3"]) == 0
    return path


def test_inspect_json_has_the_summary_keys(short_log, capsys):
    assert main(["inspect", str(short_log), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary) == {"counts", "drones", "emitters", "start", "end", "warnings"}
    assert summary["drones"] == ["d0", "d1", "d2"]
    assert summary["counts"]["rfgraph.Odometry"] > 0


@pytest.mark.parametrize("online", [False, True])
def test_solve_writes_every_output(short_log, tmp_path, online, capsys):
    out = tmp_path / "out"
    args = ["solve", str(short_log), "-o", str(out)] + (["--online"] if online else [])
    assert main(args) == 0
    names = {p.name for p in out.iterdir()}
    expected = {"trajectories.csv", "emitters.csv", "report.json", "estimate.mcap", "top_view.png"}
    assert expected <= names
    assert {"trajectory_d0.tum", "errors_over_time.png"} <= names
    with open(out / "trajectories.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["drone", "stamp", "x", "y", "z", "qx", "qy", "qz", "qw"]
    report = json.loads((out / "report.json").read_text())
    assert {"drones", "emitters", "timing", "solver", "warnings", "rejected"} <= set(report)
    assert report["timing"]["wall_s"] > 0
    if online:
        lat = report["online"]["update_latency_ms"]
        assert report["online"]["updates"] > 0 and lat["p50"] <= lat["p99"] <= lat["max"]
        assert report["online"]["realtime_factor"] > 0
    assert "emitter" in capsys.readouterr().out


def test_solve_reads_a_toml_config(short_log, tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('covariances = false\n[robust]\nkernel = "cauchy"\n')
    assert main(["solve", str(short_log), "-o", str(tmp_path / "o"), "--config", str(cfg)]) == 0
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert all(e["covariance"] is None for e in report["emitters"].values())


@pytest.mark.parametrize(
    "args, message",
    [
        (["inspect", "does-not-exist.mcap"], "does-not-exist.mcap"),
        (["solve", "does-not-exist.mcap", "-o", "x"], "does-not-exist.mcap"),
        (["simulate", "-o", "x.mcap", "--preset", "nope"], "unknown preset"),
    ],
)
def test_bad_input_is_one_line_and_exit_1(args, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-m", "rfgraph.cli", *args], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]


def test_bad_config_is_one_line(short_log, tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[solver]\nmax_iteration = 3\n")
    assert main(["solve", str(short_log), "-o", str(tmp_path / "o"), "--config", str(cfg)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "max_iteration" in err[0]


def test_not_an_mcap_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello")
    assert main(["inspect", str(bad)]) == 1
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_demo_runs_the_main_job(tmp_path, capsys):
    assert main(["demo", "-o", str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    assert "e0" in out and "d0" in out and "ate_m" in out
    assert (tmp_path / "demo" / "report.json").exists()
