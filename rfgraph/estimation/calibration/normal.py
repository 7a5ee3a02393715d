"""The weighted normal equations of the calibration's rows, their solution, log-determinant
and the exact diagonal of the hat matrix, without a dense inverse when the graph allows.

The pose variables of a flight form a band once ordered by reverse Cuthill-McKee (each
measurement touches poses close in time); the emitters touch everything and stay apart.
With N_pp = L L' banded, the entries of N_pp^-1 inside the band follow from L alone
(Takahashi's recursion), and the emitters enter through their Schur complement:

    Sigma = N^-1:  Sigma_ee = S^-1,  S = N_ee - N_ep W,  W = N_pp^-1 N_pe,
    a' Sigma a = a_p' N_pp^-1 a_p + g' S^-1 g,  g = W' a_p - a_e

for a row a = (a_p, a_e), whose pose columns are within the band (they share the row). Cost
O(n b^2) for bandwidth b instead of O(n^3); a band wider than a third of the poses falls back
to the dense inverse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sl
from scipy import sparse
from scipy.sparse.csgraph import reverse_cuthill_mckee

DENSE_FRACTION = 1.0 / 3.0
"""A band wider than this fraction of the pose columns is solved densely."""


class TooLargeForDense(Exception):
    """The band is too wide and the graph too large for the dense inverse."""


@dataclass(frozen=True)
class NormalSolution:
    dx: np.ndarray
    """(n,) the weighted least-squares step."""
    logdet: float
    """log det of the normal matrix."""
    hat: np.ndarray | None
    """(m,) ``w_i a_i' N^-1 a_i`` of every row given, or None when not asked for."""


def solve_normal(
    A: sparse.csr_matrix,
    w: np.ndarray,
    b: np.ndarray,
    dense_columns: np.ndarray | None,
    *,
    with_hat: bool,
    max_dense: int = 6000,
) -> NormalSolution | None:
    """Solve ``min sum w (A dx - b)^2``; None when the normal matrix is not positive definite.

    Args:
        A: (m, n) rows; w: (m,) weights; b: (m,).
        dense_columns: (n,) bool, the columns that touch many rows (emitters), or None.
        with_hat: also compute the hat diagonal.
        max_dense: the most columns solved densely.

    Raises:
        TooLargeForDense: no band, and more than ``max_dense`` columns.
    """
    A = sparse.csr_matrix(A)
    n = A.shape[1]
    N = (A.T @ sparse.diags(w) @ A).tocsc()
    rhs = A.T @ (w * b)
    dense = np.zeros(n, bool) if dense_columns is None else np.asarray(dense_columns, bool)
    band = _banded(N, dense)
    if band is None:
        if n > max_dense:
            raise TooLargeForDense(f"{n} variables without a narrow band")
        return _dense(A, w, N, rhs, with_hat)
    try:
        return band.solve(A, w, rhs, with_hat)
    except np.linalg.LinAlgError:
        return None


