"""Online noise adaptation (opt-in, ``[online] adapt_noise``): a sigma scale per TDOA pair
and range link, learnt slowly from the estimator's own innovations.

Each TDOA or range the innovation gate accepts gives one sample of its group's variance
scale relative to the stated sigma:

    s = (innovation^2 - emitter spread - clock bias variance) / sigma^2 * k^2

(``sigma`` the measurement's sigma as assembled, which is ``k`` times the stated one, ``k``
the factor applied when the record came in; the spread is the emitter covariance projected
on the measurement). A sample is taken only where the group is well determined: the
measurement's own variance is at least ``adapt_min_share`` of the innovation's (a settled
emitter; an unsettled one's spread would be read as noise). The samples are averaged with
exponential forgetting (half-life ``adapt_half_life`` samples), and the scale applied to
new records of the group is the square root of that mean, once the group has
``adapt_min_samples`` samples, clipped to [1/5, 5]. Records already in the graph keep their
sigmas: the adaptation acts on what comes next, slowly, as the issue asked.

What it leaves out: the trajectory's uncertainty (the gate's, and small against the
emitter's while it matters), and the odometry, peer ranges and altitude, which the gate
does not see. The batch calibration (:mod:`rfgraph.estimation.calibration`) estimates all
groups from the whole log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rfgraph.estimation.calibration.groups import measurement_groups, scale_records
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement
from rfgraph.model import Range, Record, Tdoa

MAX_FACTOR = 5.0
"""The adapted sigma factor stays within [1 / MAX_FACTOR, MAX_FACTOR]."""
_ADAPTED = frozenset({MeasurementKind.TDOA, MeasurementKind.RANGE})


@dataclass
class _Group:
    mean: float = 1.0
    weight: float = 0.0
    samples: int = 0


class NoiseAdapter:
    """Per-group variance scales from accepted innovations (module docstring)."""

    def __init__(self, half_life: float, min_samples: int, min_share: float):
        self.decay = 0.5 ** (1.0 / max(half_life, 1.0))
        self.min_samples = min_samples
        self.min_share = min_share
        self.groups: dict[str, _Group] = {}
        self._applied: dict[str, float] = {}

    def observe(
        self, m: Measurement, innovation_m: float, spread_m2: float, bias_var_m2: float
    ) -> None:
        """One accepted TDOA or range: its innovation (m), the emitter's spread along it and
        the clock bias variance (m^2)."""
        if m.kind not in _ADAPTED:
            return
        names = measurement_groups(m)
        if len(names) != 1 or names[0] is None:
            return
        own = m.sigma_m * m.sigma_m
        if not own > 0.0 or own < self.min_share * (own + spread_m2 + bias_var_m2):
            return
        k = self._applied.get(names[0], 1.0)
        sample = (innovation_m * innovation_m - spread_m2 - bias_var_m2) / own * k * k
        g = self.groups.setdefault(names[0], _Group())
        g.weight = self.decay * g.weight + 1.0
        g.mean += (sample - g.mean) / g.weight
        g.samples += 1

    def factor(self, group: str) -> float:
        """The sigma factor applied to new records of ``group`` (1 until it is determined)."""
        g = self.groups.get(group)
        if g is None or g.samples < self.min_samples:
            return 1.0
        return min(max(math.sqrt(max(g.mean, 0.0)), 1.0 / MAX_FACTOR), MAX_FACTOR)

    def scaled(self, record: Record) -> Record:
        """``record`` with its group's current factor on its sigma (TDOA and emitter ranges;
        any other record as it is)."""
        if isinstance(record, Tdoa):
            group = "tdoa/" + "-".join(sorted((record.receiver_a, record.receiver_b)))
        elif isinstance(record, Range) and record.emitter is not None:
            group = f"range/{record.drone}-{record.emitter}"
        else:
            return record
        k = self.factor(group)
        self._applied[group] = k
        return record if k == 1.0 else scale_records([record], {group: k})[0]

    def report(self) -> dict[str, dict[str, float]]:
        """{group: {"scale": the factor now, "samples": n}} for the groups seen."""
        return {
            g: {"scale": self.factor(g), "samples": float(v.samples)}
            for g, v in sorted(self.groups.items())
        }
