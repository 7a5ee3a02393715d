"""The Cramér-Rao bound of a flight: the same graph linearised at the ground truth.

For evaluation only (it reads Truth records; the estimators never do). With Gaussian noise the
marginal covariance of the model's information matrix at the true values is the bound on any
unbiased estimator's covariance. FDOA's velocity nuisance variables (log format v1.2) are
linearised at their measured values: Truth carries no velocity, and the bound moves by the
velocity error's share of the speed (0.05 in 10 m/s: 0.5 %).
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from rfgraph.config import RobustParams, SmootherParams
from rfgraph.evaluation.metrics import usable_truth
from rfgraph.graph.assembler import GraphAssembler
from rfgraph.graph.keys import point_in
from rfgraph.graph.poses import pose3, pose_at
from rfgraph.model import Odometry, PosePrior, Record, Truth


def crlb(records: list[Record], params: SmootherParams | None = None) -> dict[str, np.ndarray]:
    """Per-emitter 3x3 CRLB covariance (m^2) of the flight's measurement model.

    Needs Truth of every emitter and of every drone with orientation; emitters without truth
    are left out. Raises RuntimeError from GTSAM if the model itself is singular. With
    receiver clocks the marginals are computed by QR (:func:`emitter_marginals_qr`).
    """
    p = params or SmootherParams()
    p = dataclasses.replace(p, robust=RobustParams(kernel="none", gate_sigmas=0.0))
    truths = [r for r in records if isinstance(r, Truth) and usable_truth(r)]
    drone_truth: dict[str, tuple[list[float], list[gtsam.Pose3]]] = {}
    emitter_truth: dict[str, np.ndarray] = {}
    for t in truths:
        if t.emitter is not None:
            emitter_truth[t.emitter] = np.asarray(t.base_p_m)
        elif t.drone is not None and t.base_q_xyzw is not None:  # no emitter: has a drone
            s, ps = drone_truth.setdefault(t.drone, ([], []))
            s.append(t.stamp)
            ps.append(pose3(t.base_p_m, t.base_q_xyzw))
    asm = GraphAssembler.for_crlb(p)
    asm.expect_priors(
        [r for r in records if isinstance(r, PosePrior)],
        [r for r in records if isinstance(r, Odometry)],
    )
    asm.expect_clocks(records)
    for e in emitter_truth:
        asm.emitter_key_of(e)
        asm.place_emitter(e)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    tdoas = []
    meas = sorted((r for r in records if not isinstance(r, Truth)), key=lambda r: r.stamp)
    for r in meas:
        out = asm.add(r)
        for np_ in out.poses:
            stamps, truth = drone_truth[np_.drone]
            values.insert(np_.key, pose_at(stamps, truth.__getitem__, np_.stamp))
        for key, value in out.values:  # clock states: they enter linearly, any value will do
            values.insert(key, value)
        for f, m in out.factors:
            if f is None:  # pragma: no cover
                raise ValueError(f"no factor for a {m.kind} measurement (pseudo-range form)")
            if m.emitter is None or m.emitter in emitter_truth:
                graph.push_back(f)
                if m.offset_key is not None:
                    tdoas.append((m.offset_key, m))
                if m.new_variable is not None:  # an FDOA's velocity: at the measured value
                    values.insert(m.new_variable[0], np.asarray(m.new_variable[1]))
    asm.finish()
    for e, pos in emitter_truth.items():
        values.insert(asm.emitter_key_of(e), pos)
    for key, m in tdoas:  # the offsets do not change the bound (they enter linearly)
        values.insert(key, asm.offset_initial(m, lambda k: point_in(values, k)))
    keys = {e: asm.emitter_key_of(e) for e in emitter_truth}
    if asm.clocks.clocks:  # receiver clocks: Cholesky of the information breaks down (below)
        return emitter_marginals_qr(graph, values, keys)
    marg = gtsam.Marginals(graph, values)
    return {e: np.asarray(marg.marginalCovariance(k)) for e, k in keys.items()}


def emitter_marginals_qr(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: dict[str, int]
) -> dict[str, np.ndarray]:
    """The emitters' marginal covariances by QR: every other variable eliminated from the
    Jacobian (COLAMD order, the emitters constrained last), the emitters' joint information
    left is their exact Schur complement, inverted densely.

    Why, with receiver clocks: ``gtsam.Marginals`` factors the information matrix by Cholesky,
    which squares the Jacobian's condition number. With FDOA reading the clock-rate states the
    clocks' wander states become nearly degenerate (seed 1 of the default 120 s TCXO flight:
    the smallest diagonal of QR's R 0.013 with FDOA, 3.2 without; ``max/min`` 1.7e5 against
    7.3e3), and Cholesky stopped at a non-positive pivot near the end of the chain
    ("indeterminate near x(d1, 2133)") on a system QR solves; where both work they agree to
    6 digits (``docs/decisions.md``, 2026-12-16).

    Raises:
        RuntimeError: an emitter no factor informs, or the emitters' information not
            positive definite (the model itself singular), as ``gtsam.Marginals`` would.
    """
    lin = graph.linearize(values)
    last = sorted(keys.values())
    order = gtsam.Ordering.ColamdConstrainedLastGaussianFactorGraph(lin, gtsam.KeyVector(last))
    front = gtsam.Ordering()
    for i in range(order.size() - len(last)):
        front.push_back(order.at(i))
    _, rest = lin.eliminatePartialMultifrontal(front, gtsam.EliminateQR)
    left = sorted(int(k) for k in rest.keyVector())  # hessian()'s columns: sorted keys
    if left != last:
        raise RuntimeError("Indeterminate linear system: an emitter has no information")
    info, _ = rest.hessian()
    dims = [3] * len(last)
    if info.shape != (sum(dims), sum(dims)) or not np.all(np.isfinite(info)):
        raise RuntimeError("Indeterminate linear system: the emitters' information is not 3-D")
    try:
        np.linalg.cholesky(info)
    except np.linalg.LinAlgError as exc:
        raise RuntimeError(
            "Indeterminate linear system: the emitters' information (QR) is not positive definite"
        ) from exc
    cov = np.linalg.inv(info)
    at = {k: 3 * i for i, k in enumerate(last)}
    return {e: cov[at[k] : at[k] + 3, at[k] : at[k] + 3].copy() for e, k in keys.items()}


def crlb_sigma_m(cov: np.ndarray) -> float:
    """RMS position bound sqrt(trace(cov)) in metres (the bound on the RMS 3-D error)."""
    return float(np.sqrt(np.trace(cov)))
