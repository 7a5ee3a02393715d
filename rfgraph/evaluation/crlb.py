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
    are left out. Raises RuntimeError from GTSAM if the model itself is singular.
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
    marg = gtsam.Marginals(graph, values)
    return {e: np.asarray(marg.marginalCovariance(asm.emitter_key_of(e))) for e in emitter_truth}


def crlb_sigma_m(cov: np.ndarray) -> float:
    """RMS position bound sqrt(trace(cov)) in metres (the bound on the RMS 3-D error)."""
    return float(np.sqrt(np.trace(cov)))
