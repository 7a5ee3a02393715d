"""Marginal covariances of many variables from one elimination, in one sweep of the Bayes tree.

``gtsam.Marginals.marginalCovariance(key)`` computes each variable's marginal on its own: it
combines the variable's clique with the marginal of the clique's separator and eliminates
again. A team's trajectories ask for one per keyframe (tens of thousands), and on a big graph
the separators are wide, so that is most of the cost of the result.

:class:`TreeMarginals` eliminates the linearised graph once (by default the same COLAMD order
and Cholesky elimination as ``gtsam.Marginals``, so it fails, naming the same key, where that
does; the batch gives a big graph the solver's nested-dissection order instead, whose COLAMD
order costs more than the elimination) and recovers the covariances top-down: a clique's
conditional is ``R x_F + S x_S = d`` (unit noise), so with ``K = R^-1 S`` and the
separator's covariance ``P_SS`` taken from the parent clique's joint,

    P_FS = -K P_SS,    P_FF = R^-1 R^-T + K P_SS K^T,

and the clique's joint over frontals and separator is handed to its children (whose
separators lie in it). Only cliques leading to a wanted variable are visited. The result
equals GTSAM's per-variable marginals to rounding (``tests/estimation/test_marginals.py``).
Joint marginals of several variables (the receiver clocks) are GTSAM's own, from
``gtsam.Marginals`` built on the same linearisation when first asked for; a variable not
swept (an emitter) gets the Bayes tree's own marginal.
"""

from __future__ import annotations

from collections.abc import Iterable

import gtsam
import numpy as np


class TreeMarginals:
    """Marginal covariances of a nonlinear graph at ``values``, like ``gtsam.Marginals``;
    ``ordering``: the elimination order (None: COLAMD, as ``gtsam.Marginals``).

    Raises:
        RuntimeError: GTSAM's, when the linearised system is indeterminate (as
            ``gtsam.Marginals`` does).
    """

    def __init__(
        self,
        graph: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
        ordering: gtsam.Ordering | None = None,
    ) -> None:
        self.values = values
        self.gfg = graph.linearize(values)
        # gtsam.Marginals' own elimination: COLAMD unless an order is given, Cholesky
        # (EliminatePreferCholesky)
        if ordering is None:
            ordering = gtsam.Ordering.ColamdGaussianFactorGraph(self.gfg)
        self.tree = self.gfg.eliminateMultifrontal(ordering)
        self._gtsam: gtsam.Marginals | None = None
        self._swept: dict[int, np.ndarray] = {}

    def gtsam_marginals(self) -> gtsam.Marginals:
        """GTSAM's Marginals of the same linearisation (built once, when first asked for)."""
        if self._gtsam is None:
            self._gtsam = gtsam.Marginals(self.gfg, self.values)
        return self._gtsam

    def marginalCovariance(self, key: int) -> np.ndarray:  # noqa: N802 - GTSAM's name
        """The marginal covariance of one variable: from the sweep if it was swept, else
        GTSAM's (the Bayes tree's, which is ``gtsam.Marginals``' to the bit)."""
        cov = self._swept.get(key)
        if cov is not None:
            return cov
        return np.asarray(self.tree.marginalCovariance(key))

    def jointMarginalCovariance(self, keys: gtsam.KeyVector) -> gtsam.JointMarginal:  # noqa: N802
        """GTSAM's joint marginal covariance of several variables."""
        return self.gtsam_marginals().jointMarginalCovariance(keys)

    def sweep(self, keys: Iterable[int]) -> None:
        """Compute the marginals of ``keys`` in one top-down sweep; later
        :meth:`marginalCovariance` calls for them return these."""
        wanted = {int(k) for k in keys} - set(self._swept)
        if not wanted:
            return
        try:
            swept = tree_marginals(self.tree, _dims(self.values), wanted)
        except (ValueError, np.linalg.LinAlgError):  # then GTSAM's, one by one
            return
        # what is not finite is GTSAM's to compute (or to refuse, as it did before)
        self._swept.update((k, c) for k, c in swept.items() if np.all(np.isfinite(c)))


def _dims(values: gtsam.Values) -> dict[int, int]:
    zero = values.zeroVectors()
    return {int(k): int(zero.at(k).shape[0]) for k in values.keys()}


