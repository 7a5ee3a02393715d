"""The output directory of a solve: checked before any work, written aside, moved in whole.

The promise: an output directory holds one complete solve of one named log (its
``report.json`` says which), or no ``report.json`` at all. A solve therefore writes into a
staging directory inside the output directory (:class:`StagedOutput`,
``OUT/.partial-solve-<pid>-*``), and only once every file is there does
:meth:`StagedOutput.commit` remove the previous solve's ``report.json``, then its other
outputs, move the new files in and the new ``report.json`` last. A solve interrupted before
that leaves the previous solve untouched (complete, and naming its own log); one interrupted
during the moves leaves no ``report.json``; either way the staging directory of a dead
process is removed by the next solve into the same directory.

The staging directory is inside the output directory, not beside it, so that a solve needs
write access to nothing but its output directory (``-o /tmp`` must not need to write ``/``),
and so that files of the user's in it (notes, the input log itself) are never moved or
deleted: only the outputs a solve writes are replaced.

Imports nothing heavy (no NumPy, no GTSAM): ``rfgraph solve`` uses it before it forks its
output worker, and the worker uses :func:`write_atomically`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from rfgraph.errors import OutputError

REPORT = "report.json"

OUTPUT_FILES = (
    "trajectories.csv",
    "emitters.csv",
    "clocks.csv",
    "estimate.mcap",
    "top_view.png",
    "errors_over_time.png",
)
"""The outputs with fixed names besides ``report.json`` (``trajectory_<drone>.tum`` aside)."""

TUM_GLOB = "trajectory_*.tum"

PARTIAL_PREFIX = ".partial-"
"""An output is written as ``.partial-<name>`` and renamed when complete, so a file under
its own name is always whole (an interrupted write leaves only hidden partial files)."""

STAGING_PREFIX = ".partial-solve-"
"""A solve's staging directory is ``OUT/.partial-solve-<pid>-<random>``."""


def prepare_outdir(outdir: str | os.PathLike[str]) -> Path:
    """Create the output directory (and its parents) and check that files can be made in it.

    Called before a solve, so that an unusable ``-o`` is one line at once, not a traceback
    after minutes of solving.

    Raises:
        OutputError: ``outdir`` is empty, or it (or a parent) is a file, or it cannot be
            created or written to.
    """
    if not isinstance(outdir, str | os.PathLike):
        raise TypeError(f"output directory must be a path, got {type(outdir).__name__}")
    if not os.fspath(outdir):  # Path("") is ".": an empty -o would write into the cwd
        raise OutputError("output directory is an empty string: name a directory")
    out = Path(outdir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"output directory {out} is an existing file") from None
    except NotADirectoryError:
        raise OutputError(f"output directory {out}: a parent of it is a file") from None
    except OSError as exc:
        raise OutputError(f"cannot create output directory {out}: {exc.strerror}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write to output directory {out}: permission denied")
    return out


def prepare_output_file(path: str | os.PathLike[str]) -> Path:
    """Check that ``path`` can be written as a file (its parents are created).

    Raises:
        OutputError: ``path`` is empty or an existing directory, a parent is a file, or the
            parent cannot be created or written to.
    """
    if not isinstance(path, str | os.PathLike):
        raise TypeError(f"output file must be a path, got {type(path).__name__}")
    if not os.fspath(path):
        raise OutputError("output file is an empty string: name a file")
    out = Path(path)
    if out.is_dir():
        raise OutputError(f"output file {out} is an existing directory: name a file in it")
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise OutputError(f"output file {out}: a parent of it is a file") from None
    except OSError as exc:
        raise OutputError(f"cannot create directory {parent}: {exc.strerror}") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write to directory {parent}: permission denied")
    return out


