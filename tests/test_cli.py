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


def _run(*args: str, **kwargs) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rfgraph.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        **kwargs,
    )


def _one_line(proc: subprocess.CompletedProcess[str], says: str) -> None:
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rfgraph: error: ") and says in lines[0], lines


@pytest.mark.parametrize(
    "output, says",
    [
        (".", "is an existing directory"),
        ("", "empty string"),
        ("afile/x.mcap", "a parent of it is a file"),
    ],
)
def test_simulate_to_a_path_that_is_no_file_is_one_line(
    output, says, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("in the way\n")
    assert main(["simulate", "-o", output, "--duration", "5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_simulate_into_a_read_only_directory_is_one_line(tmp_path, capsys, monkeypatch):
    import os

    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    # root ignores permission bits: say "no" the way a read-only directory would
    monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == ro else real_access(p, m))
    assert main(["simulate", "-o", str(ro / "x.mcap"), "--duration", "5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "permission denied" in err[0]
    assert list(ro.iterdir()) == []


def test_simulate_whose_write_fails_is_one_line(tmp_path, capsys, monkeypatch):
    import rfgraph.datasets

    def full_disk(scenario, path, progress=None):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(rfgraph.datasets, "write_scenario_log", full_disk)
    assert main(["simulate", "-o", str(tmp_path / "x.mcap"), "--duration", "5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"rfgraph: error: cannot write {tmp_path / 'x.mcap'}: No space left on device"]


@pytest.mark.parametrize(
    "args, says",
    [
        (["--drones", "100000"], "preset drones must be <= 1000, got 100000"),
        (["--drones", "200"], "would make about"),
        (["--emitters", "100000"], "would make about"),
        (["--duration", "1e9"], "odometry messages"),
    ],
)
def test_simulate_of_an_oversized_flight_is_refused_at_once(args, says, tmp_path, capsys):
    import time

    start = time.perf_counter()
    assert main(["simulate", "-o", str(tmp_path / "big.mcap"), *args]) == 1
    assert time.perf_counter() - start < 10.0  # refused, not simulated
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not (tmp_path / "big.mcap").exists()


def test_expected_messages_bounds_what_simulate_writes(short_log):
    from rfgraph.datasets import preset
    from rfgraph.datasets.presets import expected_messages
    from rfgraph.io import open_log

    n = len(open_log(short_log))
    assert n <= expected_messages(preset("default", duration=40, seed=3)) <= 1.5 * n


def test_solve_into_an_empty_output_name_is_refused(short_log, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _one_line(_run("solve", str(short_log), "-o", ""), "empty string")
    assert list(tmp_path.iterdir()) == []


def test_inspect_into_a_closed_pipe_ends_quietly(short_log):
    import os

    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before anything is written (`| head -c 10`)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "rfgraph.cli", "inspect", "--json", str(short_log)],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write_end)
    assert proc.returncode == 141
    assert proc.stderr == ""


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_inspect_into_a_full_device_is_one_line(short_log):
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "rfgraph.cli", "inspect", str(short_log)],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    _one_line(proc, "cannot write to standard output: No space left on device")


def test_ctrl_c_inside_an_extension_import_is_interrupted(monkeypatch, capsys):
    import rfgraph.cli

    def import_interrupted(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:  # what pybind11 makes of Ctrl-C in a module's init
            raise ImportError("initialization failed") from exc

    monkeypatch.setattr(rfgraph.cli, "cmd_inspect", import_interrupted)
    assert main(["inspect", "x.mcap"]) == 130
    assert capsys.readouterr().err == "rfgraph: interrupted\n"


def test_an_import_error_of_another_kind_keeps_its_traceback(monkeypatch):
    import rfgraph.cli

    def broken(args):
        raise ImportError("no module named gtsam")

    monkeypatch.setattr(rfgraph.cli, "cmd_inspect", broken)
    with pytest.raises(ImportError, match="no module named gtsam"):
        main(["inspect", "x.mcap"])


@pytest.mark.parametrize("gap_s", [0.0, 0.05, 0.3])
def test_a_double_ctrl_c_is_one_line_and_exit_130(short_log, tmp_path, gap_s):
    import signal
    import time

    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rfgraph.cli", "solve", str(short_log), "-o", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60.0
    while not list(out.glob(".partial-solve-*")):  # solving: GTSAM imported, worker waiting
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    time.sleep(gap_s)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    # 130, or death by SIGINT when the second one lands after Python restored the default
    # handler on its way out (a shell shows that as 130 too)
    assert proc.returncode in (130, -signal.SIGINT)
    assert err == "rfgraph: interrupted\n"
    assert not (out / "report.json").exists()


def test_solve_calibrate_writes_the_section_and_the_noise_file(short_log, tmp_path, capsys):
    out, noise = tmp_path / "o", tmp_path / "noise.toml"
    args = ["solve", str(short_log), "-o", str(out), "--calibrate", "--write-noise", str(noise)]
    assert main(args) == 0
    calibration = json.loads((out / "report.json").read_text())["calibration"]
    assert calibration["status"] in ("applied", "stated", "skipped") and "reason" in calibration
    assert "noise calibration:" in capsys.readouterr().out
    back = main(["solve", str(short_log), "-o", str(tmp_path / "o2"), "--config", str(noise)])
    assert back == 0


@pytest.mark.parametrize(
    "extra, says",
    [
        (["--write-noise", "n.toml"], "add it"),
        (["--calibrate", "--online"], "batch smoother"),
    ],
)
def test_calibrate_flags_that_cannot_work_are_one_line(short_log, tmp_path, capsys, extra, says):
    assert main(["solve", str(short_log), "-o", str(tmp_path / "o"), *extra]) == 1
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err
