"""The innovation gate: a measurement is rejected when it disagrees with the estimate.

The innovation is the measurement minus what the current trajectories and emitter position
predict (:func:`rfgraph.estimation.shared.predicted`, plus the receiver clocks' bias of a
clocked TDOA); its sigma combines the measurement's
with the emitter's position covariance along the gradient. Trajectory uncertainty is left
out: it is small against the emitters' while these are unsettled, when the gate matters.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rfgraph.estimation.fdoa_placement import predicted_fdoa
from rfgraph.estimation.shared import PositionOf, predicted
from rfgraph.graph.assembler import Measurement, MeasurementKind
from rfgraph.results import RejectedMeasurement


class InnovationGate:
    """The gate's threshold and the measurements it rejected so far."""

    def __init__(self, gate_sigmas: float):
        self.gate_sigmas = gate_sigmas
        self.rejected: list[RejectedMeasurement] = []
        self.last: tuple[float, float] = (0.0, 0.0)
        """The last measurement's innovation (m or m/s) and its emitter spread (squared)."""

    def rejects(
        self,
        m: Measurement,
        base_p_emitter_m: np.ndarray,
        covariance_m2: np.ndarray,
        position_of: PositionOf,
        pose_of: Callable[[int], np.ndarray] | None = None,
        *,
        bias_m: float = 0.0,
        bias_sigma_m: float = 0.0,
    ) -> bool:
        """True (and recorded) when TDOA, range or FDOA ``m`` is beyond ``gate_sigmas`` of
        what its emitter at ``base_p_emitter_m`` (covariance ``covariance_m2``) predicts; an
        FDOA needs ``pose_of`` (a pose key's 4x4 ``base_T_body``: it rotates velocities).
        ``bias_m`` (m) is the receiver clocks' bias of a TDOA at the current estimate
        (:func:`rfgraph.estimation.shared.clock_bias_m`), whose sigma ``bias_sigma_m`` (m)
        widens the gate (:mod:`rfgraph.estimation.online.clock_sigmas`)."""
        g: np.ndarray | None
        if m.kind == MeasurementKind.FDOA:
            if pose_of is None:
                raise ValueError("an FDOA is gated with the poses (pose_of), not positions")
            pred, g = predicted_fdoa(m, pose_of, base_p_emitter_m)
        else:
            pred, g = predicted(m, position_of, base_p_emitter_m)
        pred += bias_m
        spread = 0.0 if g is None else float(g @ covariance_m2 @ g)
        self.last = (float(pred - m.value), spread)
        innovation_sigma = np.sqrt(m.sigma_m**2 + spread + bias_sigma_m**2)
        r = abs(pred - m.value) / innovation_sigma
        rejected = bool(r > self.gate_sigmas)
        if rejected:
            self.rejected.append(RejectedMeasurement(m.kind, m.stamp, dict(m.ids), float(r)))  # type: ignore[arg-type]
        return rejected

    def forget(self, emitter: str) -> None:
        """Drop the rejections of an emitter that is placed again (judged anew)."""
        self.rejected[:] = [r for r in self.rejected if r.ids.get("emitter") != emitter]

    def kept(self, measurements: list[Measurement]) -> list[Measurement]:
        """The measurements among ``measurements`` that the gate did not reject."""
        rejected = {(r.kind, r.stamp, tuple(sorted(r.ids.items()))) for r in self.rejected}
        return [
            m
            for m in measurements
            if (m.kind, m.stamp, tuple(sorted(m.ids.items()))) not in rejected
        ]
