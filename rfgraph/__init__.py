"""rfgraph: factor-graph cooperative localisation of drone teams from RF TDOA and ranges.

The public API in a few names::

    import rfgraph
    log = rfgraph.open_log("flight.mcap")        # typed, validated records
    result = rfgraph.smooth(log)                  # offline batch smoothing
    est = rfgraph.OnlineEstimator()               # incremental (iSAM2) estimation
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rfgraph.errors import RfgraphError

__version__ = "0.1.0"

_LAZY = {
    "open_log": ("rfgraph.io", "open_log"),
    "FlightLog": ("rfgraph.io", "FlightLog"),
    "smooth": ("rfgraph.estimation.batch", "smooth"),
    "SmootherParams": ("rfgraph.config", "SmootherParams"),
    "Result": ("rfgraph.results", "Result"),
    "OnlineEstimator": ("rfgraph.estimation.online", "OnlineEstimator"),
}

__all__ = [
    "FlightLog",
    "OnlineEstimator",
    "Result",
    "RfgraphError",
    "SmootherParams",
    "__version__",
    "open_log",
    "smooth",
]

if TYPE_CHECKING:  # pragma: no cover
    from rfgraph.config import SmootherParams
    from rfgraph.estimation.batch import smooth
    from rfgraph.estimation.online import OnlineEstimator
    from rfgraph.io import FlightLog, open_log
    from rfgraph.results import Result


def __getattr__(name: str) -> Any:
    # Lazy so that `import rfgraph` stays cheap (gtsam is imported only when needed).
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'rfgraph' has no attribute {name!r}")
