"""Levenberg-Marquardt driven from Python on a Python-owned ``gtsam.Values``.

GTSAM's C++ optimizers hand every Python ``CustomFactor`` callback a fresh copy of the whole
Values (``shared/notes/gtsam-python.md``), which makes a solve quadratic in the graph size.
Here each iteration is ``graph.linearize(values)`` called from Python (callbacks then see the
Python object itself, nothing is copied), a damped linear solve, and ``values.retract``: linear.
The two-lever peer ranges are not called back: they are linearised and evaluated as one
family in NumPy (:mod:`rfgraph.estimation.batched`).
``benchmarks/speed.py`` keeps the scaling curve that would show the quadratic cost if it came
back.

A graph with no Python factor at all (range-only flights, and TDOA in its pseudo-range form)
has no callback to copy anything into, so it is handed to GTSAM's own C++
``LevenbergMarquardtOptimizer`` with the same parameters (lambda * I damping, the same
tolerances; its stopping test differs in detail, and the two stop within ~1e-7 of each other's
error), without the per-iteration Python work (what it saves: docs/decisions.md).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np

from rfgraph.config import SolverParams
from rfgraph.errors import first_line
from rfgraph.estimation.batched import SplitGraph
from rfgraph.graph.assembler import is_emitter_key

_KEY_IN_MESSAGE = re.compile(r"variable\s+(\d+)")


@dataclass(frozen=True)
class SolveOutcome:
    """The optimised values and how the optimisation went."""

    values: gtsam.Values
    status: str
    """"converged", "max_iterations" or "failed"."""
    iterations: int
    initial_error: float
    final_error: float
    message: str = ""


def indeterminate_key(exc: BaseException) -> int | None:
    """The key GTSAM names in an IndeterminateSystemException, if any."""
    m = _KEY_IN_MESSAGE.search(str(exc))
    return int(m.group(1)) if m else None


class _Damping:
    """lambda * I as unit JacobianFactors, one per variable, cached per lambda value.

    lambda only moves by powers of ``lambda_factor``, so the few graphs needed are built once
    (building thousands of factors from Python per iteration would dominate the solve)."""

    def __init__(self, dims: dict[int, int]) -> None:
        self.dims = dims
        self.cache: dict[int, gtsam.GaussianFactorGraph] = {}

    def graph(self, k: int, lam: float) -> gtsam.GaussianFactorGraph:
        g = self.cache.get(k)
        if g is None:
            s = math.sqrt(lam)
            g = gtsam.GaussianFactorGraph()
            units = {d: gtsam.noiseModel.Unit.Create(d) for d in set(self.dims.values())}
            eyes = {d: s * np.eye(d) for d in units}
            zeros = {d: np.zeros(d) for d in units}
            for key, d in self.dims.items():
                g.push_back(gtsam.JacobianFactor(key, eyes[d], zeros[d], units[d]))
            self.cache[k] = g
        return g


NESTED_DISSECTION_MIN_VARIABLES = 5000
"""From this many variables on, LM eliminates in a nested-dissection order instead of COLAMD's.

