"""The output directory of a solve: made and checked before any work is done.

Imports nothing heavy (no NumPy, no GTSAM): ``rfgraph solve`` calls it before it forks its
output worker.
"""

from __future__ import annotations

import os
from pathlib import Path

from rfgraph.errors import OutputError


def prepare_outdir(outdir: str | os.PathLike[str]) -> Path:
    """Create the output directory (and its parents) and check that files can be made in it.

    Called before a solve, so that an unusable ``-o`` is one line at once, not a traceback
    after minutes of solving.

    Raises:
        OutputError: ``outdir`` (or a parent) is a file, or cannot be created or written to.
    """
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
