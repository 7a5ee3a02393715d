"""A real Dask cluster on 127.0.0.1: a scheduler and two workers started here, a 3-log fleet
solved through them with outputs identical to the local run, the accuracy benchmark's runs
sent to it, and everything stopped afterwards."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import distributed
import pytest
from fleet_outputs import BENCH, fleet_csv_stable, normalised, simulate

from rfgraph.fleet.runner import solve_fleet

pytestmark = pytest.mark.cluster

START_TIMEOUT_S = 60.0


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    # Own session: the nanny's worker process is stopped with it (one process group).
    return subprocess.Popen(
        [sys.executable, "-m", *args],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is not None:
        return
    os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=15)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=15)


def _wait_for(path: Path, processes: list[subprocess.Popen]) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while not path.exists():
        if any(p.poll() is not None for p in processes) or time.monotonic() > deadline:
            raise RuntimeError(f"the Dask scheduler did not start (no {path})")
        time.sleep(0.1)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """The scheduler's address, and the pids of the two worker processes."""
    root = tmp_path_factory.mktemp("dask")
    info = root / "scheduler.json"
    processes = [
        _start(
            [
                "distributed.cli.dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(info),
            ],
            root,
        )  # fmt: skip
    ]
    try:
        _wait_for(info, processes)
        for _ in range(2):
            processes.append(
                _start(
                    [
                        "distributed.cli.dask_worker",
                        "--scheduler-file",
                        str(info),
                        "--nworkers",
                        "1",
                        "--nthreads",
                        "1",
                        "--no-dashboard",
                        "--local-directory",
                        str(root),
                    ],
                    root,
                )  # fmt: skip
            )
        address = json.loads(info.read_text())["address"]
        with distributed.Client(address, timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
            pids = set(client.run(os.getpid).values())
        yield address, pids
    finally:
        for process in reversed(processes):
            _stop(process)
        assert all(p.poll() is not None for p in processes)


@pytest.fixture(scope="module")
def three_logs(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("cluster-logs")
    return [simulate(root / f"flight{seed}.mcap", seed=seed) for seed in (1, 2, 4)]


def test_three_logs_on_the_cluster_are_identical_to_the_local_run(cluster, three_logs, tmp_path):
    address, worker_pids = cluster
    local = solve_fleet(three_logs, tmp_path / "local", workers=2)
    remote = solve_fleet(three_logs, tmp_path / "remote", scheduler=address)
    assert [r.status for r in remote.rows] == ["ok"] * 3
    assert {int(r.worker.rsplit(":", 1)[1]) for r in remote.rows} <= worker_pids
    assert not {int(r.worker.rsplit(":", 1)[1]) for r in local.rows} & worker_pids
    assert fleet_csv_stable(remote.paths["fleet.csv"]) == fleet_csv_stable(local.paths["fleet.csv"])
    for row in local.rows:
        assert normalised(tmp_path / "remote" / row.outdir) == normalised(
            tmp_path / "local" / row.outdir
        )
    doc = json.loads(remote.paths["fleet.json"].read_text())
    assert doc["executor"] == f"dask scheduler {address}"


def test_the_accuracy_benchmark_runs_on_the_cluster(cluster):
    """Its functions are not installed on the workers: they travel by value."""
    address, worker_pids = cluster
    sys.path.insert(0, str(BENCH))
    import accuracy
    import common

    spec = accuracy._spec(3, 3.0, 0.0, 40.0, 0, "crlb")
    remote = list(common.run_all(accuracy.run, [spec], scheduler=address))
    here = common.guarded(accuracy.run, spec)
    assert remote[0]["status"] == "ok", remote[0].get("message")
    assert remote[0]["crlb_m"] == here["crlb_m"]
