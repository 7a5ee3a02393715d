"""Measurement models of rfgraph as GTSAM factors (installed as ``rfgraph.factors``).

Variables: drone poses are ``gtsam.Pose3`` (tangent ``[rotation, translation]``), emitters
``gtsam.Point3``. A receiver's antenna is the pose's translation unless ``body_t_antenna``
(metres, body frame) is given. Every residual is in metres and ``sigma_m`` is its standard
deviation; ``robust`` / ``robust_k`` select an optional kernel (:mod:`.noise`).

===============================  ================================================  ===============
constructor                      residual (metres)                                 implementation
===============================  ================================================  ===============
``tdoa_pseudorange_factors``     ``|e - p_a| + b - tdoa_m`` and ``|e - p_b| + b``  C++ (GTSAM) x 2
                                 (offset ``b`` minimised out: the next line)
``tdoa_factor``                  ``(|e - p_a| - |e - p_b|) - tdoa_m``              Python
``tdoa_pairs_factor``            the same for any pairs (a_i, b_i), i = 1..n       Python, 1 call
``range_factor``                 ``|e - p| - range_m``                             C++ (GTSAM)
``peer_range_factor``            ``|p_a - p_b| - range_m``                         C++ unless 2 arms
``altitude_factor``              ``p_z - altitude_m``                              C++ unless arm
``tdoa_clock_factor``            ``tdoa_factor``'s plus ``c(δ_a(t) - δ_b(t))``     Python
``clock_*_factor``               receiver clocks (v1.1): see :mod:`.clock`         C++ (GTSAM)
``fdoa_factor``                  ``ṙ_a − ṙ_b (+ c·β_a − c·β_b) − rate_m_s`` (m/s)  Python
``velocity_prior_factor``        an odometry velocity, body frame (m/s)            C++ (GTSAM)
===============================  ================================================  ===============

The batch smoother and the CRLB use ``tdoa_pseudorange_factors`` (the same cost as
``tdoa_factor``, without a Python callback; see its docstring and ``benchmarks/factors.py``),
the online estimator ``tdoa_pairs_factor`` (one per emission).

LINEARISATION_MEMO: the Python factors the online estimator uses (``tdoa_pairs_factor``, and
``peer_range_factor`` with two lever arms) keep their last linearisation and return it when
called again at bit-identical inputs (compared as bytes, which the garbage collector never
walks). iSAM2's batch steps (an update that touches most of the
window) re-linearise every factor at the current linearisation point, most of whose variables
have not moved since: those calls cost a read of the inputs instead of the model.

Each model also has a pure NumPy ``*_residual(s)_and_jacobian(s)`` function (no GTSAM needed;
poses as 4x4 matrices) so that other code, e.g. an emitter initialiser, reuses the exact model.
"""

from rfgraph.factors.altitude import altitude_factor, altitude_residual_and_jacobian
from rfgraph.factors.antenna import MIN_DISTANCE_M
from rfgraph.factors.clock import (
    clock_mean_factor,
    clock_offset_factor,
    clock_prior_factor,
    clock_reading_prior_factor,
    clock_transition_factor,
    clock_wander_start_factor,
    tdoa_clock_factor,
    tdoa_clock_residual_and_jacobians,
)
from rfgraph.factors.fdoa import (
    fdoa_factor,
    fdoa_residual_and_jacobians,
    rate_difference_m_s,
    rate_sigma_m_s,
    velocity_prior_factor,
)
from rfgraph.factors.noise import DEFAULT_ROBUST_K, RobustKernel, noise_model
from rfgraph.factors.peer_range import peer_range_factor, peer_range_residual_and_jacobians
from rfgraph.factors.range import range_factor, range_residual_and_jacobians
from rfgraph.factors.tdoa import (
    tdoa_emission_residuals_and_jacobians,
    tdoa_factor,
    tdoa_offset_initial,
    tdoa_pairs_factor,
    tdoa_pseudorange_factors,
    tdoa_residual_and_jacobians,
)

__all__ = [
    "DEFAULT_ROBUST_K",
    "MIN_DISTANCE_M",
    "RobustKernel",
    "altitude_factor",
    "altitude_residual_and_jacobian",
    "clock_mean_factor",
    "clock_offset_factor",
    "clock_prior_factor",
    "clock_reading_prior_factor",
    "clock_transition_factor",
    "clock_wander_start_factor",
    "fdoa_factor",
    "fdoa_residual_and_jacobians",
    "noise_model",
    "peer_range_factor",
    "peer_range_residual_and_jacobians",
    "range_factor",
    "range_residual_and_jacobians",
    "rate_difference_m_s",
    "rate_sigma_m_s",
    "tdoa_clock_factor",
    "tdoa_clock_residual_and_jacobians",
    "tdoa_emission_residuals_and_jacobians",
    "tdoa_factor",
    "tdoa_offset_initial",
    "tdoa_pairs_factor",
    "tdoa_pseudorange_factors",
    "tdoa_residual_and_jacobians",
    "velocity_prior_factor",
]
