"""One builder per factor family (as gtsfm's bundle adjuster builds one family at a time).

Each module turns one kind of record into a :class:`~rfgraph.graph.measurement.Measurement`
(once its keys are known) and a measurement into its GTSAM factor. A new measurement type is
a new kind (:mod:`rfgraph.graph.kinds`), a module here, and one line in each of
:data:`rfgraph.graph.assembler.MEASUREMENTS` and :data:`~rfgraph.graph.assembler.FACTORS`.

==================  ==================================================  ====================
module              records                                             factor
==================  ==================================================  ====================
``odometry``        Odometry increments between keyframes               ``BetweenFactorPose3``
``tdoa``            Tdoa                                                pseudo-range pair, or
                                                                        left to the caller
``range``           Range to an emitter                                 ``range_factor``
``peer_range``      Range to another drone                              ``peer_range_factor``
``altitude``        Altitude                                            ``altitude_factor``
``priors``          PosePrior, EmitterPrior, the gauge and weak anchor  ``PriorFactor*``
==================  ==================================================  ====================
"""

from __future__ import annotations

from dataclasses import dataclass

from rfgraph.config import RobustParams
from rfgraph.factors.noise import RobustKernel


@dataclass(frozen=True)
class Robust:
    """The robust kernel of the measurement factors, as the factor constructors take it."""

    robust: RobustKernel | None
    robust_k: float | None

    @classmethod
    def of(cls, params: RobustParams) -> Robust:
        return cls(None if params.kernel == "none" else params.kernel, params.kernel_k)
