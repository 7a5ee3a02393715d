"""The LM solver: C++ path for graphs without Python factors, Python loop otherwise."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from rfgraph.config import SolverParams
from rfgraph.estimation import solver
from rfgraph.estimation.solver import (
    elimination_ordering,
    has_python_factors,
    levenberg_marquardt,
    python_levenberg_marquardt,
)
from rfgraph.graph.builders.priors import emitter_prior
from rfgraph.graph.keys import emitter_key, is_emitter_key, pose_key
from rfgraph.model import EmitterPrior


def _range_chain(
    n: int = 30, seed: int = 0, pose=lambda i: i, beacon=lambda j: 1000 + j
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """A pose chain with ranges to two beacons, started off the optimum (keys ``pose(i)``,
    ``beacon(j)``)."""
    rng = np.random.default_rng(seed)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    beacons = [np.array([30.0, 5.0, 2.0]), np.array([-10.0, 25.0, 8.0])]
    odo = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01] * 3 + [0.1] * 3))
    tight = gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)
    graph.add(gtsam.PriorFactorPose3(pose(0), gtsam.Pose3(), tight))
    step = gtsam.Pose3(gtsam.Rot3.Yaw(0.1), np.array([1.0, 0.0, 0.1]))
    truth = gtsam.Pose3()
    for i in range(n):
        if i:
            truth = truth.compose(step)
            graph.add(gtsam.BetweenFactorPose3(pose(i - 1), pose(i), step, odo))
        values.insert(pose(i), truth.compose(gtsam.Pose3.Expmap(rng.normal(0, 0.05, 6))))
        for j, b in enumerate(beacons):
            r = np.linalg.norm(b - truth.translation()) + rng.normal(0, 0.2)
            unit = gtsam.noiseModel.Isotropic.Sigma(1, 0.2)
            graph.add(gtsam.RangeFactor3D(pose(i), beacon(j), r, unit))
    for j, b in enumerate(beacons):
        values.insert(beacon(j), b + rng.normal(0, 2.0, 3))
    return graph, values


def test_cpp_and_python_paths_reach_the_same_optimum() -> None:
    graph, values = _range_chain()
    assert not has_python_factors(graph)
    cpp = levenberg_marquardt(graph, values)
    py = python_levenberg_marquardt(graph, values, SolverParams())
    assert cpp.status == py.status == "converged"
    assert cpp.final_error < 1e-2 * cpp.initial_error
    assert cpp.final_error == pytest.approx(py.final_error, rel=1e-6)
    for k in (1000, 1001):
        np.testing.assert_allclose(cpp.values.atPoint3(k), py.values.atPoint3(k), atol=1e-4)


def test_a_python_factor_is_detected() -> None:
    graph, _ = _range_chain(3)
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [0], lambda f, v, H: np.zeros(1)))
    assert has_python_factors(graph)


def test_an_indeterminate_graph_fails_with_a_status_not_an_exception() -> None:
    graph, values = _range_chain(3)
    values.insert(5000, np.zeros(3))  # a variable no factor constrains
    graph.add(gtsam.RangeFactor3D(0, 5000, 5.0, gtsam.noiseModel.Isotropic.Sigma(1, 0.1)))
    out = levenberg_marquardt(graph, values, SolverParams(lambda_max=1e-2))
    assert out.status in ("failed", "converged")  # never raises
    assert np.isfinite(out.final_error)


def test_a_partial_emitter_prior_is_a_cpp_factor_blind_to_unknown_axes() -> None:
    prior = EmitterPrior(0.0, "e1", (1.0, 2.0, 3.0), (None, None, 0.5))
    factor, meta = emitter_prior(7, prior)
    assert not isinstance(factor, gtsam.CustomFactor)
    assert meta.sigma_m == 0.5
    a, b = gtsam.Values(), gtsam.Values()
    a.insert(7, np.array([1.0, 2.0, 4.0]))
    b.insert(7, np.array([-50.0, 80.0, 4.0]))  # only x, y differ: no information there
    assert factor.error(a) == pytest.approx(0.5 * (1.0 / 0.5) ** 2)
    assert factor.error(b) == pytest.approx(factor.error(a))
    jac, _ = factor.linearize(a).jacobian()
    np.testing.assert_allclose(jac[:2], 0.0)


def test_batch_tdoa_in_pseudorange_form_equals_the_pair_form(monkeypatch) -> None:
    """The batch smoother's TDOA (two C++ factors + an offset) reaches the pair factor's
    optimum (converged tightly: at the default tolerance they stop centimetres apart on a
    cost that is flat over metres)."""
    import dataclasses

    from scenes import flight

    import rfgraph.estimation.batch as batch
    from rfgraph import factors as F
    from rfgraph.config import SmootherParams
    from rfgraph.graph.assembler import GraphAssembler
    from rfgraph.graph.builders.tdoa import TdoaForm

    class PairTdoa(TdoaForm):
        """The same TDOA as one Python pair factor (a form only this test needs)."""

        def factor(self, m, emitter_key, robust):
            k = m.pose_keys
            return F.tdoa_factor(
                k[0], k[1], emitter_key, m.value, m.sigma_m,
                robust=robust.robust, robust_k=robust.robust_k, body_t_antenna=m.levers or None,
            )  # fmt: skip

    class PairAssembler(GraphAssembler):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, tdoa=PairTdoa("pair", needs_offset=False), **kwargs)

    fl = flight("default", duration=40.0, seed=5)
    p = SmootherParams()
    p = dataclasses.replace(p, solver=dataclasses.replace(p.solver, relative_tolerance=1e-12))
    pseudo = batch.smooth(fl.records, p)
    monkeypatch.setattr(batch, "GraphAssembler", PairAssembler)
    pair = batch.smooth(fl.records, p)
    assert {e: s.status for e, s in pseudo.emitters.items()} == {
        e: s.status for e, s in pair.emitters.items()
    }
    ok = [e for e, s in pseudo.emitters.items() if s.status == "ok"]
    assert len(ok) >= 3
    for e in ok:
        a, b = pseudo.emitters[e], pair.emitters[e]
        np.testing.assert_allclose(a.base_p_emitter_m, b.base_p_emitter_m, atol=5e-3)
        np.testing.assert_allclose(a.covariance_m2, b.covariance_m2, rtol=1e-3)
    assert pseudo.solver.final_error == pytest.approx(pair.solver.final_error, rel=1e-9)


def test_gtsam_messages_are_reported_by_their_first_real_line() -> None:
    """GTSAM's exception text starts with a newline: taking the first line as is gave "",
    which the LM loop read as "no error" (status converged instead of failed)."""
    from rfgraph.errors import first_line

    gtsam_like = RuntimeError("\nIndeterminate linear system detected near variable 7\nmore")
    assert first_line(gtsam_like) == "Indeterminate linear system detected near variable 7"
    assert first_line(RuntimeError()) == "RuntimeError"


def _keyed_range_chain(n: int = 200) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """:func:`_range_chain` on rfgraph's pose and emitter keys."""
    return _range_chain(n, pose=lambda i: pose_key(0, i), beacon=emitter_key)