def _dense(
    A: sparse.csr_matrix, w: np.ndarray, N: sparse.csc_matrix, rhs: np.ndarray, with_hat: bool
) -> NormalSolution | None:
    try:
        c, low = sl.cho_factor(N.toarray(), lower=True, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        return None
    dx = sl.cho_solve((c, low), rhs, check_finite=False)
    logdet = 2.0 * float(np.sum(np.log(np.diag(c))))
    if not with_hat:
        return NormalSolution(dx, logdet, None)
    inv, info = sl.lapack.dpotri(c, lower=1)
    if info != 0:
        return None
    return NormalSolution(dx, logdet, w * _quadratic_forms(A, inv))


def _padded(A: sparse.csr_matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each row's column indices and values, padded to the widest row (value 0), and mask."""
    A = sparse.csr_matrix(A)
    counts = np.diff(A.indptr)
    width = max(int(counts.max()) if counts.size else 0, 1)
    idx = np.zeros((A.shape[0], width), dtype=int)
    val = np.zeros((A.shape[0], width))
    row = np.repeat(np.arange(A.shape[0]), counts)
    slot = np.arange(A.nnz) - np.repeat(A.indptr[:-1], counts)
    idx[row, slot] = A.indices
    val[row, slot] = A.data
    return idx, val, counts


def _quadratic_forms(A: sparse.csr_matrix, sigma: np.ndarray) -> np.ndarray:
    """``a_i' sigma a_i`` per row of ``A``; only sigma's lower triangle is read."""
    idx, val, _ = _padded(A)
    out = np.zeros(A.shape[0])
    for s in range(0, A.shape[0], 2048):  # bounded memory: chunk x width x width
        i, v = idx[s : s + 2048, :, None], idx[s : s + 2048, None, :]
        block = sigma[np.maximum(i, v), np.minimum(i, v)]
        vals = val[s : s + 2048]
        out[s : s + 2048] = np.einsum("ri,rij,rj->r", vals, block, vals)
    return out


@dataclass
class _Band:
    order: np.ndarray  # pose columns in band order
    dense: np.ndarray  # the other columns
    bandwidth: int
    N: sparse.csc_matrix

    def solve(
        self, A: sparse.csr_matrix, w: np.ndarray, rhs: np.ndarray, with_hat: bool
    ) -> NormalSolution:
        p, d, bw = self.order, self.dense, self.bandwidth
        Npp = self.N[p][:, p].tocoo()
        lower = Npp.row >= Npp.col
        ab = np.zeros((bw + 1, len(p)))
        ab[Npp.row[lower] - Npp.col[lower], Npp.col[lower]] = Npp.data[lower]
        L = sl.cholesky_banded(ab, lower=True, check_finite=False)
        logdet = 2.0 * float(np.sum(np.log(L[0])))

        def inv_pp(x: np.ndarray) -> np.ndarray:
            return sl.cho_solve_banded((L, True), x, check_finite=False)

        Npe = self.N[p][:, d].toarray()
        W = inv_pp(Npe) if len(d) else np.zeros((len(p), 0))
        S = self.N[d][:, d].toarray() - Npe.T @ W
        y = inv_pp(rhs[p])
        dx = np.zeros(len(rhs))
        if len(d):
            cS = sl.cho_factor(S, lower=True, check_finite=False)
            logdet += 2.0 * float(np.sum(np.log(np.diag(cS[0]))))
            dx_e = sl.cho_solve(cS, rhs[d] - Npe.T @ y, check_finite=False)
            dx[d], dx[p] = dx_e, y - W @ dx_e
        else:
            dx[p] = y
        if not with_hat:
            return NormalSolution(dx, logdet, None)
        Zw = _band_inverse(L)
        position = np.full(len(rhs), -1)
        position[p] = np.arange(len(p))
        Ap = A[:, p]  # columns in band order
        idx, val, _ = _padded(Ap)
        i, j = idx[:, :, None], idx[:, None, :]
        offset = np.clip(j - i + bw, 0, 2 * bw)  # within the band for columns sharing a row
        q = np.einsum("ri,rij,rj->r", val, Zw[i, offset], val)
        if len(d):
            g = Ap @ W - A[:, d].toarray()
            S_inv = sl.cho_solve(cS, np.eye(len(d)), check_finite=False)
            q += np.einsum("ri,ij,rj->r", g, S_inv, g)
        return NormalSolution(dx, logdet, w * q)


def _banded(N: sparse.csc_matrix, dense: np.ndarray) -> _Band | None:
    p = np.flatnonzero(~dense)
    d = np.flatnonzero(dense)
    if len(p) < 64:  # small: dense is as fast
        return None
    Npp = N[p][:, p]
    perm = reverse_cuthill_mckee(sparse.csr_matrix(Npp), symmetric_mode=True)
    coo = Npp[perm][:, perm].tocoo()
    bw = int(np.max(np.abs(coo.row - coo.col))) if coo.nnz else 0
    if bw > DENSE_FRACTION * len(p):
        return None
    return _Band(p[perm], d, bw, N)


def _band_inverse(L: np.ndarray) -> np.ndarray:
    """The entries of (L L')^-1 within the band, from the banded lower Cholesky factor ``L``
    (LAPACK lower band storage, ``L[k, j] = L_{j+k, j}``): row ``i``, column ``b + k - i`` of
    the result holds entry (i, k) for ``|i - k| <= b`` (Takahashi's recursion, from the last
    column back)."""
    bw, n = L.shape[0] - 1, L.shape[1]
    Zw = np.zeros((n, 2 * bw + 1))
    P, Q = np.meshgrid(np.arange(bw), np.arange(bw), indexing="ij")
    for j in range(n - 1, -1, -1):
        e = min(bw, n - 1 - j)
        ljj = L[0, j]
        if e == 0:
            Zw[j, bw] = 1.0 / (ljj * ljj)
            continue
        l = L[1 : e + 1, j]
        pe, qe = P[:e, :e], Q[:e, :e]
        block = Zw[j + 1 + pe, bw + qe - pe]
        z = -(block @ l) / ljj
        rows = j + 1 + np.arange(e)
        Zw[rows, bw - 1 - np.arange(e)] = z  # (j+1+p, j)
        Zw[j, bw + 1 : bw + 1 + e] = z  # (j, j+1+p)
        Zw[j, bw] = (1.0 / ljj - float(l @ z)) / ljj
    return Zw
