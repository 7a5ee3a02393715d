"""The factor graph: records in, GTSAM variables and factors with their measurement metadata
out (shared by the batch smoother, the online estimator and the CRLB).

==================  ===========================================================================
module              what it holds
==================  ===========================================================================
``keys``            variable keys, one documented letter per variable type
``kinds``           :class:`~rfgraph.graph.kinds.MeasurementKind` (a ``StrEnum``)
``measurement``     the graph rows' metadata (``Measurement``), new poses, ``Assembled``
``poses``           poses from records, interpolation at constant twist
``track``           one drone's keyframes and odometry (``DroneTrack``)
``keyframes``       dense / sparse keyframe strategies: where a measurement attaches
``frames``          odometry frames into the base frame, the gauge, the weak anchor
``builders/``       one builder per factor family (odometry, TDOA, range, peer range,
                    altitude, priors)
``assembler``       :class:`~rfgraph.graph.assembler.GraphAssembler`, the facade, with
                    ``for_batch`` / ``for_online`` / ``for_crlb``
==================  ===========================================================================

A new kind of measurement: a member of ``MeasurementKind``, a module in ``builders/`` (its
``measurement`` and ``factor``), and its line in ``assembler.MEASUREMENTS`` / ``FACTORS``.
"""
