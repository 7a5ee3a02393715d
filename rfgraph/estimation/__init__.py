"""Estimation: emitter placement, the posterior check, the solver, the batch smoother and the
online (iSAM2) estimator."""