COLAMD orders a long flight as one chain, and GTSAM's elimination in that order grows
superlinearly (``benchmarks/factors.py``: exponent 1.5 on a pose chain ranged to 4 landmarks,
1.07 in nested dissection). Below this size building the order from Python costs more than
it saves (the measurements behind the threshold: docs/decisions.md)."""


def elimination_ordering(
    graph: gtsam.GaussianFactorGraph | gtsam.NonlinearFactorGraph,
    min_variables: int = NESTED_DISSECTION_MIN_VARIABLES,
    is_hub: Callable[[int], bool] = is_emitter_key,
) -> gtsam.Ordering:
    """The elimination order for one solve of ``graph``: COLAMD below ``min_variables``
    variables; above, METIS nested dissection of the graph without its hubs (``is_hub``: the
    emitters, which every part of the flight sees), then the hubs: the flight cut into time
    slices, an elimination tree of logarithmic depth.

    Variables that share a factor with no other non-hub variable (a rejected TDOA's offset
    under its prior, a pose only an emitter sees) come first: eliminating them fills in
    nothing but the hubs. They must not reach METIS: GTSAM's ``MetisIndex`` leaves a vertex
    without neighbours out of its adjacency arrays while counting it, and METIS then reads
    past their end (an empty order on small graphs, a segfault on a 24-drone flight)."""
    keys = [int(k) for k in graph.keyVector()]

    def colamd(graph: gtsam.GaussianFactorGraph | gtsam.NonlinearFactorGraph) -> gtsam.Ordering:
        if isinstance(graph, gtsam.GaussianFactorGraph):
            return gtsam.Ordering.ColamdGaussianFactorGraph(graph)
        return gtsam.Ordering.ColamdNonlinearFactorGraph(graph)

    if len(keys) < min_variables:
        return colamd(graph)
    hubs = {k for k in keys if is_hub(k)}
    # Key sets in factor order, each once (a team repeats them: TDOA pairs, damping); the
    # order numbers METIS's vertices, so it stays the factors' own.
    rests: dict[tuple[int, ...], None] = {}
    linked: set[int] = set()
    for i in range(graph.size()):
        factor = graph.at(i)
        if factor is None:
            continue
        rest = tuple(k for k in factor.keys() if k not in hubs)
        if rest:
            rests[rest] = None
            if len(rest) > 1:  # an edge for METIS; one key alone is no edge (see above)
                linked.update(rest)
    symbolic = gtsam.SymbolicFactorGraph()
    for rest in rests:
        if linked.issuperset(rest):  # what has no neighbour stays out
            symbolic.push_back(gtsam.SymbolicFactor.FromKeys(gtsam.KeyVector(rest)))
    ordering = gtsam.Ordering()
    for k in keys:
        if k not in hubs and k not in linked:
            ordering.push_back(k)
    if linked:
        nested = gtsam.Ordering.MetisSymbolicFactorGraph(symbolic)
        if nested.size() != len(linked):  # not a permutation of what it was given
            return colamd(graph)
        for i in range(nested.size()):
            ordering.push_back(nested.at(i))
    for k in sorted(hubs):
        ordering.push_back(k)
    if ordering.size() != len(keys):  # defensive: every variable exactly once
        return colamd(graph)
    return ordering


class Orderings:
    """The elimination order of the last graph solved, reused while its variables are the
    same: the batch's gate re-solves, moves to better modes and re-solves after a removal
    differ from the final solve by a few factors, which leave a fill-reducing order as good,
    and on a team building the order costs as much as an LM iteration."""

    def __init__(self) -> None:
        self._keys: tuple[int, ...] | None = None
        self._ordering: gtsam.Ordering | None = None

    def __call__(
        self, graph: gtsam.GaussianFactorGraph | gtsam.NonlinearFactorGraph
    ) -> gtsam.Ordering:
        keys = tuple(sorted(int(k) for k in graph.keyVector()))
        if self._ordering is None or keys != self._keys:
            self._keys, self._ordering = keys, elimination_ordering(graph)
        return self._ordering


def key_dims(values: gtsam.Values) -> dict[int, int]:
    """Tangent dimension of every variable in ``values``."""
    zero = values.zeroVectors()
    return {int(k): int(zero.at(k).shape[0]) for k in values.keys()}


def has_python_factors(graph: gtsam.NonlinearFactorGraph) -> bool:
    """True when some factor of ``graph`` is a Python ``CustomFactor``."""
    return any(isinstance(graph.at(i), gtsam.CustomFactor) for i in range(graph.size()))


def _cpp_levenberg_marquardt(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    p: SolverParams,
    order: Callable[[gtsam.NonlinearFactorGraph], gtsam.Ordering],
) -> SolveOutcome | None:
    """GTSAM's C++ LM with ``p``; None when it throws (the Python loop then reports why)."""
    lp = gtsam.LevenbergMarquardtParams()
    lp.setMaxIterations(p.max_iterations)
    lp.setRelativeErrorTol(p.relative_tolerance)
    lp.setAbsoluteErrorTol(p.absolute_tolerance)
    lp.setlambdaInitial(p.lambda_initial)
    lp.setlambdaFactor(p.lambda_factor)
    lp.setlambdaUpperBound(p.lambda_max)
    initial = float(graph.error(values))
    if not math.isfinite(initial):
        return None
    lp.setOrdering(order(graph))  # COLAMD, GTSAM's own default, when small
    try:
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, lp)
        optimised = optimizer.optimize()
    except RuntimeError:  # e.g. an indeterminate system
        return None
    final = float(graph.error(optimised))
    if not math.isfinite(final) or final > initial:
        return None
    it = int(optimizer.iterations())
    status = "max_iterations" if it >= p.max_iterations else "converged"
    return SolveOutcome(gtsam.Values(optimised), status, it, initial, final)


