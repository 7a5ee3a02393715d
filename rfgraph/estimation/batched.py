"""A family of Python factors linearised at once in NumPy, for the Python-driven solver.

GTSAM calls a ``CustomFactor`` back once per factor for each linearisation and each error
evaluation; on a team the peer ranges with two lever arms (``factors.peer_range``) are tens of
thousands of such callbacks per LM iteration. :class:`SplitGraph` takes them out of the graph
(:class:`~rfgraph.factors.peer_range.PeerRangeFactor` carries its parameters) and evaluates
the whole family with array operations: the residual and Jacobians of each are computed with
the callback's own floating-point operations in the same order (``factors.antenna``), and
whitened, robustly reweighted and turned into a ``JacobianFactor`` as GTSAM's
``NoiseModelFactor::linearize`` does (isotropic sigma, then the kernel's square-root weight,
no noise model on the result); the error is GTSAM's ``loss``. The rest of the graph is
linearised by GTSAM; the family's factors are appended after it (an order that changes the
elimination's rounding only). ``tests/estimation/test_batched.py`` checks both against the
callbacks.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import gtsam
import numpy as np

from rfgraph.factors.antenna import MIN_DISTANCE_M
from rfgraph.factors.noise import DEFAULT_ROBUST_K
from rfgraph.factors.peer_range import PeerRangeFactor

_KERNELS = ("huber", "cauchy", "tukey")


class PeerRanges:
    """The peer ranges of one graph as arrays (one row each)."""

    def __init__(self, rows: Sequence[tuple]) -> None:
        n = len(rows)
        self.key_a = np.array([r[0] for r in rows], dtype=np.int64)
        self.key_b = np.array([r[1] for r in rows], dtype=np.int64)
        self.lever_a = np.array([r[2] or (0.0, 0.0, 0.0) for r in rows], dtype=float).reshape(n, 3)
        self.lever_b = np.array([r[3] or (0.0, 0.0, 0.0) for r in rows], dtype=float).reshape(n, 3)
        self.measured = np.array([r[4] for r in rows], dtype=float)
        self.inv_sigma = 1.0 / np.array([r[5] for r in rows], dtype=float)
        kernels = {(r[6], r[7]) for r in rows}
        if len(kernels) != 1:
            raise ValueError("one robust kernel per family")
        name, k = kernels.pop()
        if name is not None and name not in _KERNELS:
            raise ValueError(f"unknown kernel {name!r}")
        self.kernel = name
        self.k = 0.0 if name is None else float(DEFAULT_ROBUST_K[name] if k is None else k)
        """The kernel's threshold (sigmas; unused without a kernel)."""
        self.keys = np.unique(np.concatenate([self.key_a, self.key_b]))
        self._ia = np.searchsorted(self.keys, self.key_a)
        self._ib = np.searchsorted(self.keys, self.key_b)

    def __len__(self) -> int:
        return len(self.measured)

    def _poses(self, values: gtsam.Values) -> np.ndarray:
        return np.array([values.atPose3(int(k)).matrix() for k in self.keys])

    def residuals(
        self, values: gtsam.Values, jacobians: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Unwhitened residuals (n,) and, with ``jacobians``, d/d pose a and b (n, 6) each:
        ``factors.peer_range._peer`` on arrays, operation for operation."""
        m = self._poses(values)
        ta, tb = m[self._ia], m[self._ib]
        res, ja, ok = _range_terms(ta, _antenna_point(tb, self.lever_b), self.lever_a, jacobians)
        res = res - self.measured
        if not jacobians:
            return res, None, None
        # by symmetry, d/d pose b is the range Jacobian from b's antenna towards a's
        _, jb, ok_b = _range_terms(tb, _antenna_point(ta, self.lever_a), self.lever_b, True)
        assert ja is not None and jb is not None and ok is not None and ok_b is not None
        ja[~ok] = 0.0
        jb[~ok_b] = 0.0
        return res, ja, jb

    def _weights(self, e: np.ndarray) -> np.ndarray:
        """The kernel's weight of each whitened residual (GTSAM's mEstimator weight)."""
        if self.kernel is None:
            return np.ones_like(e)
        k = self.k
        a = np.abs(e)
        if self.kernel == "huber":
            return np.where(a <= k, 1.0, k / np.where(a > 0.0, a, 1.0))
        if self.kernel == "cauchy":
            return (k * k) / (k * k + e * e)
        inner = 1.0 - e * e / (k * k)
        return np.where(a <= k, inner * inner, 0.0)

    def losses(self, values: gtsam.Values) -> np.ndarray:
        """Each factor's error (GTSAM's ``NoiseModelFactor::error``)."""
        r, _, _ = self.residuals(values, False)
        w = r * self.inv_sigma
        sq = w * w
        if self.kernel is None:
            return 0.5 * sq
        k = self.k
        a = np.sqrt(sq)
        if self.kernel == "huber":
            return np.where(a <= k, a * a / 2.0, k * a - k * k / 2.0)
        if self.kernel == "cauchy":
            return k * k * np.log1p(a * a / (k * k)) * 0.5
        inner = 1.0 - a * a / (k * k)
        return np.where(a <= k, k * k * (1.0 - inner * inner * inner) / 6.0, k * k / 6.0)

    def error(self, values: gtsam.Values) -> float:
        return float(np.sum(self.losses(values)))

    def push_linearised(self, gfg: gtsam.GaussianFactorGraph, values: gtsam.Values) -> None:
        """Append each factor's linearisation at ``values`` to ``gfg``."""
        r, ja, jb = self.residuals(values, True)
        assert ja is not None and jb is not None
        b = -r * self.inv_sigma
        s = self.inv_sigma[:, None]
        a_blocks, b_blocks = ja * s, jb * s
        if self.kernel is not None:
            sw = np.sqrt(self._weights(b))
            a_blocks *= sw[:, None]
            b_blocks *= sw[:, None]
            b = sw * b
        a_blocks = a_blocks.reshape(-1, 1, 6)
        b_blocks = b_blocks.reshape(-1, 1, 6)
        rhs = b.reshape(-1, 1)
        factor = gtsam.JacobianFactor
        push = gfg.push_back
        no_model = cast(gtsam.noiseModel.Diagonal, None)  # GTSAM's linearize: no noise model
        for ka, kb, a1, a2, bi in zip(
            self.key_a.tolist(), self.key_b.tolist(), a_blocks, b_blocks, rhs, strict=True
        ):
            push(factor(ka, a1, kb, a2, bi, no_model))


