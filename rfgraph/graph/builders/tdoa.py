"""TDOA: a pair's measurement, and its factor in one of two forms.

- :data:`PSEUDORANGE` (the batch smoother, the CRLB): two C++ range factors sharing an offset
  variable (:func:`rfgraph.factors.tdoa_pseudorange_factors`), no Python callback; whoever adds
  them also inserts the offset (:meth:`GraphAssembler.offset_initial`) and removes it with them.
- :data:`CALLER_BUILT` (the online estimator): no factor per measurement; the caller groups
  the pairs of one emission and builds them as one factor with :func:`emission_factor`.

A TDOA that reads receiver clocks (``Measurement.clock_reads``, log format v1.1) is one
:func:`clock_factor` in either form.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import gtsam

from rfgraph import factors as F
from rfgraph.graph.builders import Robust
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Levers, Measurement
from rfgraph.model import Tdoa


def measurement(r: Tdoa, keys: tuple[int, ...], levers: Levers, sigma_m: float) -> Measurement:
    ids = {"emitter": r.emitter, "receiver_a": r.receiver_a, "receiver_b": r.receiver_b}
    return Measurement(
        MeasurementKind.TDOA, r.stamp, ids, keys, r.emitter, r.range_difference_m, sigma_m, None,
        levers,
    )  # fmt: skip


@dataclass(frozen=True)
class TdoaForm:
    """How the assembler turns a TDOA into factors (see the module docstring)."""

    name: str
    needs_offset: bool
    """Whether each TDOA gets an offset variable (``Measurement.offset_key``)."""

    def factor(
        self, m: Measurement, emitter_key: int, robust: Robust
    ) -> gtsam.NonlinearFactorGraph | gtsam.CustomFactor | None:
        if m.clock_reads:
            return clock_factor(m, emitter_key, robust)
        if not self.needs_offset:
            return None
        k = m.pose_keys
        if m.offset_key is None:  # the assembler gives each TDOA one in this form
            raise ValueError(f"pseudo-range TDOA at stamp {m.stamp} has no offset key")
        return F.tdoa_pseudorange_factors(
            k[0], k[1], emitter_key, m.offset_key, m.value, m.sigma_m,
            robust=robust.robust, robust_k=robust.robust_k, body_t_antenna=m.levers or None,
        )  # fmt: skip


def clock_factor(m: Measurement, emitter_key: int, robust: Robust) -> gtsam.CustomFactor:
    """A TDOA between receivers on their own clocks: :func:`rfgraph.factors.tdoa_clock_factor`
    on the measurement's clock reads (a Python factor in either form: no GTSAM C++ factor has
    this model, and the pseudo-range form's offset cannot carry a sum of clock states)."""
    k = m.pose_keys
    return F.tdoa_clock_factor(
        k[0], k[1], emitter_key, m.value, m.sigma_m,
        clock_a=m.clock_reads[0], clock_b=m.clock_reads[1],
        robust=robust.robust, robust_k=robust.robust_k, body_t_antenna=m.levers or None,
    )  # fmt: skip


PSEUDORANGE = TdoaForm("pseudorange", needs_offset=True)
CALLER_BUILT = TdoaForm("caller_built", needs_offset=False)


def emission_factor(
    group: Sequence[Measurement], emitter_key: int, robust: Robust
) -> gtsam.CustomFactor:
    """The TDOA pairs of one emission (same emitter, same stamp) as one
    :func:`rfgraph.factors.tdoa_pairs_factor`: a pose shared by its pairs is read once, one
    Python callback instead of one per pair."""
    return F.tdoa_pairs_factor(
        # a TDOA measurement has two pose keys, (a, b)
        cast(list[tuple[int, int]], [m.pose_keys for m in group]),
        emitter_key,
        [m.value for m in group],
        [m.sigma_m for m in group],
        robust=robust.robust,
        robust_k=robust.robust_k,
        body_t_antenna=[m.levers or None for m in group],
    )
