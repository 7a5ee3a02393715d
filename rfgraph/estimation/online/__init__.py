"""Incremental (iSAM2) estimation while the team flies.

- :mod:`.estimator`: :class:`OnlineEstimator`, the facade (records in, the estimate now out);
- :mod:`.reorder`: the reorder buffer; :mod:`.window`: the iSAM2 window and its pending batch;
- :mod:`.emitters`: one :class:`EmitterTrack` per emitter, with its status;
- :mod:`.gate`: the innovation gate; :mod:`.alignment`: late PosePriors;
- receiver clocks (log format v1.1): :mod:`.clock_gauge` (the gauge's hold, decided as it
  flies), :mod:`.clock_sigmas` (how well each clock is known, for the gate and placement),
  :mod:`.clock_rows` (the clock tracks, rows kept as their states leave the window);
- :mod:`.replay`: a whole log through the estimator.
"""

from rfgraph.config import OnlineParams, SmootherParams
from rfgraph.estimation.online.alignment import MAX_ALIGNMENT_PRIORS, LateAlignment
from rfgraph.estimation.online.emitters import EmitterStatus, EmitterTrack, EmitterTracks
from rfgraph.estimation.online.estimator import (
    RECHECK_MIN_GAIN,
    RETIRED_SIGMA_M,
    STALL_SIGMA,
    TIE_IDS,
    Counters,
    EmitterState,
    Estimate,
    OnlineEstimator,
)
from rfgraph.estimation.online.gate import InnovationGate
from rfgraph.estimation.online.reorder import ReorderBuffer
from rfgraph.estimation.online.replay import frozen_heap, replay, stamp_scale_warning
from rfgraph.estimation.online.window import PendingBatch, Window

__all__ = [
    "MAX_ALIGNMENT_PRIORS",
    "RECHECK_MIN_GAIN",
    "RETIRED_SIGMA_M",
    "STALL_SIGMA",
    "TIE_IDS",
    "Counters",
    "EmitterState",
    "EmitterStatus",
    "EmitterTrack",
    "EmitterTracks",
    "Estimate",
    "InnovationGate",
    "LateAlignment",
    "OnlineEstimator",
    "OnlineParams",
    "PendingBatch",
    "ReorderBuffer",
    "SmootherParams",
    "Window",
    "frozen_heap",
    "replay",
    "stamp_scale_warning",
]
