"""The one-sweep marginals (rfgraph.estimation.marginals) equal GTSAM's, one by one."""

from __future__ import annotations

import gtsam
import numpy as np
from scenes import flight

from rfgraph.estimation.batch import smooth
from rfgraph.estimation.marginals import TreeMarginals, tree_marginals
from rfgraph.graph.assembler import is_emitter_key, is_pose_key


def _final_state(name: str, **changes):
    box = {}
    smooth(flight(name, **changes).records, final_graph=lambda st: box.setdefault("st", st))
    return box["st"]


def test_the_sweep_equals_gtsam_marginals_variable_by_variable():
    st = _final_state("team_ranging", seed=5, duration=40.0)
    graph = st.graph()
    reference = gtsam.Marginals(graph, st.values)
    fast = TreeMarginals(graph, st.values)
    keys = [int(k) for k in st.values.keys()]
    poses = [k for k in keys if is_pose_key(k)]
    assert len(poses) > 50
    fast.sweep(poses)
    for k in poses:
        expected = reference.marginalCovariance(k)
        got = fast.marginalCovariance(k)
        assert got.shape == (6, 6)
        np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-12 * np.abs(expected).max())
    for k in keys:  # what was not swept is GTSAM's own, to the bit
        if is_emitter_key(k):
            assert np.array_equal(fast.marginalCovariance(k), reference.marginalCovariance(k))


def test_the_sweep_of_every_variable_of_a_small_chain():
    """A pose chain with a landmark: every variable, several cliques deep."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01, 0.02, 0.03, 0.1, 0.2, 0.3]))
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), noise))
    rng = np.random.default_rng(1)
    pose = gtsam.Pose3()
    values.insert(0, pose)
    for i in range(1, 40):
        step = gtsam.Pose3(gtsam.Rot3.Rz(0.1), np.array([1.0, 0.1 * rng.normal(), 0.0]))
        graph.add(gtsam.BetweenFactorPose3(i - 1, i, step, noise))
        pose = pose.compose(step)
        values.insert(i, pose)
    landmark = 1000
    values.insert(landmark, np.array([5.0, 20.0, 3.0]))
    for i in range(0, 40, 3):
        r = float(np.linalg.norm(values.atPoint3(landmark) - values.atPose3(i).translation()))
        graph.add(gtsam.RangeFactor3D(i, landmark, r, gtsam.noiseModel.Isotropic.Sigma(1, 0.5)))
    reference = gtsam.Marginals(graph, values)
    tm = TreeMarginals(graph, values)
    dims = {int(k): (3 if k == landmark else 6) for k in values.keys()}
    swept = tree_marginals(tm.tree, dims, set(dims))
    assert set(swept) == set(dims)
    for k, cov in swept.items():
        np.testing.assert_allclose(cov, reference.marginalCovariance(k), rtol=1e-9, atol=1e-15)


def test_the_sweep_in_the_solvers_nested_dissection_order_equals_gtsam():
    """The batch gives a big graph the solver's order: the same marginals, to rounding."""
    from rfgraph.estimation.solver import elimination_ordering

    st = _final_state("team_ranging", seed=5, duration=40.0)
    graph = st.graph()
    reference = gtsam.Marginals(graph, st.values)
    fast = TreeMarginals(graph, st.values, elimination_ordering(graph, min_variables=0))
    keys = [int(k) for k in st.values.keys()]
    fast.sweep(k for k in keys if is_pose_key(k))
    for k in keys:
        if is_pose_key(k) or is_emitter_key(k):
            expected = reference.marginalCovariance(k)
            np.testing.assert_allclose(
                fast.marginalCovariance(k), expected, rtol=1e-8, atol=1e-12 * np.abs(expected).max()
            )
