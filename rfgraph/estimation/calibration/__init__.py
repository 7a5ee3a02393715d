"""Noise self-calibration: one variance scale per measurement group, estimated from the log.

- :mod:`.groups`: which group a measurement or a record belongs to, and stated sigmas scaled
  per group (what a calibrated solve and the simulator's misstated logs both use).
- :mod:`.rows`: the final graph of a batch solve as whitened linear rows, one group each.
- :mod:`.normal`: their weighted normal equations: solution, log-determinant and the exact
  hat diagonal (banded Cholesky and Takahashi's recursion; dense when there is no band).
- :mod:`.vce`: iterated variance-component estimation on those rows, with a prior per scale,
  the exact redundancy of each group and the Laplace evidence that guards the result.
- :mod:`.solve`: :func:`~.solve.calibrated_smooth`, the batch smoother wrapped from outside
  (stated solve, scales, re-solve with the scaled sigmas), and the ``noise.toml`` writer.

Nothing is imported here, so that the simulator can use :mod:`.groups` without GTSAM.
"""
