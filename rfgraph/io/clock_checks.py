"""Reader checks of the v1.1 clock records that need the whole log (one counted warning each).

What a single message gets wrong (a negative density, a ClockOffset against itself) is its
schema's and its record's business; a Clock or ClockOffset naming a drone without Odometry is
dropped like any record (:func:`rfgraph.io.reader._check_ids`). What is left for this pass is
what is legal but deserves to be said: a prior that says nothing, and a ClockOffset between
receivers that both keep the base clock. Whether the clocks are observable at all (one
emitter, no sync) is the estimator's to report.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from rfgraph.model import Clock, ClockOffset, Record

Warn = Callable[[str, str], None]
"""``warn(warning class, line)``: the reader's counted warnings."""


def check_clock_records(records: Sequence[Record], warn: Warn) -> None:
    """Warn about null-sigma Clock priors and ClockOffsets that measure nothing.

    Args:
        records: the kept records of a log, in any order.
        warn: called once per finding with its warning class and a one-line explanation.
    """
    clocked = {r.drone for r in records if isinstance(r, Clock)}
    for r in records:
        if isinstance(r, Clock):
            for what, sigma in (("offset", r.offset_sigma_s), ("rate", r.drift_sigma)):
                if sigma is None:
                    name = "offset_sigma" if what == "offset" else "drift_sigma"
                    warn(
                        f"Clock with a null {name}",
                        f"Clock of {r.drone} at {r.stamp:.3f} s has a null {name}: nothing is "
                        f"known of its {what}; only the other receivers' clocks and "
                        "ClockOffsets can tell it",
                    )
        elif isinstance(r, ClockOffset):
            named = [r.drone] if r.peer is None else [r.drone, r.peer]
            if not any(d in clocked for d in named):
                against = "the base clock" if r.peer is None else r.peer
                warn(
                    "ClockOffset between receivers on the base clock",
                    f"ClockOffset of {r.drone} against {against} at {r.stamp:.3f} s: no Clock "
                    f"message for {' or '.join(named)}, so both keep the base clock and it "
                    "measures nothing",
                )
