"""The slow outputs of a solve (Foxglove MCAP, PNG plots), written in a worker process.

Importing matplotlib and rendering two figures takes about as long as reading and solving a
two-minute range-only log, and none of it depends on GTSAM. :meth:`OutputWorker.start`
therefore forks a worker at the very start of ``rfgraph solve``, *before* GTSAM is imported
(a fork after GTSAM has started its TBB threads is not safe). The worker imports matplotlib
and the MCAP writer while the parent reads and solves; once the estimate is known the parent
:meth:`~OutputWorker.submit`\\ s it, and the worker writes ``estimate.mcap`` and the plots
while the parent computes the CRLB and writes the CSV files and ``report.json``;
:meth:`~OutputWorker.collect` then waits for it. A log without Truth leaves the parent
nothing to compute meanwhile, so it writes ``estimate.mcap`` itself in :meth:`collect` while
the worker draws.

Where fork is unavailable (Windows, macOS defaults aside), or GTSAM is already imported, the
same outputs are written inline by :meth:`~OutputWorker.collect`, with the same files and the
same warnings. A failed output never loses the others: it becomes a warning line
(``could not write top_view.png (ValueError: ...)``) and is missing from the paths; a worker
that dies or hangs becomes a warning too, and the worker process is always reaped.

No worker outlives its parent, however the parent ends (SIGKILL included): on Linux the
kernel kills it when the parent dies (``PR_SET_PDEATHSIG``), and everywhere a thread of the
worker watches its parent's pid and exits once the worker has been re-parented. The worker
also lets go of the standard streams it inherited (it reports through its pipe), so that
``rfgraph solve ... | cat`` never waits on a pipe held by a worker.
"""

from __future__ import annotations