class _Clique:
    __slots__ = ("cond", "keys", "n_frontal", "children", "needed")

    def __init__(self, cond: gtsam.GaussianConditional, keys: list[int], n_frontal: int) -> None:
        self.cond = cond
        self.keys = keys
        self.n_frontal = n_frontal
        self.children: list[_Clique] = []
        self.needed = False


def _cliques(
    tree: gtsam.GaussianBayesTree, dims: dict[int, int]
) -> tuple[list[_Clique], list[_Clique]]:
    """The tree's cliques (parents before children), with their children linked; the roots."""
    of_key: dict[int, _Clique] = {}
    parents: list[tuple[_Clique, gtsam.GaussianBayesTreeClique]] = []
    roots: list[_Clique] = []
    for key in dims:
        if key in of_key:
            continue
        clique = tree[key]
        cond = clique.conditional()
        if cond.get_model() is not None:  # not unit noise (a constraint): not swept
            raise ValueError("a conditional with a noise model")
        keys = [int(k) for k in cond.keys()]
        width, n = cond.R().shape[1], 0
        while width > 0:
            width -= dims[keys[n]]
            n += 1
        c = _Clique(cond, keys, n)
        for k in keys[:n]:
            of_key[k] = c
        if clique.isRoot():
            roots.append(c)
        else:
            parents.append((c, clique))
    for c, clique in parents:
        of_key[int(clique.parent().conditional().firstFrontalKey())].children.append(c)
    order, stack = [], list(roots)
    while stack:
        c = stack.pop()
        order.append(c)
        stack.extend(c.children)
    return order, roots


def tree_marginals(
    tree: gtsam.GaussianBayesTree, dims: dict[int, int], wanted: set[int]
) -> dict[int, np.ndarray]:
    """The marginal covariance of every key in ``wanted``, from Bayes tree ``tree`` of unit
    noise conditionals (``dims``: every variable's tangent dimension); see the module."""
    order, roots = _cliques(tree, dims)
    for c in reversed(order):  # children first: which cliques lead to a wanted key
        c.needed = any(k in wanted for k in c.keys[: c.n_frontal]) or any(
            ch.needed for ch in c.children
        )
    out: dict[int, np.ndarray] = {}
    stack: list[tuple[_Clique, dict[int, slice], np.ndarray | None]] = [
        (c, {}, None) for c in roots if c.needed
    ]
    while stack:
        c, parent_at, parent_joint = stack.pop()
        R = c.cond.R()
        n_f = R.shape[0]
        r_inv = np.linalg.solve(R, np.eye(n_f))
        sep = c.keys[c.n_frontal :]
        kids = [ch for ch in c.children if ch.needed]
        k_mat: np.ndarray | None = None
        p_fs: np.ndarray | None = None
        p_ss: np.ndarray | None = None
        if sep:
            assert parent_joint is not None
            idx = np.concatenate([np.arange(parent_at[k].start, parent_at[k].stop) for k in sep])
            p_ss = parent_joint[np.ix_(idx, idx)]
            k_mat = r_inv @ c.cond.S()
            p_fs = -(k_mat @ p_ss)
        if kids:
            n = n_f + (0 if p_ss is None else p_ss.shape[0])
            joint = np.empty((n, n))
            joint[:n_f, :n_f] = r_inv @ r_inv.T
            if p_ss is not None:
                assert p_fs is not None and k_mat is not None
                joint[:n_f, :n_f] -= p_fs @ k_mat.T
                joint[:n_f, n_f:] = p_fs
                joint[n_f:, :n_f] = p_fs.T
                joint[n_f:, n_f:] = p_ss
            at, off = {}, 0
            for k in c.keys:
                at[k] = slice(off, off + dims[k])
                off += dims[k]
            for k in c.keys[: c.n_frontal]:
                if k in wanted:
                    out[k] = joint[at[k], at[k]].copy()
            stack.extend((ch, at, joint) for ch in kids)
            continue
        off = 0
        for k in c.keys[: c.n_frontal]:
            d = dims[k]
            if k in wanted:
                rows = r_inv[off : off + d]
                cov = rows @ rows.T
                if p_fs is not None:
                    assert k_mat is not None
                    cov -= p_fs[off : off + d] @ k_mat[off : off + d].T
                out[k] = cov
            off += d
    return out
