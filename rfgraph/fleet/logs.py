"""Which logs a fleet is, and the output sub-directory of each.

``rfgraph solve`` takes log files, directories (their ``*.mcap`` files) and glob patterns,
in any mix. Paths are made absolute here, in the process that was given them: a worker
elsewhere (another process, another machine of a Dask cluster) has another working directory,
so a relative path would name another file there or none.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from rfgraph.errors import FleetError

LOG_SUFFIX = ".mcap"
"""The files of a directory that are logs."""

RESERVED = frozenset({"fleet.csv", "fleet.json"})
"""Names in the output directory that belong to the fleet, not to one log."""

_GLOB_CHARS = frozenset("*?[")


def is_pattern(text: str) -> bool:
    """Whether an argument is a glob pattern rather than a path."""
    return any(c in _GLOB_CHARS for c in text)


def is_fleet(inputs: Sequence[str | os.PathLike[str]]) -> bool:
    """Whether these arguments name a fleet (several logs, a directory or a pattern) rather
    than one log file."""
    if len(inputs) != 1:
        return True
    text = os.fspath(inputs[0])
    return Path(text).is_dir() or (is_pattern(text) and not Path(text).exists())


def find_logs(inputs: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """The absolute log paths the arguments name, in the order given; a directory's and a
    pattern's sorted. A log named twice is kept once (its first place). A file that does not
    exist is kept: its solve fails with the reader's message, on its own row.

    Raises:
        FleetError: a directory without any ``*.mcap`` file, a pattern that matches no file,
            or no argument at all.
    """
    found: list[Path] = []
    for item in inputs:
        text = os.fspath(item)
        path = Path(text)
        if path.is_dir():
            logs = sorted(p for p in path.iterdir() if p.suffix == LOG_SUFFIX and p.is_file())
            if not logs:
                raise FleetError(f"no {LOG_SUFFIX} log in directory {text}")
            found.extend(logs)
        elif is_pattern(text) and not path.exists():
            matches = sorted(Path(m) for m in glob.glob(text, recursive=True))
            logs = [m for m in matches if m.is_file()]
            if not logs:
                raise FleetError(f"no log file matches {text}")
            found.extend(logs)
        else:
            found.append(path)
    if not found:
        raise FleetError("no log given")
    unique: dict[Path, None] = {}
    for p in found:
        unique.setdefault(p.absolute(), None)
    return list(unique)


def output_names(logs: Sequence[Path]) -> list[str]:
    """One sub-directory name per log: its stem, with ``-2``, ``-3``, ... added in order
    when two logs share a stem (compared without case: some file systems ignore it)."""
    taken = {name.lower() for name in RESERVED}
    names = []
    for log in logs:
        stem = log.stem or "log"
        name, n = stem, 1
        while name.lower() in taken:
            n += 1
            name = f"{stem}-{n}"
        taken.add(name.lower())
        names.append(name)
    return names
