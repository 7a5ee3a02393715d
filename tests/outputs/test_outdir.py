"""The output directory's promise: one complete solve of one named log, or no report.json;
no process outlives the command."""

from __future__ import annotations

import hashlib
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_report import make_scene

from rfgraph.cli import main
from rfgraph.errors import OutputError
from rfgraph.outputs.files import STAGING_PREFIX, StagedOutput, remove_dead_stages
from rfgraph.outputs.report import file_stem, file_stems, write_outputs

LINUX = sys.platform.startswith("linux")


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two different 20 s flights."""
    d = tmp_path_factory.mktemp("outdir")
    paths = (d / "one.mcap", d / "two.mcap")
    for seed, path in enumerate(paths, start=5):
        assert main(["simulate", "-o", str(path), "--duration", "20", "--seed", str(seed)]) == 0
    return paths


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _report(out: Path) -> dict:
    return json.loads((out / "report.json").read_text())


def _stages(out: Path) -> list[Path]:
    return sorted(out.glob(STAGING_PREFIX + "*"))


# --- the staging directory ---------------------------------------------------------------


def test_a_staged_solve_replaces_only_the_outputs_of_the_previous_one(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine\n")
    (tmp_path / "trajectory_gone.tum").write_text("old\n")
    (tmp_path / "report.json").write_text("{}\n")
    with StagedOutput(tmp_path) as stage:
        (stage.path / "report.json").write_text('{"new": 1}\n')
        (stage.path / "emitters.csv").write_text("new\n")
        assert (tmp_path / "report.json").read_text() == "{}\n"  # untouched until commit
        paths = stage.commit()
    assert set(paths) == {"report.json", "emitters.csv"}
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "emitters.csv",
        "notes.txt",
        "report.json",
    ]
    assert json.loads((tmp_path / "report.json").read_text()) == {"new": 1}


def test_an_interrupted_staged_solve_leaves_the_previous_one_and_no_stage(tmp_path: Path):
    (tmp_path / "report.json").write_text("{}\n")
    with pytest.raises(KeyboardInterrupt), StagedOutput(tmp_path) as stage:
        (stage.path / "report.json").write_text('{"new": 1}\n')
        raise KeyboardInterrupt
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]
    assert (tmp_path / "report.json").read_text() == "{}\n"


def test_the_stage_of_a_dead_process_is_removed_and_a_live_one_kept(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    stale = tmp_path / f"{STAGING_PREFIX}{int(dead.stdout)}-abc"
    live = tmp_path / f"{STAGING_PREFIX}{os.getppid()}-def"
    for d in (stale, live):
        d.mkdir()
        (d / "estimate.mcap").write_text("half")
    assert remove_dead_stages(tmp_path) == [stale]
    assert live.is_dir()


def test_an_output_name_taken_by_a_directory_is_an_error_before_the_solve(tmp_path: Path):
    (tmp_path / "top_view.png").mkdir()
    with pytest.raises(OutputError, match="top_view.png is a directory"), StagedOutput(tmp_path):
        pass  # pragma: no cover


@pytest.mark.parametrize("bad", ["", None, 3])
def test_a_bad_output_directory_argument_is_refused(bad) -> None:
    with pytest.raises((OutputError, TypeError)):
        StagedOutput(bad)


def test_write_outputs_refuses_what_is_not_a_result(tmp_path: Path) -> None:
    result, truths = make_scene()
    with pytest.raises(TypeError, match="needs a Result, got dict"):
        write_outputs({"drones": {}}, tmp_path)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="truths must be Truth records"):
        write_outputs(result, tmp_path, truths=[(0.0, 1.0)])  # type: ignore[list-item]
    assert list(tmp_path.iterdir()) == []


def test_write_outputs_leaves_no_stage_and_returns_final_paths(tmp_path: Path) -> None:
    result, truths = make_scene()
    paths = write_outputs(result, tmp_path / "o", truths=truths)
    assert all(p.parent == tmp_path / "o" and p.is_file() for p in paths.values())
    assert _stages(tmp_path / "o") == []


# --- TUM file names ----------------------------------------------------------------------


def test_ids_whose_file_names_meet_get_distinct_files(tmp_path: Path) -> None:
    clash = file_stem("a/b")
    assert file_stem(clash) == clash  # the plain id that names the same file
    stems = file_stems(["a/b", clash, "D0", "d0", "d1"])
    assert len(set(stems.values())) == 5
    assert len({s.casefold() for s in stems.values()}) == 5  # case-blind file systems too
    assert stems["d1"] == "d1" and stems["D0"] == "D0" and stems["d0"] == "d0+2"
    assert stems[clash] == clash and stems["a/b"] == clash + "+2"  # a plain id keeps its name
    assert file_stems(["a/b", clash]) == file_stems([clash, "a/b"])  # not order-dependent


def test_write_outputs_writes_one_tum_file_per_drone_when_names_meet(tmp_path: Path) -> None:
    import dataclasses

    result, _ = make_scene()
    clash = file_stem("a/b")
    drones = {
        "a/b": dataclasses.replace(result.drones["d1"], drone="a/b"),
        clash: dataclasses.replace(result.drones["d2"], drone=clash),
    }
    paths = write_outputs(dataclasses.replace(result, drones=drones), tmp_path, rendered=({}, []))
    tums = sorted(n for n in paths if n.endswith(".tum"))
    assert len(tums) == 2
    lines = {len((tmp_path / n).read_text().splitlines()) for n in tums}
    assert lines == {len(drones["a/b"].stamps_s), len(drones[clash].stamps_s)}


# --- provenance ----------------------------------------------------------------------------


@pytest.mark.parametrize("online", [False, True])
def test_report_names_its_log_config_and_version(logs, tmp_path: Path, online: bool) -> None:
    from rfgraph import __version__

    out = tmp_path / "o"
    args = ["solve", str(logs[0]), "-o", str(out), "--robust", "cauchy"]
    assert main(args + (["--online"] if online else [])) == 0
    prov = _report(out)["provenance"]
    assert prov["log"] == {
        "path": str(logs[0].resolve()),
        "size_bytes": logs[0].stat().st_size,
        "sha256": _sha256(logs[0]),
    }
    assert prov["mode"] == ("online" if online else "batch")
    assert prov["kernel"] == "cauchy" and prov["config"]["robust"]["kernel"] == "cauchy"
    assert set(prov["config"]) >= {"odometry", "solver", "online", "robust"}
    assert prov["rfgraph_version"] == __version__
    assert prov["started_utc"].endswith("+00:00")


def test_an_interrupted_rerun_leaves_the_previous_solve_naming_its_own_log(
    logs, tmp_path: Path, monkeypatch
) -> None:
    import rfgraph.outputs.report

    out = tmp_path / "o"
    assert main(["solve", str(logs[0]), "-o", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(rfgraph.outputs.report, "write_outputs", interrupted)
    assert main(["solve", str(logs[1]), "-o", str(out)]) == 130
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # whole, and no stage
    assert _report(out)["provenance"]["log"]["sha256"] == _sha256(logs[0])


# --- killed solves (subprocesses) ----------------------------------------------------------


def _procs_naming(text: str) -> list[int]:
    """Pids of the processes whose command line contains ``text`` (a forked worker has its
    parent's command line)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text.encode() in (d / "cmdline").read_bytes():
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


def _eof_within(pipe, timeout_s: float) -> bool:
    """Whether reading ``pipe`` reaches its end within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        ready, _, _ = select.select([pipe], [], [], left)
        if ready and not os.read(pipe.fileno(), 65536):
            return True
    return False


def _kill_solve(log: Path, out: Path, sig: int, when: str) -> subprocess.Popen[bytes]:
    """Start ``rfgraph solve``, send ``sig`` while it is ``solving`` (its staging directory
    made, the worker waiting for a job) or ``rendering`` (the worker drawing)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rfgraph.cli", "solve", str(log), "-o", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    pattern = STAGING_PREFIX + ("*" if when == "solving" else "*/*.csv")  # CSVs: as it draws
    deadline = time.monotonic() + 60.0
    while not list(out.glob(pattern)):
        assert proc.poll() is None and time.monotonic() < deadline, f"never got to {when}"
        time.sleep(0.005)
    proc.send_signal(sig)
    proc.wait(timeout=30)
    return proc


@pytest.mark.skipif(not LINUX, reason="reads /proc")
@pytest.mark.parametrize("when", ["solving", "rendering"])
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_killed_solve_leaves_no_process_and_no_held_pipe(logs, tmp_path, sig, when) -> None:
    out = tmp_path / "killed"
    proc = _kill_solve(logs[0], out, sig, when)
    assert proc.returncode == -sig
    assert proc.stdout is not None and proc.stderr is not None
    for pipe in (proc.stdout, proc.stderr):  # EOF once no process holds it (`solve | cat`)
        assert _eof_within(pipe, 5.0)
    deadline = time.monotonic() + 5.0
    while _procs_naming(str(out)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _procs_naming(str(out)) == []
    assert not (out / "report.json").exists()


@pytest.mark.skipif(not LINUX, reason="reads /proc")
def test_a_solve_after_a_killed_one_holds_only_its_own_outputs(logs, tmp_path: Path) -> None:
    out = tmp_path / "o"
    _kill_solve(logs[0], out, signal.SIGKILL, "rendering")
    assert _stages(out)  # what the killed solve left
    (out / "notes.txt").write_text("mine\n")
    proc = subprocess.run(
        [sys.executable, "-m", "rfgraph.cli", "solve", str(logs[1]), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert _stages(out) == []
    named = set(proc.stdout.strip().splitlines()[-1].split(": ", 1)[1].split(", "))
    assert {p.name for p in out.iterdir()} == named | {"notes.txt"}
    assert _report(out)["provenance"]["log"]["sha256"] == _sha256(logs[1])
