"""The CRLB's QR marginals (rfgraph.evaluation.crlb.emitter_marginals_qr), used with receiver
clocks: equal to GTSAM's Cholesky marginals, singular models refused, and the TCXO+FDOA
flight where Cholesky broke down bounded."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from rfgraph.datasets import preset, simulate
from rfgraph.datasets.clocks import clock_class
from rfgraph.evaluation.crlb import crlb, crlb_sigma_m, emitter_marginals_qr
from rfgraph.model import Fdoa


def _range_graph(pinned: bool = True) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Two points ranged from a chain of five poses (the first held by a prior)."""
    rng = np.random.default_rng(4)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    poses = [gtsam.Pose3(gtsam.Rot3.Rz(0.3 * i), np.array([10.0 * i, 3.0 * i * i, 2.0 * (i % 2)]))
             for i in range(5)]  # fmt: skip
    for i, p in enumerate(poses):
        values.insert(X(i), p)
    if pinned:
        graph.add(gtsam.PriorFactorPose3(X(0), poses[0], gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    odo = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01, 0.01, 0.01, 0.2, 0.2, 0.2]))
    for i in range(4):
        graph.add(gtsam.BetweenFactorPose3(X(i), X(i + 1), poses[i].between(poses[i + 1]), odo))
    for j, p in enumerate(([30.0, 40.0, 5.0], [-20.0, 25.0, 8.0])):
        values.insert(L(j), np.array(p))
        for i in range(5):
            r = float(np.linalg.norm(poses[i].translation() - np.array(p))) + rng.normal()
            graph.add(gtsam.RangeFactor3D(X(i), L(j), r, gtsam.noiseModel.Isotropic.Sigma(1, 0.5)))
    return graph, values


def test_qr_marginals_equal_gtsams():
    graph, values = _range_graph()
    marg = gtsam.Marginals(graph, values)
    got = emitter_marginals_qr(graph, values, {"a": L(0), "b": L(1)})
    for name, key in (("a", L(0)), ("b", L(1))):
        np.testing.assert_allclose(got[name], marg.marginalCovariance(key), rtol=1e-8, atol=1e-12)


def test_qr_marginals_refuse_an_unconstrained_emitter():
    graph, values = _range_graph()
    values.insert(L(2), np.array([1.0, 2.0, 3.0]))
    graph.add(gtsam.RangeFactor3D(X(0), L(2), 5.0, gtsam.noiseModel.Isotropic.Sigma(1, 0.5)))
    with pytest.raises(RuntimeError, match="Indeterminate"):  # one range: a sphere, not a point
        emitter_marginals_qr(graph, values, {"a": L(0), "c": L(2)})


def test_tcxo_fdoa_bound_where_cholesky_broke_down():
    # Seed 1 of the default 120 s flight, TCXO clocks, FDOA: gtsam.Marginals (Cholesky) found
    # it "indeterminate near x(d1, 2133)"; the TDOA-only bound of the same flight was fine.
    fl = simulate(
        preset("default", duration_s=120.0, seed=1, sensors__fdoa=True, clock=clock_class("tcxo"))
    )
    records = list(fl.records)
    both = {e: crlb_sigma_m(c) for e, c in crlb(records).items()}
    tdoa = {e: crlb_sigma_m(c) for e, c in crlb([r for r in records
                                                  if not isinstance(r, Fdoa)]).items()}  # fmt: skip
    for e in tdoa:  # FDOA adds information: a smaller bound, by the benchmark's few percent
        assert 0.8 * tdoa[e] < both[e] < tdoa[e]
