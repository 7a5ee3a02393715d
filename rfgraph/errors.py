"""The project's exception tree: one root, one subclass per area.

Exceptions are for bad input. "Did not converge" or "this emitter is not observable" are
results (statuses in :class:`rfgraph.results.Result`), never
exceptions. Every message is one
line built from the bad value and where it was found, so the CLI can print it as is.
"""

from __future__ import annotations


class RfgraphError(Exception):
    """Root of every error rfgraph raises on purpose (bad input, bad configuration)."""


class LogError(RfgraphError):
    """A flight log that cannot be opened or read (missing, empty, not MCAP)."""


class RecordError(RfgraphError):
    """A measurement record with a bad value (NaN, negative sigma, wrong shape, bad id)."""


class GeometryError(RfgraphError):
    """Degenerate or insufficient input to a closed-form geometry solver."""


class ConfigError(RfgraphError):
    """A bad parameter or configuration file."""


class OutputError(RfgraphError):
    """An output directory or file that cannot be written (a file in the way, no permission,
    a full disk)."""


class EstimationError(RfgraphError):
    """Input that leaves nothing to estimate (for example a log without any odometry)."""


class FleetError(RfgraphError):
    """A fleet of logs that cannot be run: no log matches, a Dask scheduler out of reach,
    some logs of the fleet failed (each has its row)."""


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message for a one-line report (GTSAM's messages
    start with a newline and run on for a page), or the exception's type name if it has
    none."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class LiveError(RfgraphError):
    """A live stream that cannot be started (its port in use, a host it cannot bind)."""