def levenberg_marquardt(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    params: SolverParams | None = None,
    orderings: Orderings | None = None,
) -> SolveOutcome:
    """Minimise ``graph.error`` from ``values`` with Levenberg-Marquardt.

    The damping is ``lambda * I`` added as one unit JacobianFactor per variable; a step is
    accepted when it lowers the error (lambda /= factor), else lambda *= factor. A graph
    without Python factors runs in GTSAM's C++ optimizer with the same parameters.

    Args:
        graph: the factor graph (C++ and Python CustomFactors alike).
        values: the initial estimate; it must be a Values created from Python.
        params: iteration limits and tolerances.
        orderings: where the elimination order comes from (one kept across the solves of a
            graph whose variables do not change); None: computed for this solve.

    Returns:
        The outcome with a status; a linear solve that fails even at the highest damping
        gives status "failed" with GTSAM's message, never an exception.
    """
    p = params or SolverParams()
    order = orderings or elimination_ordering
    if not has_python_factors(graph):
        outcome = _cpp_levenberg_marquardt(graph, values, p, order)
        if outcome is not None:
            return outcome
    return python_levenberg_marquardt(graph, values, p, order)


def python_levenberg_marquardt(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    p: SolverParams,
    order: Callable[[gtsam.GaussianFactorGraph], gtsam.Ordering] | None = None,
) -> SolveOutcome:
    """The Python-driven loop of :func:`levenberg_marquardt` (any graph)."""
    damping = _Damping(key_dims(values))
    split = SplitGraph.of(graph)  # the peer ranges linearised as one family
    error = initial = split.error(values)
    k = 0  # lambda = lambda_initial * lambda_factor**k (an integer k keeps the cache exact)
    k_max = math.ceil(math.log(p.lambda_max / p.lambda_initial) / math.log(p.lambda_factor))
    status, message, it = "max_iterations", "", 0
    if not math.isfinite(error):
        return SolveOutcome(values, "failed", 0, error, error, "initial error is not finite")
    ordering = None  # once per solve, as GTSAM's LM does
    for it in range(1, p.max_iterations + 1):  # noqa: B007 - the count is reported
        gfg = split.linearize(values)
        accepted = False
        while k <= k_max:
            damped = gfg.clone()
            damped.push_back(damping.graph(k, p.lambda_initial * p.lambda_factor**k))
            if ordering is None:
                ordering = (order or elimination_ordering)(damped)
            try:
                delta = damped.optimize(ordering)
            except RuntimeError as exc:  # indeterminate even with damping: raise damping
                message = first_line(exc)  # GTSAM's text starts with a newline
                k += 1
                continue
            candidate = values.retract(delta)
            new_error = split.error(candidate)
            if math.isfinite(new_error) and new_error <= error:
                decrease = error - new_error
                values, error = candidate, new_error
                message = ""
                k = max(k - 1, -6)
                accepted = True
                break
            k += 1
        if not accepted:
            # No step lowers the error: at a minimum up to numerical precision.
            status = "converged" if message == "" else "failed"
            break
        if decrease <= p.absolute_tolerance or decrease <= p.relative_tolerance * max(
            error, 1e-300
        ):
            status = "converged"
            break
    return SolveOutcome(values, status, it, initial, error, message)