import multiprocessing
import os
import re
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover  (not imported: the fork should come before NumPy's)
    from rfgraph.model import Truth
    from rfgraph.results import Result

TIMEOUT_S = 300.0
"""How long :meth:`OutputWorker.collect` waits for the worker before killing it, seconds."""

Rendered = tuple[dict[str, Path], list[str]]
"""({file name: path} of the files written, warning lines)."""


_Job = tuple["Result", Path, "list[Truth] | None", "tuple[str, ...] | None"]
"""(result, output directory, truths, the outputs the worker writes or None for all)."""

MCAP = "estimate.mcap"
PLOTS = ("top_view.png", "errors_over_time.png")


def render(
    result: Result, outdir: Path, truths: list[Truth] | None, only: tuple[str, ...] | None = None
) -> Rendered:
    """Write ``estimate.mcap``, ``top_view.png`` and (with truth) ``errors_over_time.png``, or
    the ones of these named in ``only``.

    Each output is independent: one that fails is a warning line, and the others are still
    written. Each is written under a partial name and renamed when complete
    (:func:`rfgraph.outputs.files.write_atomically`).
    """
    from rfgraph.outputs.files import write_atomically

    _check_job("render", result, outdir, truths)
    jobs: list[tuple[str, Callable[[Path], Path]]] = []
    if only is None or MCAP in only:
        from rfgraph.outputs.foxglove import write_foxglove_mcap

        jobs.append((MCAP, lambda p: write_foxglove_mcap(result, p, truths=truths)))
    if only is None or set(PLOTS) & set(only):
        from rfgraph.outputs.plots import (  # matplotlib is heavy
            plot_errors_over_time,
            plot_top_view,
        )

        jobs.append(("top_view.png", lambda p: plot_top_view(result, p, truths=truths)))
        if truths is not None:
            jobs.append(
                ("errors_over_time.png", lambda p: plot_errors_over_time(result, truths, p))
            )
    paths: dict[str, Path] = {}
    lines: list[str] = []
    for name, write in jobs:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                paths[name] = write_atomically(outdir / name, write)  # whole, or not there
            except Exception as exc:  # an output that fails must not lose the others
                lines.append(f"could not write {name} ({_describe(exc)})")
        lines += _warning_lines(name, caught)
    return paths, lines


_MISSING_GLYPH = re.compile(r"Glyph (\d+) .*missing from font")


def _glyph_name(code: int) -> str:
    char = chr(code) if code < 0x110000 else ""
    return f"{char} (U+{code:04X})" if char.isprintable() else f"U+{code:04X}"


def _warning_lines(name: str, caught: list[warnings.WarningMessage]) -> list[str]:
    """Python warnings raised while writing output ``name`` as warning lines of the solve
    (one per kind), instead of tracebacks on stderr: a worker has no stderr, and a drone
    named in a script the plot font lacks is worth one line, not one per glyph and call."""
    codes: set[int] = set()
    lines: list[str] = []
    for w in caught:
        text = str(w.message).splitlines()[0] if str(w.message) else ""
        if m := _MISSING_GLYPH.search(text):
            codes.add(int(m.group(1)))
            continue
        line = f"{name}: {w.category.__name__}: {text}"
        if line not in lines:
            lines.append(line)
    if codes:
        glyphs = [_glyph_name(code) for code in sorted(codes)]
        shown = ", ".join(glyphs[:8]) + (f" and {len(glyphs) - 8} more" if len(glyphs) > 8 else "")
        lines.insert(0, f"{name}: the plot font has no glyph for {shown} (drawn as boxes)")
    return lines


def _check_job(where: str, result: Any, outdir: Any, truths: Any) -> None:
    """TypeError at the boundary for arguments that are not what a job is made of (rather
    than an AttributeError deep in a plot, or a warning line that hides the misuse)."""
    from rfgraph.model import Truth
    from rfgraph.results import Result

    if not isinstance(result, Result):
        raise TypeError(f"{where}() needs a Result, got {type(result).__name__}")
    if not isinstance(outdir, str | os.PathLike):
        raise TypeError(f"{where}(): outdir must be a path, got {type(outdir).__name__}")
    if truths is not None and (
        isinstance(truths, str | bytes) or not all(isinstance(t, Truth) for t in truths)
    ):
        raise TypeError(f"{where}(): truths must be a list of Truth records or None")


def _describe(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _warm_up() -> None:
    """Import what :func:`render` needs, while the parent is busy reading and solving."""
    try:
        import rfgraph.outputs.foxglove  # noqa: F401
        import rfgraph.outputs.plots  # noqa: F401
    except Exception:  # reported by render(), where the import is tried again
        pass


PARENT_POLL_S = 0.5
"""How often the worker checks that its parent is alive (where the kernel does not tell)."""

_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


def _die_with_parent(parent_pid: int) -> None:
    """Make this process end when ``parent_pid`` does: by the kernel on Linux, and by a
    watching thread everywhere (it also covers a kernel that refuses the request)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl: the thread below still watches
            pass
    if os.getppid() != parent_pid:  # the parent died before the request was made
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="rfgraph-outputs-parent", daemon=True).start()


def _release_standard_streams() -> None:
    """Point stdin, stdout and stderr at the null device: the worker reports through its
    pipe, and a copy of the caller's pipes held here would keep a reader waiting."""
    try:
        null = os.open(os.devnull, os.O_RDWR)
    except OSError:
        return
    for fd in (0, 1, 2):
        try:
            os.dup2(null, fd)
        except OSError:
            pass
    os.close(null)


def _serve(conn: Connection, parent_end: Connection, parent_pid: int) -> None:
    """The worker: warm up, wait for one job, render it, send back what it wrote."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    parent_end.close()  # the fork copied it: held here, the parent's death would not be EOF
    _die_with_parent(parent_pid)
    _release_standard_streams()
    _warm_up()
    try:
        job = conn.recv()
    except (EOFError, OSError):  # the parent stopped before it had an estimate
        return
    try:
        rendered = render(*job)
    except Exception as exc:  # render() catches per output; this is a last resort
        rendered = ({}, [f"output worker failed ({_describe(exc)})"])
    try:
        conn.send(rendered)
    except OSError:  # the parent gave up waiting: nobody to tell
        pass


class OutputWorker:
    """Writes the slow outputs of one solve, in a forked process when that is safe.

    Use as a context manager (the worker is stopped and reaped on exit)::

        with OutputWorker.start() as worker:   # before GTSAM is imported
            ...                                 # read, solve
            worker.submit(result, outdir, truths)
            ...                                 # other outputs
            paths, warnings = worker.collect()
    """

    def __init__(self, process: Any = None, conn: Connection | None = None) -> None:
        self._process = process
        self._conn = conn
        self._job: _Job | None = None  # (result, outdir, truths, worker's share or None)
        self._here: tuple[str, ...] = ()  # the outputs collect() writes in this process
        self._sender: threading.Thread | None = None
        self._collected = False

    @classmethod
    def start(cls, *, fork: bool | None = None) -> OutputWorker:
        """Fork the worker now, or make an inline one.

        Args:
            fork: None forks when the ``fork`` start method exists and GTSAM is not imported
                yet; False never forks; True forks whenever the start method exists.
        """
        available = "fork" in multiprocessing.get_all_start_methods()
        if fork is None:
            fork = available and "gtsam" not in sys.modules
        if not (fork and available):
            return cls()
        for stream in (sys.stdout, sys.stderr):  # or the child flushes a copy of the buffers
            stream.flush()
        ctx = multiprocessing.get_context("fork")
        parent, child = ctx.Pipe()
        process = ctx.Process(
            target=_serve, args=(child, parent, os.getpid()), name="rfgraph-outputs", daemon=True
        )
        try:
            process.start()
        except OSError:  # no more processes: write inline
            parent.close()
            child.close()
            return cls()
        child.close()
        return cls(process, parent)

    @property
    def forked(self) -> bool:
        """Whether the outputs are written by a worker process."""
        return self._process is not None

    def submit(self, result: Result, outdir: Path, truths: list[Truth] | None) -> None:
        """Start writing the slow outputs of ``result`` into ``outdir`` (which must exist).

        Without truth the caller has nothing left to compute while the worker draws, so the
        Foxglove MCAP is left to :meth:`collect` in this process (the two run side by side);
        with truth this process computes the CRLB meanwhile and the worker writes all.

        Raises:
            TypeError: ``result`` is not a Result, ``outdir`` not a path, or ``truths``
                not Truth records.
            RuntimeError: a job was submitted already (a worker writes one solve).
        """
        _check_job("submit", result, outdir, truths)
        if self._job is not None:
            raise RuntimeError("submit() twice: an OutputWorker writes the outputs of one solve")
        truths = list(truths) if truths is not None else None
        outdir = Path(outdir)
        self._here = (MCAP,) if self._conn is not None and truths is None else ()
        worker_part = None if not self._here else PLOTS
        self._job = (result, outdir, truths, worker_part)
        if self._conn is not None:
            # From a thread: the pipe holds less than one job, and the worker may still be
            # importing matplotlib, which would block this process until it is done.
            self._sender = threading.Thread(  # daemon: a second Ctrl-C must not wait on it
                target=self._send, args=(self._conn, self._job), daemon=True
            )
            self._sender.start()

    @staticmethod
    def _send(conn: Connection, job: tuple) -> None:
        try:
            conn.send(job)
        except OSError:  # the worker is gone: collect() reports it
            pass

    def collect(self, timeout_s: float = TIMEOUT_S) -> Rendered:
        """Wait for the outputs of the submitted job (or write them inline).

        Returns:
            ({file name: path} written, warning lines).
        """
        if self._job is None:
            raise RuntimeError("collect() before submit()")
        result, outdir, truths, _ = self._job
        if self._conn is None:
            return render(result, outdir, truths)
        here: Rendered = render(result, outdir, truths, only=self._here) if self._here else ({}, [])
        try:
            if self._conn.poll(timeout_s):
                paths, lines = self._conn.recv()
                self._collected = True
                return {**here[0], **paths}, [*here[1], *lines]
            warning = f"output worker did not finish within {timeout_s:g} s"
        except (EOFError, OSError):
            self._process.join(timeout=5.0)
            warning = f"output worker died (exit code {self._process.exitcode})"
        finally:
            self.close()
        lost = "plots" if self._here else "estimate.mcap and plots"
        return here[0], [*here[1], f"{warning}: {lost} not written"]

    def close(self) -> None:
        """Stop the worker and reap it: let it exit after a collected job, else kill it."""
        if self._process is not None:
            if self._collected:
                self._process.join(timeout=5.0)
            if self._process.is_alive():
                self._process.kill()
            self._process.join()
            self._process.close()
            self._process = None
        if self._sender is not None:  # fails at once if the worker was killed mid-job
            self._sender.join()
            self._sender = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> OutputWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
