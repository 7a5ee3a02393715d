"""Shared helpers of the benchmark scripts: a process pool over run specs and a progress line.

Import it from a script in this directory (``from common import run_all``). Kept small and
stable on purpose: other benchmark scripts depend on it.

A benchmark is a flat list of run specs (plain, picklable dicts) and one top-level function
``run(spec) -> dict``; :func:`run_all` maps one over the other on a process pool and never
lets one bad run stop the others, on local processes or a Dask cluster (``scheduler``).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path
from typing import Any, TextIO

Spec = dict[str, Any]
Outcome = dict[str, Any]


def default_workers() -> int:
    """The number of cores this process may use (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    return (
        f"{s // 3600}h{s // 60 % 60:02d}m{s % 60:02d}s" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"
    )


class Progress:
    """A one-line progress display on a stream (stderr by default): done / left, ETA.

    On a terminal the line is redrawn in place; otherwise one line is printed per update.
    """

    def __init__(self, total: int, label: str = "runs", stream: TextIO | None = None) -> None:
        self.total, self.label = total, label
        self.stream = stream or sys.stderr
        self.done = self.failed = 0
        self.start = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self) -> str:
        """The current progress text."""
        elapsed = time.perf_counter() - self.start
        left = self.total - self.done
        eta = elapsed / self.done * left if self.done else math.inf
        failed = f", {self.failed} failed" if self.failed else ""
        return (
            f"[{self.done}/{self.total} {self.label}] {left} left{failed}, "
            f"elapsed {_duration(elapsed)}, ETA {_duration(eta) if left else '0m00s'}"
        )

    def update(self, failed: bool = False, note: str = "") -> None:
        """Count one finished run (``failed``: it ended with an error status).

        A ``note`` (e.g. the failed run and its message) is printed on its own line.
        """
        self.done += 1
        self.failed += int(failed)
        end = "" if self._tty and self.done < self.total else "\n"
        prefix = "\r\033[K" if self._tty else ""
        if note:
            self.stream.write(f"{prefix}{note}\n")
        self.stream.write(f"{prefix}{self.line()}{end}")
        self.stream.flush()


def guarded(fn: Callable[[Spec], Outcome], spec: Spec) -> Outcome:
    """``fn(spec)``, or an outcome with status "error" and a one-line message if it raises."""
    t0 = time.perf_counter()
    try:
        return fn(spec)
    except Exception as exc:  # noqa: BLE001 - one bad run must not stop the benchmark
        last = traceback.extract_tb(exc.__traceback__)[-1]
        where = f"{Path(last.filename).name}:{last.lineno}"
        message = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''} ({where})"
        return {
            "spec": spec,
            "status": "error",
            "message": message,
            "time_s": time.perf_counter() - t0,
        }


def _note(out: Outcome) -> str:
    if out.get("status") != "error":
        return ""
    spec = out.get("spec", {})
    return f"error in {spec}: {out.get('message', '')}"


def run_all(
    fn: Callable[[Spec], Outcome],
    specs: Sequence[Spec],
    *,
    workers: int | None = None,
    progress: Progress | None = None,
    scheduler: str | None = None,
) -> Iterator[Outcome]:
    """Run ``fn`` on every spec, yielding outcomes as they finish (not in spec order).

    Args:
        fn: a picklable top-level function ``spec -> outcome dict``.
        specs: the run specs (picklable dicts).
        workers: local processes; None uses every core; 1 runs inline in this process (no
            pool). Ignored with ``scheduler``.
        progress: optional progress display, updated once per finished run.
        scheduler: a Dask scheduler's address: the runs go to its workers
            (:func:`rfgraph.fleet.executor.open_executor`), which need rfgraph installed but
            not this directory (``fn``'s module and this one travel by value).

    Yields:
        One outcome per spec; a run that raised gives ``{"spec", "status": "error",
        "message", "time_s"}``, and a worker that died gives the same with its message.
    """
    from rfgraph.fleet.executor import open_executor, submit_by_value

    n = min(workers or default_workers(), max(len(specs), 1))
    if n <= 1 and not scheduler:
        for spec in specs:
            out = guarded(fn, spec)
            if progress:
                progress.update(out.get("status") == "error", _note(out))
            yield out
        return
    # Local workers are spawned (no forked GTSAM/TBB threads; sys.path is passed along) with
    # BLAS/OpenMP pinned to one thread, as the fleet's.
    with open_executor(n, scheduler) as pool:
        if scheduler:
            here = [sys.modules[__name__], sys.modules[fn.__module__]]
            modules = [m for m in here if m.__name__ != "__main__"]  # __main__: by value anyway
            pending = {submit_by_value(pool, guarded, fn, s, modules=modules): s for s in specs}
        else:
            pending = {pool.submit(guarded, fn, spec): spec for spec in specs}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                spec = pending.pop(fut)
                try:
                    out = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker crashed
                    out = {"spec": spec, "status": "error", "message": f"worker: {exc!r}"}
                if progress:
                    progress.update(out.get("status") == "error", _note(out))
                yield out


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (NaN and infinities become null); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n")
    return path


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # NumPy scalars
        return _jsonable(value.item())
    return value


def fmt(value: float | None, spec: str = ".2f") -> str:
    """A number for a results table: "-" when missing or not finite."""
    return "-" if value is None or not math.isfinite(value) else format(value, spec)


def goal_rows(goals: dict[str, dict[str, Any]], no_target: str = "-") -> list[str]:
    """The Markdown table of a benchmark's goals (``value``, ``op``, ``target``, ``met``),
    header included; ``no_target`` stands where a goal only reports its value."""
    lines = ["| goal | value | target | met |", "|---|---|---|---|"]
    for name, g in goals.items():
        if g["target"] is None:
            target = no_target
        elif g["op"] == "in":
            target = f"in [{g['target'][0]:.2f}, {g['target'][1]:.2f}]"
        else:
            target = f"{g['op']} {g['target']:g}"
        met = {True: "yes", False: "NO", None: "-"}[g["met"]]
        lines.append(f"| {name} | {fmt(g['value'], '.3f')} | {target} | {met} |")
    return lines
