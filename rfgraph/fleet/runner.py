"""A fleet of logs solved on an executor: one sub-directory of outputs per log, plus
``fleet.csv`` and ``fleet.json``.

The same code runs whichever executor it is given (:mod:`rfgraph.fleet.executor`); a task's
outputs depend only on its log and parameters, so they are the same byte for byte whether a
local process or a Dask worker wrote them (timings and provenance aside).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, as_completed
from dataclasses import dataclass
from pathlib import Path

from rfgraph.config import SmootherParams
from rfgraph.errors import OutputError, first_line
from rfgraph.fleet.executor import describe, open_executor
from rfgraph.fleet.logs import find_logs, output_names
from rfgraph.fleet.table import write_fleet_tables
from rfgraph.fleet.tasks import FleetRow, FleetTask, run_task

OnRow = Callable[[FleetRow, int, int], None]
"""Called in the submitting process as each log finishes: (its row, logs done, logs)."""


@dataclass(frozen=True)
class FleetRun:
    """What a fleet run produced.

    Attributes:
        rows: one per log, in the order of the logs.
        paths: ``{"fleet.csv": path, "fleet.json": path}``.
        wall_s: from the first submission to the last row, seconds.
    """

    rows: list[FleetRow]
    paths: dict[str, Path]
    wall_s: float

    @property
    def errors(self) -> list[FleetRow]:
        """The rows of the logs that could not be solved."""
        return [r for r in self.rows if r.status != "ok"]


def plan_fleet(
    inputs: Sequence[str | os.PathLike[str]],
    outdir: Path,
    params: SmootherParams | None = None,
    *,
    online: bool = False,
) -> list[FleetTask]:
    """One task per log the inputs name (files, directories, glob patterns), each writing
    into its own sub-directory of ``outdir`` (absolute, like the log paths).

    Raises:
        FleetError: an input names no log (see :func:`~rfgraph.fleet.logs.find_logs`).
    """
    logs = find_logs(inputs)
    root = Path(outdir).absolute()
    params = params or SmootherParams()
    return [
        FleetTask(log=str(log), outdir=str(root / name), params=params, online=online)
        for log, name in zip(logs, output_names(logs), strict=True)
    ]


def solve_tasks(
    tasks: Sequence[FleetTask], executor: Executor, on_row: OnRow | None = None
) -> list[FleetRow]:
    """Run the tasks on the executor; their rows in the order of the tasks.

    A task whose worker died (or that could not be sent to one) gets an error row, like a
    log that failed.
    """
    futures: dict[Future[FleetRow], int] = {
        executor.submit(run_task, task): i for i, task in enumerate(tasks)
    }
    rows: list[FleetRow | None] = [None] * len(tasks)
    for done, future in enumerate(as_completed(futures), start=1):
        i = futures[future]
        try:
            row = future.result()
        except Exception as exc:  # noqa: BLE001 - a worker crashed, a task did not pickle
            task = tasks[i]
            row = FleetRow(
                log=task.log,
                outdir=Path(task.outdir).name,
                status="error",
                error=f"internal error: worker: {type(exc).__name__}: {first_line(exc)}",
            )
        rows[i] = row
        if on_row is not None:
            on_row(row, done, len(tasks))
    return [r for r in rows if r is not None]


def solve_fleet(
    inputs: Sequence[str | os.PathLike[str]],
    outdir: Path,
    params: SmootherParams | None = None,
    *,
    online: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    on_row: OnRow | None = None,
) -> FleetRun:
    """Solve every log the inputs name, on local workers or a Dask cluster, into ``outdir``.

    Args:
        inputs: log files, directories of ``*.mcap`` logs, glob patterns. On a cluster,
            every log path must be readable by the workers, and ``outdir`` writable by them
            (a shared file system).
        outdir: one sub-directory per log (its stem, made unique) with the outputs of
            ``rfgraph solve``, and ``fleet.csv``, ``fleet.json``.
        workers: local worker processes (None: one per core); ignored with ``scheduler``.
        scheduler: a Dask scheduler's address (``tcp://HOST:PORT``); None runs locally.
        on_row: progress callback (see :data:`OnRow`).

    Returns:
        The rows and the paths of the fleet tables; logs that failed are rows with status
        "error" (this function does not raise for them).

    Raises:
        FleetError: no log found; the scheduler cannot be reached.
        OutputError: ``outdir`` or the fleet tables cannot be written.
    """
    from rfgraph.outputs.files import prepare_outdir

    tasks = plan_fleet(inputs, outdir, params, online=online)
    root = prepare_outdir(outdir)
    t0 = time.perf_counter()
    with open_executor(workers, scheduler) as executor:
        rows = solve_tasks(tasks, executor, on_row)
    wall_s = time.perf_counter() - t0
    meta = {"executor": describe(workers, scheduler), "online": online, "wall_s": wall_s}
    try:
        paths = write_fleet_tables(rows, root, meta)
    except OSError as exc:
        raise OutputError(f"cannot write {exc.filename or root}: {exc.strerror or exc}") from None
    return FleetRun(rows=rows, paths=paths, wall_s=wall_s)