def write_atomically(path: Path, write: Callable[[Path], Any]) -> Path:
    """Call ``write(partial_path)`` and rename its file to ``path`` once it is complete.

    The partial file (``.partial-<name>``, same suffix, so writers that go by the suffix
    still work) is removed if ``write`` fails.
    """
    partial = path.with_name(PARTIAL_PREFIX + path.name)
    try:
        write(partial)
        os.replace(partial, path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    return path


def clear_outputs(outdir: str | Path) -> list[Path]:
    """Remove the outputs of an earlier solve from ``outdir``.

    ``report.json`` goes first: without it the directory does not claim a complete solve.
    Then the other outputs (:data:`OUTPUT_FILES`, every ``trajectory_*.tum``, partial
    files), which would otherwise outlive a solve that does not write them (an older
    ``errors_over_time.png`` after a solve without truth, the TUM file of a drone no longer
    there). Nothing else in the directory is touched (staging directories are directories).

    Returns:
        The files removed.
    """
    out = Path(outdir)
    stale = [out / n for n in (REPORT, *OUTPUT_FILES)]
    stale += sorted(out.glob(TUM_GLOB)) + sorted(out.glob(PARTIAL_PREFIX + "*"))
    removed = []
    for path in stale:
        if path.is_file() or path.is_symlink():
            path.unlink()
            removed.append(path)
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True  # another user's process, or not a pid: leave it
    return True


def remove_dead_stages(outdir: Path) -> list[Path]:
    """Remove the staging directories in ``outdir`` whose process is gone (a killed solve).

    Returns:
        The directories removed.
    """
    removed = []
    for stage in sorted(outdir.glob(STAGING_PREFIX + "*")):
        pid_text = stage.name[len(STAGING_PREFIX) :].split("-", 1)[0]
        if not stage.is_dir() or stage.is_symlink():
            continue
        if pid_text.isdigit() and _pid_alive(int(pid_text)):
            continue  # a solve into the same directory that is still running
        shutil.rmtree(stage, ignore_errors=True)
        removed.append(stage)
    return removed


class StagedOutput:
    """The staging directory of one solve into ``outdir``; use as a context manager.

    ``with StagedOutput(out) as stage:`` checks ``out`` (:func:`prepare_outdir`), removes the
    staging directories of dead solves, and makes ``stage.path``; the solve writes its files
    there, then calls :meth:`commit`. Leaving the block removes the staging directory, so an
    exception (or Ctrl-C) leaves the directory's previous solve as it was.
    """

    def __init__(self, outdir: str | os.PathLike[str]) -> None:
        self.outdir = prepare_outdir(outdir)
        self.path: Path = Path()  # set by __enter__

    def __enter__(self) -> StagedOutput:
        remove_dead_stages(self.outdir)
        self._check_nothing_in_the_way()
        try:
            made = tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=self.outdir)
        except OSError as exc:
            raise OutputError(f"cannot write to output directory {self.outdir}: "
                              f"{exc.strerror}") from None  # fmt: skip
        self.path = Path(made)
        return self

    def _check_nothing_in_the_way(self) -> None:
        """An output name taken by a directory is an error now, not after the solve."""
        for name in (REPORT, *OUTPUT_FILES):
            target = self.outdir / name
            if target.is_dir() and not target.is_symlink():
                raise OutputError(f"{target} is a directory: it is in the way of an output")

    def commit(self) -> dict[str, Path]:
        """Replace the directory's previous solve by the staged files, ``report.json`` last.

        Returns:
            {file name: path in the output directory} of every file moved in.

        Raises:
            OutputError: a file cannot be moved into place (the directory is then left
                without ``report.json``).
        """
        names = sorted(p.name for p in self.path.iterdir())
        ordered = [n for n in names if n != REPORT] + ([REPORT] if REPORT in names else [])
        try:
            with _locked(self.outdir):
                clear_outputs(self.outdir)  # report.json first
                for name in ordered:
                    os.replace(self.path / name, self.outdir / name)
        except OSError as exc:
            where = exc.filename or self.outdir
            raise OutputError(f"cannot write {where}: {exc.strerror or exc}") from None
        return {name: self.outdir / name for name in ordered}

    def __exit__(self, *exc: object) -> None:
        shutil.rmtree(self.path, ignore_errors=True)


@contextlib.contextmanager
def _locked(outdir: Path) -> Iterator[None]:
    """Hold an advisory lock on ``outdir`` (where there is one), so that two solves that
    commit into the same directory at once do not interleave their files."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover  (Windows: no advisory locks here)
        yield
        return
    fd = os.open(outdir, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)