def _antenna_point(m: np.ndarray, lever: np.ndarray) -> tuple[np.ndarray, ...]:
    """``antenna.antenna_point`` on arrays (its order of additions)."""
    lx, ly, lz = lever[:, 0], lever[:, 1], lever[:, 2]
    return (
        m[:, 0, 3] + m[:, 0, 0] * lx + m[:, 0, 1] * ly + m[:, 0, 2] * lz,
        m[:, 1, 3] + m[:, 1, 0] * lx + m[:, 1, 1] * ly + m[:, 1, 2] * lz,
        m[:, 2, 3] + m[:, 2, 0] * lx + m[:, 2, 1] * ly + m[:, 2, 2] * lz,
    )


def _own_antenna(m: np.ndarray, lever: np.ndarray) -> tuple[np.ndarray, ...]:
    """The receiver's antenna as ``antenna.range_terms`` computes it (its order)."""
    lx, ly, lz = lever[:, 0], lever[:, 1], lever[:, 2]
    return (
        m[:, 0, 3] + (m[:, 0, 0] * lx + m[:, 0, 1] * ly + m[:, 0, 2] * lz),
        m[:, 1, 3] + (m[:, 1, 0] * lx + m[:, 1, 1] * ly + m[:, 1, 2] * lz),
        m[:, 2, 3] + (m[:, 2, 0] * lx + m[:, 2, 1] * ly + m[:, 2, 2] * lz),
    )


def _range_terms(
    m: np.ndarray, point: tuple[np.ndarray, ...], lever: np.ndarray, jacobians: bool
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``antenna.range_terms`` on arrays: the distances, the pose Jacobians (n, 6) and where
    they are defined (``MIN_DISTANCE_M``; zero elsewhere, set by the caller)."""
    px, py, pz = _own_antenna(m, lever)
    dx, dy, dz = point[0] - px, point[1] - py, point[2] - pz
    r = np.sqrt(dx * dx + dy * dy + dz * dz)
    if not jacobians:
        return r, None, None
    ok = r >= MIN_DISTANCE_M
    safe = np.where(ok, r, 1.0)
    ux, uy, uz = dx / safe, dy / safe, dz / safe
    wx = m[:, 0, 0] * ux + m[:, 1, 0] * uy + m[:, 2, 0] * uz
    wy = m[:, 0, 1] * ux + m[:, 1, 1] * uy + m[:, 2, 1] * uz
    wz = m[:, 0, 2] * ux + m[:, 1, 2] * uy + m[:, 2, 2] * uz
    lx, ly, lz = lever[:, 0], lever[:, 1], lever[:, 2]
    jac = np.stack([wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx, -wx, -wy, -wz], 1)
    return r, jac, ok


class SplitGraph:
    """A graph whose peer ranges are evaluated as one family (see the module)."""

    def __init__(self, rest: gtsam.NonlinearFactorGraph, peers: PeerRanges | None) -> None:
        self.rest = rest
        self.peers = peers

    @classmethod
    def of(cls, graph: gtsam.NonlinearFactorGraph) -> SplitGraph:
        """``graph`` split; without any :class:`PeerRangeFactor` (or with several kernels in
        the family) it is left whole."""
        rows, rest = [], gtsam.NonlinearFactorGraph()
        for i in range(graph.size()):
            f = graph.at(i)
            if isinstance(f, PeerRangeFactor):
                rows.append(f.row)
            else:
                rest.push_back(f)
        if not rows:
            return cls(graph, None)
        try:
            return cls(rest, PeerRanges(rows))
        except ValueError:
            return cls(graph, None)

    def linearize(self, values: gtsam.Values) -> gtsam.GaussianFactorGraph:
        gfg = self.rest.linearize(values)
        if self.peers is not None:
            self.peers.push_linearised(gfg, values)
        return gfg

    def error(self, values: gtsam.Values) -> float:
        e = float(self.rest.error(values))
        if self.peers is not None:
            e += self.peers.error(values)
        return e
