"""The peer ranges linearised as one family (rfgraph.estimation.batched) equal their
callbacks: errors and linearisations, every kernel, near and far, with and without levers."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from rfgraph.estimation.batched import SplitGraph
from rfgraph.factors.peer_range import PeerRangeFactor, peer_range_factor


def _scene(robust, seed=0, n=60):
    rng = np.random.default_rng(seed)
    values = gtsam.Values()
    for k in range(20):
        rot = gtsam.Rot3.RzRyRx(*rng.normal(0.0, 0.5, 3))
        values.insert(k, gtsam.Pose3(rot, rng.normal(0.0, 30.0, 3)))
    values.insert(100, np.array([1.0, 2.0, 3.0]))  # not a pose: left to GTSAM
    graph = gtsam.NonlinearFactorGraph()
    kept = []  # the factors' Python objects: a graph hands back the objects it was given
    graph.add(gtsam.PriorFactorPoint3(100, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    for i in range(n):
        a, b = rng.choice(20, 2, replace=False)
        la = tuple(float(x) for x in rng.normal(0.0, 2.0, 3))
        lb = tuple(float(x) for x in rng.normal(0.0, 2.0, 3))
        levers = [(la, lb), (la, None), (None, lb), (None, None)][i % 4]
        ta, tb = values.atPose3(int(a)).translation(), values.atPose3(int(b)).translation()
        true = float(np.linalg.norm(ta - tb))
        measured = true + float(rng.normal(0.0, 3.0)) * (5.0 if i % 7 == 0 else 1.0)
        f = peer_range_factor(
            int(a), int(b), measured, 0.5 + 0.1 * (i % 5), robust=robust,
            body_t_antenna=levers, native=False,
        )  # fmt: skip
        kept.append(f)
        graph.add(f)
    return graph, values, kept


@pytest.mark.parametrize("robust", [None, "huber", "cauchy", "tukey"])
def test_the_family_equals_its_callbacks(robust):
    graph, values, _kept = _scene(robust)
    split = SplitGraph.of(graph)
    assert split.peers is not None and len(split.peers) == 60
    assert split.rest.size() == 1
    np.testing.assert_allclose(split.error(values), graph.error(values), rtol=1e-13)
    gfg = split.linearize(values)
    assert gfg.size() == graph.size()
    mine = [gfg.at(i) for i in range(1, gfg.size())]  # the rest's prior comes first
    theirs = [graph.at(i).linearize(values) for i in range(1, graph.size())]
    for m, t in zip(mine, theirs, strict=True):
        assert list(m.keys()) == list(t.keys())
        a_m, b_m = m.jacobian()
        a_t, b_t = t.jacobian()
        np.testing.assert_allclose(a_m, a_t, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(b_m, b_t, rtol=1e-12, atol=1e-15)


def test_a_graph_without_the_family_is_left_whole():
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPoint3(1, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    split = SplitGraph.of(graph)
    assert split.peers is None and split.rest is graph


def test_two_lever_peer_ranges_are_the_family():
    f = peer_range_factor(1, 2, 10.0, 0.3, body_t_antenna=((0.1, 0.0, 0.0), (0.0, 0.2, 0.0)))
    assert isinstance(f, PeerRangeFactor)
    assert f.row[:6] == (1, 2, (0.1, 0.0, 0.0), (0.0, 0.2, 0.0), 10.0, 0.3)
    assert not isinstance(peer_range_factor(1, 2, 10.0, 0.3), PeerRangeFactor)  # C++