def test_nested_dissection_orders_every_variable_once_emitters_last() -> None:
    graph, values = _keyed_range_chain()
    assert elimination_ordering(graph).size() == values.size()  # below the size: COLAMD
    ordering = elimination_ordering(graph, min_variables=10)
    keys = [ordering.at(i) for i in range(ordering.size())]
    assert sorted(keys) == sorted(int(k) for k in values.keys())
    assert all(is_emitter_key(k) for k in keys[-2:]) and not any(map(is_emitter_key, keys[:-2]))
    lin = graph.linearize(values)
    assert lin.optimize(elimination_ordering(lin, min_variables=10)).equals(lin.optimize(), 1e-7)


@pytest.mark.parametrize("path", ["cpp", "python"])
def test_both_orderings_reach_the_same_optimum(monkeypatch, path: str) -> None:
    graph, values = _keyed_range_chain()
    run = levenberg_marquardt if path == "cpp" else python_levenberg_marquardt
    args = (graph, values) if path == "cpp" else (graph, values, SolverParams())
    colamd = run(*args)
    called = []

    def spy(graph, min_variables=10):
        called.append(min_variables)
        return elimination_ordering(graph, min_variables)

    monkeypatch.setattr(solver, "elimination_ordering", spy)
    nested = run(*args)
    assert called and nested.status == colamd.status == "converged"
    assert nested.final_error == pytest.approx(colamd.final_error, rel=1e-6)


_ISOLATED_KEY_SOLVE = """
import gtsam, numpy as np
from rfgraph.estimation.solver import elimination_ordering
from rfgraph.graph.keys import offset_key
from tests.estimation.test_solver import _keyed_range_chain

graph, values = _keyed_range_chain(60)
# a rejected TDOA's offset under its prior alone: a variable with no neighbour for METIS
for i in range(3):
    values.insert(offset_key(i), 0.5 * i)
    graph.add(gtsam.PriorFactorDouble(offset_key(i), 0.0, gtsam.noiseModel.Isotropic.Sigma(1, 1.0)))
lin = graph.linearize(values)
ordering = elimination_ordering(lin, min_variables=10)
keys = sorted(ordering.at(i) for i in range(ordering.size()))
assert keys == sorted(int(k) for k in values.keys()), "not every variable once"
assert lin.optimize(ordering).equals(lin.optimize(), 1e-7)
print("solved")
"""


def test_a_variable_without_neighbours_never_reaches_metis() -> None:
    """GTSAM's MetisIndex drops a vertex without neighbours from its adjacency arrays but
    counts it: a chain of 10 keys and one key under a unary factor segfaults the process
    (the 24- and 48-drone batch gates, after rejecting TDOAs whose offsets keep a prior).
    Run in a child so that a regression fails this test instead of killing the suite."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    child = subprocess.run(
        [sys.executable, "-c", _ISOLATED_KEY_SOLVE], cwd=root, capture_output=True, text=True
    )
    assert child.returncode == 0, child.stderr[-2000:]
    assert child.stdout.strip() == "solved"


def test_an_ordering_is_kept_while_the_variables_are_the_same(monkeypatch) -> None:
    graph, values = _keyed_range_chain(40)
    built = []

    def spy(graph, min_variables=10):
        built.append(graph.size())
        return elimination_ordering(graph, min_variables)

    monkeypatch.setattr(solver, "elimination_ordering", spy)
    orderings = solver.Orderings()
    first = orderings(graph)
    fewer = gtsam.NonlinearFactorGraph()
    for i in range(graph.size() - 1):  # a factor gone (a gate's rejection): same variables
        fewer.push_back(graph.at(i))
    assert orderings(fewer) is first and len(built) == 1
    smaller, _ = _keyed_range_chain(39)  # a variable gone: a new order
    assert orderings(smaller) is not first and len(built) == 2
    outcome = levenberg_marquardt(graph, values, SolverParams(), orderings)
    reference = levenberg_marquardt(graph, values, SolverParams())
    assert outcome.final_error == pytest.approx(reference.final_error, rel=1e-9)
